"""Steady-state (asymptotic) Kalman observer of the flexible link, paper section V, eq. (17).

The observer runs on the discretised linear model in deviation coordinates and is fed only by the
hub angle (encoder) and the torque actually applied, as in the paper: the noisy strain gauge is not
used, it only serves to check the estimate.

Observer model, with s = [dx; d; x_m]:

    dx(k+1)  = A dx(k) + B (dz(k) + d(k)) + w_x      (plant, deviation from the equilibrium)
    d(k+1)   = d(k) + w_d                             (optional torque offset: offset-free estimate)
    x_m(k+1) = a x_m(k) + w_m                         (optional coloured measurement noise, eq. 17)
    y_m(k)   = q_e + c_q dx(k) + x_m(k) + v(k)        (hub angle)

The gain is the stationary Kalman gain L = P H' (H P H' + V)^-1 with P the stabilising solution of
the discrete algebraic Riccati equation (`scipy.linalg.solve_discrete_are`). Each `update` is the
predictor-corrector of eq. (17): predict with the torque applied over the last period, then
correct with the new angle.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg

from flexlink_common.compiled_calls import compiled_for
from flexlink_common.kernels import kernel

from .kalman_settings import KalmanSettings
from .plant_matrices import plant_matrices

__all__ = ["KalmanObserver", "observer_model", "start_state"]


#: A reported hub velocity beyond this [rad/s] is not used for the start state: the rig's link
#: cannot move that fast (it swings at a few tenths of a rad/s), so it is a sensor fault.
MAX_START_VELOCITY = 20.0


def start_state(model, position: float, velocity: float = 0.0) -> np.ndarray:
    """Prior of an observer started on a plant that may be moving (both observers' ``reset``).

    The rest equilibrium at the measured hub angle (the elastic deflection that gravity gives
    there), with the hub velocity the plant reports. A plant that starts at rest reports 0, so
    that start is unchanged; an observer restarted while the link swings then starts near the
    true velocity instead of at rest: in simulation of a restart mid-swing (0.3-0.4 rad/s) this
    cut the start error from 4 to 1.5 encoder counts. The elastic velocities are left at zero
    (not measured). A non-finite or implausible velocity (beyond ``MAX_START_VELOCITY``) is
    replaced by 0.

    Parameters
    ----------
    model : FlexibleLinkModel
    position : float
        Measured hub angle [rad].
    velocity : float
        Reported hub velocity [rad/s] (the plant's filtered encoder difference); NaN if unknown.

    Returns
    -------
    ndarray, shape (model.n_state,)
        Absolute state ``[u, q, du, dq]``.
    """
    x0 = model.equilibrium(float(position)).x.copy()
    velocity = float(velocity)
    if math.isfinite(velocity) and abs(velocity) <= MAX_START_VELOCITY:
        x0[-1] = velocity              # dq: the last entry of [u, q, du, dq]
    return x0


def observer_model(plant, settings: KalmanSettings):
    """Augmented observer matrices (F, G, H, W, V) of the module docstring.

    Returns
    -------
    F : ndarray (na, na)
    G : ndarray (na,)      torque-increment input
    H : ndarray (na,)      measurement row
    W : ndarray (na, na)   process-noise covariance
    V : float              measurement-noise variance
    """
    n = plant.n
    nd, nm = settings.n_disturbance, settings.n_noise_states
    na = n + nd + nm
    F = np.zeros((na, na))
    F[:n, :n] = plant.A
    G = np.zeros(na)
    G[:n] = plant.B
    H = np.zeros(na)
    H[:n] = plant.q_row
    W = np.zeros((na, na))
    W[:n, :n] = settings.torque_noise_std ** 2 * np.outer(plant.B, plant.B) \
        + settings.state_noise_std ** 2 * np.eye(n)
    if nd:
        F[:n, n] = plant.B
        F[n, n] = 1.0
        W[n, n] = settings.disturbance_noise_std ** 2
    if nm:
        F[n + nd, n + nd] = settings.measurement_noise_pole
        H[n + nd] = 1.0
        W[n + nd, n + nd] = settings.measurement_noise_colour_std ** 2
    V = settings.position_noise_std ** 2
    return F, G, H, W, V


@kernel(cache=True, fastmath=False)
def _predict_correct(s, F, G, H, gain, input_deviation, measured_deviation, predict,
                     offset, out, shifted, strain_row):  # pragma: no cover - compiled
    """One step of eq. (17) into the array ``out`` (not ``s``): ``out = F s + G input_deviation``
    (only when ``predict``), then ``out += gain (measured_deviation - H out)``, and
    ``shifted = out + offset``. Returns (the innovation, whether every entry of ``out`` is
    finite, ``strain_row . out[:len(strain_row)]``: 0 for an empty row). Compiled: at ~28
    states the numpy operations cost their call overhead, ~1 us each, not their arithmetic; the
    arrays are the caller's, as every array a compiled function returns costs a Python call to
    box. ``np.dot`` of contiguous 1-D arrays is the BLAS dot ``ndarray.dot`` calls: the strain
    estimate is the one computed from Python, bit for bit."""
    na = s.shape[0]
    if predict:
        for i in range(na):
            acc = 0.0
            for j in range(na):
                acc += F[i, j] * s[j]
            out[i] = acc + G[i] * input_deviation
    else:
        out[:] = s
    hs = 0.0
    for i in range(na):
        hs += H[i] * out[i]
    innovation = measured_deviation - hs
    finite = True
    for i in range(na):
        out[i] += gain[i] * innovation
        shifted[i] = out[i] + offset[i]
        finite = finite and math.isfinite(out[i])
    n = strain_row.shape[0]
    strain = np.dot(strain_row, out[:n]) if n else 0.0
    return innovation, finite, strain


class KalmanObserver:
    """Stationary Kalman observer from hub angle and applied torque.

    Parameters
    ----------
    dlin : DiscreteLinearModel
        Discretised linear model (``A, B, C, x_e, z_e, y_e, C_strain, strain_e``).
    settings : KalmanSettings, optional

    Attributes
    ----------
    gain : ndarray, shape (na,)
        Kalman gain L of eq. (17).
    covariance : ndarray, shape (na, na)
        Stationary a-priori error covariance P.
    state_labels : tuple of str
        Layout of the vector `update` returns: the plant states, then ``"torque_offset"`` [N m]
        if the disturbance option is on, then ``"measurement_noise"`` [rad] if coloured noise is on.
    """

    def __init__(self, dlin: Any, settings: KalmanSettings | None = None) -> None:
        self.settings = settings if settings is not None else KalmanSettings()
        if not isinstance(self.settings, KalmanSettings):
            raise TypeError(f"settings: expected KalmanSettings, got {type(self.settings).__name__}")
        self.plant = plant_matrices(dlin)
        self.n_state = self.plant.n
        F, G, H, W, V = observer_model(self.plant, self.settings)
        self._F, self._G, self._H = F, G, H
        P = scipy.linalg.solve_discrete_are(F.T, H[:, None], W, np.array([[V]]))
        self.covariance = P
        self.gain = P @ H / (H @ P @ H + V)
        self.n_augmented = F.shape[0]
        names = list(getattr(dlin, "state_names", ()) or [f"x{i}" for i in range(self.n_state)])
        if len(names) != self.n_state:
            names = [f"x{i}" for i in range(self.n_state)]
        if self.settings.disturbance:
            names.append("torque_offset")
        if self.settings.n_noise_states:
            names.append("measurement_noise")
        self.state_labels = tuple(names)
        # x_e on the plant states, 0 on the extra ones: the estimate is the deviation plus this.
        self._state_offset = np.concatenate([self.plant.x_e, np.zeros(self.n_augmented - self.n_state)])
        # The strain row the update's kernel applies to its estimate (strain_estimate's dot,
        # in the same compiled call: from Python it costs ~1 us per sample).
        self._strain_row = (np.zeros(0) if self.plant.C_strain is None
                            else np.ascontiguousarray(self.plant.C_strain))
        # The equilibrium's torque and hub angle as floats, read once (update runs every sample;
        # y_e[1] is a numpy scalar, whose arithmetic costs several times a float's).
        self._torque_e, self._position_e = float(self.plant.z_e), float(self.plant.y_e[1])
        self.reset()
        # Load (or compile) the update's kernel now, so that the first sample does not.
        warm_up = (self._s, F, G, H, self.gain, 0.0, 0.0, True, self._state_offset,
                   self._spare, np.empty(self.n_augmented), self._strain_row)
        _predict_correct(*warm_up)
        # update's kernel without numba's per-call type resolution (~0.5 us a sample): every
        # array it is given is the observer's own (reset makes new ones of the same types),
        # the gain while it is this array (a gain set from outside goes through numba's
        # dispatcher), and the numbers are floats and a bool.
        self._compiled_update = compiled_for(_predict_correct, warm_up)
        self._compiled_gain = self.gain

    def reset(self, x0: Any = None, torque_offset: float = 0.0) -> np.ndarray:
        """Restart from the absolute state ``x0`` (default: the linearisation's equilibrium).

        ``x0`` is taken as the prior at the first sample: the first `update` only corrects.
        """
        n = self.n_state
        s = np.zeros(self.n_augmented)
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float).reshape(-1)
            if x0.shape != (n,) or not np.all(np.isfinite(x0)):
                raise ValueError(f"x0: expected {n} finite numbers (absolute state), got shape {x0.shape}")
            s[:n] = x0 - self.plant.x_e
        if self.settings.disturbance:
            if not math.isfinite(torque_offset):
                raise ValueError(f"torque_offset: expected a finite number, got {torque_offset}")
            s[n] = torque_offset
        self._s = s
        # update() writes the next estimate into this array and swaps it with `_s` only once
        # the sample was taken: a refused sample leaves the estimate as it was.
        self._spare = np.empty(self.n_augmented)
        self._strain_dot = None     # C_strain . (the plant part of _s), once update computed it
        self._fresh = True
        return self.state

    @property
    def state(self) -> np.ndarray:
        """Current estimate: absolute plant state, then the extra states (see `state_labels`)."""
        return self._s + self._state_offset

    def update(self, position: float, torque_applied: float) -> np.ndarray:
        """Take one sample and return the corrected estimate x_hat(k|k).

        Parameters
        ----------
        position : float
            Measured hub angle at this sample [rad].
        torque_applied : float
            Torque actually applied over the period that ended at this sample [N m] (the
            ``effort`` of ``joint_states``). Ignored on the first update after `reset`.

        Returns
        -------
        ndarray, shape (n_augmented,)

        Raises
        ------
        ValueError
            If an input is not finite; the estimate is left unchanged.
        """
        position = float(position)
        torque_applied = float(torque_applied)
        if not (math.isfinite(position) and math.isfinite(torque_applied)):
            raise ValueError(f"position and torque_applied must be finite, got {position}, "
                             f"{torque_applied}; the estimate is unchanged")
        # Into the spare array: a refused sample must leave the estimate as it was.
        s = self._spare
        estimate = np.empty(s.shape[0])
        kernel = self._compiled_update if self.gain is self._compiled_gain else _predict_correct
        innovation, finite, strain_dot = kernel(
            self._s, self._F, self._G, self._H, self.gain, torque_applied - self._torque_e,
            position - self._position_e, not self._fresh, self._state_offset, s, estimate,
            self._strain_row)
        if not finite:
            # finite but absurd input (e.g. 1e308 rad) overflowed: refuse it like a NaN
            raise ValueError(f"position {position} / torque_applied {torque_applied} make the "
                             "estimate overflow; the estimate is unchanged")
        self._fresh = False
        self._spare, self._s = self._s, s
        self._strain_dot = strain_dot
        self.last_innovation = innovation
        return estimate      # `self.state`, computed in the kernel's pass

    def strain_estimate(self) -> float:
        """Surface strain at the gauge computed from the estimate (model's C_strain row)."""
        if self.plant.C_strain is None:
            raise ValueError("the linear model has no C_strain row, so no strain estimate")
        # ndarray.dot: the same BLAS dot as @ on 1-D arrays, without the matmul ufunc's
        # dispatch overhead (this runs every sample)
        dot = self._strain_dot
        if dot is None:      # no update since the reset
            dot = self._strain_row.dot(self._s[: self.n_state])
        return float(self.plant.strain_e + dot)
