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
  encoder, velocity filter and strain bias), so a lock-step run publishes exactly what the
  offline run (:mod:`flexlink_sim.experiment`) feeds its estimator.

Lock-step is this driver's mode (``lockstep=True``): a sample's time is the simulated time, the
stamp of the sample and of ``/clock``. In real time a sample's time is the host's steady clock
when the step finished, as for a host-paced DAQ board.

:class:`~flexlink_sim.rig.SimulationDiverged` is not a :class:`DriverError`: a simulation that
diverged cannot recover, so the loop stops (zero torque, exit code 1).
"""
from __future__ import annotations

import time

from flexlink_plant.driver import Driver, DriverError, RawSample
from flexlink_plant.plant_loop import Measurement

from .rig import Sample, SimulatedRig

__all__ = ["SimDriver"]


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
        return RawSample(time_s=s.t if self.lockstep else self._steady(),
                         encoder_count=s.encoder_count, strain_volts=s.strain_volts)

    def measure(self, raw: RawSample) -> Measurement:
        """Physical values of the sample just read (``raw`` must be it)."""
        s = self.sample
        if raw.encoder_count != s.encoder_count or raw.strain_volts != s.strain_volts:
            raise ValueError("SimDriver.measure: not the sample read last")
        return Measurement(position=float(s.position), velocity=float(s.velocity),
                           strain=float(s.strain), effort=float(s.effort))

    def write_torque(self, torque_nm: float, enable: bool = True) -> None:
        self._torque = float(torque_nm) if enable else 0.0

    def close(self) -> None:
        self._torque = 0.0
        self._open = False
