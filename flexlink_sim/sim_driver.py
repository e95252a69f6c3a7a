"""``SimDriver``: the simulated rig (:mod:`flexlink_sim.rig`) as a plant :class:`Driver`.

It stands where the UDP and NI-DAQmx drivers stand, so ``sim_node`` runs the same
:class:`flexlink_plant.plant_loop.PlantLoop` as ``hw_bridge_node``:

- ``write_torque`` sets the command the rig applies over the next period (``enable=False``:
  zero torque, the drive disabled);
- ``read_sample`` returns the sample at the end of that period: the first call returns the
  initial sample (the link at rest), every later one steps the rig one period
  (:meth:`SimulatedRig.step`). Its time therefore runs only while it is read
  (``free_running = False``): the loop does not read it before the loop is connected;
- :meth:`measure` gives the rig's own physical values for the sample just read (the rig's
  encoder, velocity filter and strain bias).

Lock-step is this driver's mode (``lockstep=True``): a sample's time is the simulated time, the
stamp of the sample and of ``/clock``. In real time a sample's time is the host's steady clock
when the step finished, as for a host-paced DAQ board.

:class:`~flexlink_sim.rig.SimulationDiverged` is not a :class:`DriverError`: a simulation that
diverged cannot recover, so the loop stops (zero torque, exit code 1).
"""
from __future__ import annotations

import math
import time

from flexlink_plant.driver import Driver, DriverError, RawSample
from flexlink_plant.plant_loop import Measurement
from flexlink_plant.safety import SafetyLimits

from .rig import Sample, SimulatedRig

_new_tuple = tuple.__new__

__all__ = ["SimDriver", "sim_safety_limits", "WATCHDOG_TIMEOUT", "TORQUE_RATE_LIMIT",
           "COMMAND_REJECT_LIMIT"]

#: The simulated plant's safety defaults (``sim_node``'s parameters; the offline run uses them).
WATCHDOG_TIMEOUT = 0.05         # [s]
TORQUE_RATE_LIMIT = 1000.0      # [N m/s], real time only
COMMAND_REJECT_LIMIT = 100.0    # [N m]


def sim_safety_limits(rig: SimulatedRig, lockstep: bool, *, watchdog_timeout: float = WATCHDOG_TIMEOUT,
                      torque_rate_limit: float = TORQUE_RATE_LIMIT,
                      command_reject_limit: float = COMMAND_REJECT_LIMIT) -> SafetyLimits:
    """The safety limits of the simulated plant: the rig's actuator limit; no soft position
    limits (the simulated rig has no end stops to protect); in lock-step no rate limit (one
    command per sample, nothing to ramp between). Raises ValueError on inconsistent limits."""
    return SafetyLimits(
        torque_limit=rig.torque_limit,
        torque_rate_limit=math.inf if lockstep else torque_rate_limit,
        command_reject_limit=command_reject_limit,
        position_min=-math.inf, position_max=math.inf,
        watchdog_timeout=watchdog_timeout, period=rig.config.dt)


class SimDriver(Driver):
    """The simulated rig as a Driver (see the module docstring).

    Parameters
    ----------
    rig : SimulatedRig
    initial_angle : float
        Hub angle [rad] the link rests at when the driver opens.
    lockstep : bool
        Sample times are simulated time (True) or the steady clock (False).
    steady : callable
        The steady clock [s] for real-time sample times.
    """

    name = "simulated rig"
    self_paced = False
    free_running = False

    def __init__(self, rig: SimulatedRig, initial_angle: float = 0.0, lockstep: bool = False,
                 steady=time.monotonic):
        self.rig = rig
        self.lockstep = bool(lockstep)
        self._steady = steady
        self._initial_angle = float(initial_angle)
        self.sample: Sample = rig.reset(self._initial_angle)
        self._torque = 0.0
        self._first = True
        self._open = False

    def open(self) -> None:
        self.sample = self.rig.reset(self._initial_angle)
        self._first = True
        self._torque = 0.0
        self._open = True

    def read_sample(self) -> RawSample:
        if not self._open:
            raise DriverError("simulated rig: read_sample before open()")
        if self._first:
            self._first = False
        else:
            self.sample = self.rig.step(self._torque)
        s = self.sample
        # tuple.__new__: RawSample(...) without the named tuple's Python-level __new__
        return _new_tuple(RawSample, (s.t if self.lockstep else self._steady(), s.encoder_count,
                                      s.strain_volts, 0, "", 0, None, 0.0))

    def measure(self, raw: RawSample) -> Measurement:
        """Physical values of the sample just read (``raw`` must be it)."""
        s = self.sample
        if raw.encoder_count != s.encoder_count or raw.strain_volts != s.strain_volts:
            raise ValueError("SimDriver.measure: not the sample read last")
        # (position, velocity, strain, effort), built as read_sample's RawSample is; the rig's
        # values are Python floats already
        return _new_tuple(Measurement, (s.position, s.velocity, s.strain, s.effort))

    def reached(self, max_duration: float) -> bool:
        """True once the sample just read is at or past ``max_duration`` [s] of simulated time
        (0: never): the run ends before that sample is published."""
        return max_duration > 0 and self.sample.t >= max_duration - 1e-9

    def write_torque(self, torque_nm: float, enable: bool = True) -> None:
        self._torque = float(torque_nm) if enable else 0.0

    def close(self) -> None:
        self._torque = 0.0
        self._open = False
