"""The simulated rig: the nonlinear link model with the rig's actuator and sensors (ROS-free).

One :meth:`SimulatedRig.step` is one control period: the commanded torque is saturated (and, as
an option, delayed by one sample, as a real-time loop that computes while it samples would be),
held over the period (zero-order hold, like the DAQ's analog output), the model is integrated
over the period in ``substeps`` generalised-alpha steps, and the sensors are sampled at the end.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flexlink_model import FlexibleLinkModel
from flexlink_model.integrator import FixedStepIntegrator

from .sensors import EncoderModel, StrainGaugeModel, StrainNoise, VelocityFilter

__all__ = ["RigConfig", "Sample", "SimulatedRig", "SimulationDiverged"]


class SimulationDiverged(RuntimeError):
    """The plant's integration produced a non-finite or physically impossible state."""


@dataclass(frozen=True)
class RigConfig:
    """Settings of the simulated rig.

    Attributes
    ----------
    dt : float
        Control (sample) period [s], default 1 ms.
    substeps : int
        Integrator steps per period. 2 (0.5 ms) keeps the error of the 50-150 Hz modes' strain
        within ~2 % of the reference solution (docs/model.md); 1 is twice as fast.
    seed : int
        Seed of the sensor noise, so runs are reproducible.
    strain_noise : bool
        Add the strain channel's white noise and periodic burst.
    computation_delay : bool
        Apply each command one sample late.
    velocity_cutoff_hz : float
        Cut-off of the velocity filter.
    divergence_limit_m : float
        An elastic displacement beyond this [m] (or a non-finite state) stops the simulation with
        :class:`SimulationDiverged`: a 1.5 m steel rod cannot bend that far elastically.
    """

    dt: float = 1e-3
    substeps: int = 2
    seed: int = 0
    strain_noise: bool = True
    computation_delay: bool = False
    velocity_cutoff_hz: float = 50.0
    divergence_limit_m: float = 0.5
    noise: StrainNoise = field(default_factory=StrainNoise)

    def __post_init__(self):
        if not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and 0 < self.dt <= 0.1):
            raise ValueError(f"dt = {self.dt!r} s is out of range: allowed 0 < dt <= 0.1")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) or not (
                1 <= self.substeps <= 64):
            raise ValueError(f"substeps = {self.substeps!r} is out of range: allowed integers 1..64")
        if not (self.divergence_limit_m > 0):
            raise ValueError(f"divergence_limit_m must be > 0, got {self.divergence_limit_m!r}")


@dataclass(frozen=True, init=False)
class Sample:
    """What the rig's sensors report at the end of a period (and the truth, for evaluation)."""

    t: float
    encoder_count: int
    position: float
    velocity: float
    effort: float
    strain: float
    strain_volts: float
    true_state: np.ndarray  # the integrator returns a fresh array each period: never mutated
    true_strain: float

    # Written into __dict__, not through the frozen dataclass's __setattr__: built once per
    # sample in the loop, where that halves its cost (still frozen to everyone else).
    def __init__(self, t: float, encoder_count: int, position: float, velocity: float,
                 effort: float, strain: float, strain_volts: float, true_state: np.ndarray,
                 true_strain: float):
        d = self.__dict__
        d["t"], d["encoder_count"], d["position"], d["velocity"] = t, encoder_count, position, velocity
        d["effort"], d["strain"], d["strain_volts"] = effort, strain, strain_volts
        d["true_state"], d["true_strain"] = true_state, true_strain


