"""Extended Kalman filter on the nonlinear link model (the "extended Kalman filter" of the abstract).

Prediction propagates the estimate through the model's own fixed-step integrator (the same
generalised-alpha scheme the simulator uses), so large motions are predicted with the nonlinear
gravity and inertia terms. It takes ``substeps`` integrator steps per sample period (default 2,
as the simulated rig does): one 1 ms step mis-predicts the fast bending modes the strain
carries, enough to make the strain estimate worse than the linear Kalman filter's, whose
discretisation is exact (docs/fidelity.md). After the correction the integrator restarts from
the accelerations moved with the state to first order, along the linearisation's rows
(recomputing them costs more than the rest of the update).

The covariance is propagated with the discrete Jacobian of the linearisation at the equilibrium
of the current estimated angle: at the control period the velocity-dependent
(centrifugal/Coriolis) part of the Jacobian is small next to the elastic and gravity terms, and
linearisations are cached on a grid of angles (``jacobian_grid_deg``), computed at construction
over +-35 deg, because a linearisation plus ZOH discretisation costs about 10 ms (about 0.7 s
of start-up; an update then costs ~55 us median, the Kalman filter's ~7 us). The measurement
(hub angle) is linear, so the correction is the ordinary Kalman update; the covariance update
is P - S K K', which is Joseph's form for the optimal gain and symmetric to the last bit.
Same interface as `KalmanObserver`; the optional torque-offset state works the
same way.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from .kalman_settings import KalmanSettings
from .plant_matrices import plant_matrices

__all__ = ["ExtendedKalmanFilter"]


class ExtendedKalmanFilter:
    """EKF from hub angle and applied torque on ``FlexibleLinkModel``.

    Parameters
    ----------
    model : FlexibleLinkModel
    dt : float
        Sample period [s].
    settings : KalmanSettings, optional
        Same noise model as the steady-state observer (coloured measurement noise is not
        supported here and raises `ValueError`).
    jacobian_grid_deg : float
        Spacing of the cached linearisation angles [deg].
    substeps : int
        Integrator steps of the prediction per period (1..64).
    """

    #: Angles [deg] either side of 0 whose linearisations are computed at construction.
    PRECOMPUTED_RANGE_DEG = 35.0

    def __init__(self, model: Any, dt: float, settings: KalmanSettings | None = None,
                 jacobian_grid_deg: float = 1.0, substeps: int = 2) -> None:
        from flexlink_model.integrator import FixedStepIntegrator

        self.settings = settings if settings is not None else KalmanSettings()
        if self.settings.n_noise_states:
            raise ValueError("measurement_noise_pole: the EKF supports white measurement noise only (0)")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: expected a positive sample period in s, got {dt}")
        if not (math.isfinite(jacobian_grid_deg) and jacobian_grid_deg > 0):
            raise ValueError(f"jacobian_grid_deg: expected > 0, got {jacobian_grid_deg}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 64:
            raise ValueError(f"substeps: expected an integer in 1..64, got {substeps!r}")
        self.model = model
        self.dt = float(dt)
        self.substeps = substeps
        self._grid = math.radians(jacobian_grid_deg)
        self._integrator = FixedStepIntegrator(model, self.dt / substeps)
        self.n_state = model.n_state
        self._nd = self.settings.n_disturbance
        self.n_augmented = self.n_state + self._nd
        self._q_index = model.q_index
        self._strain_row = model.matrices.strain_row
        self._n_elastic = model.n_elastic
        self._cache: dict[int, tuple] = {}   # (F, W, plant, acceleration slope)
        # Fill the cache over the rig's range (+-25 deg, with margin) now: a miss costs a
        # linearisation and a matrix exponential (~10 ms), which must not happen inside the 1 kHz
        # loop while the link moves. Angles beyond the range are still served, lazily.
        span = int(math.ceil(math.radians(self.PRECOMPUTED_RANGE_DEG) / self._grid))
        for key in range(-span, span + 1):
            self._linear(key * self._grid)
        lin0 = self._linear(0.0)
        self.plant = lin0[2]
        names = list(model.state_names())
        if self._nd:
            names.append("torque_offset")
        self.state_labels = tuple(names)
        self.reset()

    def _linear(self, q: float):
        key = int(round(q / self._grid))
        hit = self._cache.get(key)
        if hit is None:
            lin = self.model.linearize(key * self._grid)
            plant = plant_matrices(lin.discretize(self.dt))
            n, nd = self.n_state, self._nd
            F = np.eye(n + nd)
            F[:n, :n] = plant.A
            if nd:
                F[:n, n] = plant.B
            W = np.zeros((n + nd, n + nd))
            W[:n, :n] = self.settings.torque_noise_std ** 2 * np.outer(plant.B, plant.B) \
                + self.settings.state_noise_std ** 2 * np.eye(n)
            if nd:
                W[n, n] = self.settings.disturbance_noise_std ** 2
            # d(accelerations)/d(state) [u'', q''] by [u, q, u', q']: moves the integrator's
            # accelerations along with the correction (see `update`).
            hit = (F, W, plant, np.ascontiguousarray(lin.A[self.model.n_dof:, :]))
            self._cache[key] = hit
        return hit

    def reset(self, x0: Any = None, torque_offset: float = 0.0) -> np.ndarray:
        """Restart from the absolute state ``x0`` (default: equilibrium at q = 0) with the
        stationary covariance of the steady-state observer at that angle as the prior."""
        from .kalman import KalmanObserver

        if x0 is None:
            x0 = self.model.equilibrium(0.0).x
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (self.n_state,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0: expected {self.n_state} finite numbers, got shape {x0.shape}")
        if not math.isfinite(torque_offset):
            raise ValueError(f"torque_offset: expected a finite number, got {torque_offset}")
        self._x = x0.copy()
        self._d = float(torque_offset)
        plant = self._linear(float(x0[self._q_index]))[2]
        self._P = KalmanObserver(plant, self.settings).covariance.copy()
        self._integrator.reset(self._x, 0.0)
        self._fresh = True
        self._last_torque = 0.0
        return self.state

    @property
    def state(self) -> np.ndarray:
        if self._nd:
            return np.concatenate([self._x, [self._d]])
        return self._x.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self._P.copy()

    def update(self, position: float, torque_applied: float) -> np.ndarray:
        """Predict with the torque applied over the last period, correct with ``position``.

        Raises
        ------
        ValueError
            If an input is not finite (the estimate is unchanged).
        """
        position = float(position)
        torque_applied = float(torque_applied)
        if not (math.isfinite(position) and math.isfinite(torque_applied)):
            raise ValueError(f"position and torque_applied must be finite, got {position}, "
                             f"{torque_applied}; the estimate is unchanged")
        F, W, _, acc_slope = self._linear(float(self._x[self._q_index]))
        if not self._fresh:
            try:
                x_predicted, _ = self._integrator.hold(self._x, torque_applied + self._d,
                                                       self.substeps)
            except FloatingPointError as exc:   # an absurd torque (e.g. 1e300 N m) diverged
                raise ValueError(f"torque_applied {torque_applied} makes the prediction diverge "
                                 f"({exc}); the estimate is unchanged") from None
            self._x = x_predicted
            P = F @ self._P @ F.T
            P += W
            self._P = P
        self._fresh = False
        P = self._P
        S = P[self._q_index, self._q_index] + self.settings.position_noise_std ** 2
        K = P[:, self._q_index] / S
        innovation = position - self._x[self._q_index]
        correction = K[: self.n_state] * innovation
        self._x += correction
        # The integrator carries the accelerations at the predicted state; it restarts from
        # those at the corrected one, to first order in the correction (a fraction of an
        # encoder count): `FixedStepIntegrator.reset` computing them from scratch doubled the
        # update's cost, and keeping the predicted ones made Test 1's strain error 5.1 % (one
        # step per period; 3.6 % with this restart).
        self._integrator.restart(self._integrator.accelerations + acc_slope @ correction)
        if self._nd:
            self._d += K[self.n_state] * innovation
        # Joseph's form (I - K H) P (I - K H)' + K V K' with the optimal gain K = P H' / S is
        # P - S K K' (two 27x27 products fewer): symmetric to the last bit (K K' is).
        P -= S * np.outer(K, K)       # in place: P is this filter's own array
        self.last_innovation = innovation
        return self.state

    def strain_estimate(self) -> float:
        """Strain at the gauge from the estimate, with the nonlinear model's strain map."""
        # model.strain without its state check (the state is this filter's own): the same dot
        return float(self._strain_row.dot(self._x[: self._n_elastic]))