class SimulatedRig:
    """Plant + sensors + actuator. Mutable; the model it wraps is not.

    Parameters
    ----------
    model : FlexibleLinkModel
    config : RigConfig
    """

    def __init__(self, model: FlexibleLinkModel, config: RigConfig | None = None):
        self.model = model
        self.config = config if config is not None else RigConfig()
        cfg = self.config
        self.integrator = FixedStepIntegrator(model, cfg.dt / cfg.substeps)
        self.encoder = EncoderModel()
        self._strain_row = model.matrices.strain_row
        self.torque_limit = model.params.torque_limit
        self.t = 0.0
        self.true_state = None
        self._pending_torque = 0.0
        self._applied = 0.0
        self._bias_volts = 0.0
        # Read once here, not per sample through their attribute chains and properties: step
        # and _sample run every period (model and config are immutable).
        self._q_index, self._n_elastic = model.q_index, model.n_elastic
        self._gauge_gain = model.params.strain_gauge_gain
        self._drive = model.params.applied_torque
        self.reset(0.0)
        # The first integrator step in a process loads (or compiles) the numba kernel, ~170 ms:
        # taken here on a throwaway integrator, so that a real-time run's first period is not.
        warm_up = FixedStepIntegrator(model, cfg.dt / cfg.substeps)
        warm_up.reset(self.true_state, 0.0)
        warm_up.hold(self.true_state.copy(), 0.0, cfg.substeps, self._strain_row)

    def reset(self, q0: float = 0.0) -> Sample:
        """Start at rest in the gravity equilibrium at hub angle ``q0`` [rad], with the strain
        bias taken there (as the hardware bridge does at start-up) and the torque that holds it
        applied (so the link stays put until the controller takes over)."""
        if not math.isfinite(q0):
            raise ValueError(f"initial angle must be finite, got {q0!r}")
        cfg = self.config
        eq = self.model.equilibrium(q0)
        self.true_state = eq.x.copy()
        self.t = 0.0
        hold = float(np.clip(self._command_for(eq.torque), -self.torque_limit, self.torque_limit))
        self._applied = self._pending_torque = hold
        self.integrator.reset(self.true_state, self.model.applied_torque(hold))
        self._rng = np.random.default_rng(cfg.seed)
        self.strain_gauge = StrainGaugeModel(self.model.params.strain_gauge_gain,
                                             cfg.noise if cfg.strain_noise else None, self._rng)
        self.velocity_filter = VelocityFilter(cfg.dt, cfg.velocity_cutoff_hz)
        self._bias_volts = self.model.params.strain_gauge_gain * self.model.strain(self.true_state)
        position = self.encoder.angle(self.encoder.counts(q0))
        self.velocity_filter.reset(position)
        return self._sample()

    def _command_for(self, torque: float) -> float:
        """The command whose applied torque (drive calibration) is ``torque``: the rig starts at
        rest, held by the drive."""
        params = self.model.params
        if params.torque_gain == 1.0 and params.torque_offset == 0.0:
            return torque
        return (torque - params.torque_offset) / params.torque_gain

    def saturate(self, torque: float) -> float:
        return float(min(max(torque, -self.torque_limit), self.torque_limit))

    def step(self, torque_command: float) -> Sample:
        """Apply ``torque_command`` [N m] for one period and return the sample at its end.

        A non-finite command is not applied: the previous torque is held (the ROS node rejects
        such messages before they get here; this is the last line of defence).
        """
        if math.isfinite(torque_command):
            limit = self.torque_limit     # self.saturate, inline (this runs every period)
            command = float(min(max(torque_command, -limit), limit))
        else:
            command = self._pending_torque
        if self.config.computation_delay:
            self._applied, self._pending_torque = self._pending_torque, command
        else:
            self._applied = self._pending_torque = command
        x = self.true_state
        # The drive turns the command into torque through its calibration; the command is what
        # the rig reports as effort, as the real bridge can only report what it asked for.
        drive_torque = self._drive(self._applied)      # model.applied_torque
        cfg = self.config
        try:
            # the sample's hub angle and true strain read in the period's compiled call
            x, largest, q, true_strain = self.integrator.hold(x, drive_torque, cfg.substeps,
                                                              self._strain_row)
        except FloatingPointError as exc:
            raise SimulationDiverged(f"at t = {self.t:.4f} s: {exc}") from exc
        if largest > cfg.divergence_limit_m:
            raise SimulationDiverged(
                f"at t = {self.t:.4f} s an elastic displacement reached {largest:.3g} m "
                f"(limit {self.config.divergence_limit_m} m): the simulation is not physical")
        self.true_state = x
        self.t += cfg.dt
        return self._reading(q, true_strain)

    @property
    def applied_torque(self) -> float:
        """The torque command in force (after saturation and delay) [N m]; the hub receives
        ``model.applied_torque`` of it."""
        return self._applied

    def _sample(self) -> Sample:
        x = self.true_state
        # strain_row . u directly: model.strain's checks cost as much (and ndarray.dot, the
        # same BLAS dot as @ on 1-D arrays, without the matmul ufunc's dispatch overhead)
        return self._reading(float(x[self._q_index]),
                             float(self._strain_row.dot(x[:self._n_elastic])))

    def _reading(self, q: float, true_strain: float) -> Sample:
        """The sensors' sample of the current state, whose hub angle is ``q`` [rad] and gauge
        strain ``true_strain``."""
        encoder = self.encoder
        count = encoder.counts(q)
        position = encoder.angle(count)
        volts = self.strain_gauge.volts(true_strain, self.t)
        gain = self._gauge_gain
        # positional (t, encoder_count, position, velocity, effort, strain, strain_volts,
        # true_state, true_strain): keyword parsing costs as much as the rest, every sample
        return Sample(self.t, count, position, self.velocity_filter.update(position),
                      self._applied, (volts - self._bias_volts) / gain, volts, self.true_state,
                      true_strain)
