"""LQ regulator with integral action (paper section VII, eq. 26-30), in discrete time.

The plant model is augmented with the integral of the hub-angle error,

    w(k+1) = w(k) + Ts (r - q(k)),     xa = [x - x_ref; w],
    xa(k+1) = [[A, 0], [-Ts c_q, 1]] xa(k) + [[B], [0]] (z(k) - z_ref),

and the gain minimises sum (y - r)' Q_y (y - r) + Q_w w^2 + R (z - z_ref)^2 (eq. 29) with
Q_y = diag(q_weights) on y = [u_mid, q]. The law of eq. (30) is then

    z = z_ref - K_x (x - x_ref) - K_w w,

where (x_ref, z_ref) is the equilibrium at the set-point (gravity feed-forward; optional), so the
integrator only has to remove model error. The integral stops while the torque is saturated in the
direction of the error (conditional integration, no wind-up). The gain comes from
`scipy.linalg.solve_discrete_are`; the tests check it against python-control's ``dlqr``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from .control_result import ControlResult
from .plant_matrices import PlantMatrices, linear_equilibrium, plant_matrices
from .settings_io import require, settings_from_mapping, settings_from_yaml, settings_to_dict
from .torque_resync import ResyncsAppliedTorque

__all__ = ["LQSettings", "LQIntegral", "lq_integral_problem", "linear_equilibrium"]


@dataclass(frozen=True)
class LQSettings:
    """Weights and limits of `LQIntegral`.

    Parameters
    ----------
    q_weights : tuple of 2 float
        Q_y on y = [u_mid, q] (eq. 29), >= 0 [1/rad^2]. The default weights the elastic
        displacement ten times the angle (the MPC's Test 1 ratio), tuned to the MPC's rise time
        (``config/lq.yaml``); ``config/lq_angle_only.yaml`` is the variant with u_mid weight 0.
    integral_weight : float
        Q_w on the integral of the angle error [1/(rad s)^2], > 0.
    r_weight : float
        R on the torque deviation, > 0.
    torque_min, torque_max : float
        Torque bounds [N m].
    torque_rate_max : float
        Largest torque change per sample [N m], > 0 (symmetric).
    feedforward : bool
        Add the equilibrium torque at the set-point (gravity compensation).
    """

    #: The closed range of each field: [low, high] (None: open), published as the parameters'
    #: ranges (flexlink_ros); open bounds and torque_min < torque_max are ``__post_init__``'s.
    PARAMETER_RANGES = {"integral_weight": (0.0, None), "r_weight": (0.0, None),
                        "torque_rate_max": (0.0, None)}

    q_weights: tuple[float, float] = (16946.0, 1694.6)
    integral_weight: float = 5648.7
    r_weight: float = 1.0
    torque_min: float = -10.0
    torque_max: float = 10.0
    torque_rate_max: float = 0.5
    feedforward: bool = True

    def __post_init__(self) -> None:
        w = self.q_weights
        if isinstance(w, (str, bytes)) or not hasattr(w, "__len__") or len(w) != 2:
            raise ValueError(f"q_weights: expected a list of 2 numbers [u_mid, q], got {w!r}")
        for i, v in enumerate(w):
            require(f"q_weights[{i}]", v, low=0.0)
        object.__setattr__(self, "q_weights", tuple(float(v) for v in w))
        require("integral_weight", self.integral_weight, low=0.0, low_open=True)
        require("r_weight", self.r_weight, low=0.0, low_open=True)
        require("torque_min", self.torque_min)
        require("torque_max", self.torque_max)
        if not self.torque_min < self.torque_max:
            raise ValueError(f"torque_min: must be < torque_max={self.torque_max}, got {self.torque_min}")
        require("torque_rate_max", self.torque_rate_max, low=0.0, low_open=True)
        if not isinstance(self.feedforward, bool):
            raise ValueError(f"feedforward: expected true or false, got {self.feedforward!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "LQSettings":
        return settings_from_mapping(cls, data, "LQ settings")

    @classmethod
    def from_yaml(cls, path: str | Path) -> "LQSettings":
        return settings_from_yaml(cls, path, "LQ settings")

    def to_dict(self) -> dict[str, Any]:
        return settings_to_dict(self)


def lq_integral_problem(plant: PlantMatrices, settings: LQSettings):
    """The augmented discrete problem (A_a, B_a, Q_a, R) of the module docstring.

    Returns
    -------
    A_a : ndarray (n+1, n+1)
    B_a : ndarray (n+1, 1)
    Q_a : ndarray (n+1, n+1)
    R : ndarray (1, 1)
    """
    if plant.Ts is None or not plant.Ts > 0:
        raise ValueError("linear model: the integral action needs the sample time Ts > 0")
    n = plant.n
    A_a = np.zeros((n + 1, n + 1))
    A_a[:n, :n] = plant.A
    A_a[n, :n] = -plant.Ts * plant.q_row
    A_a[n, n] = 1.0
    B_a = np.zeros((n + 1, 1))
    B_a[:n, 0] = plant.B
    Q_a = np.zeros((n + 1, n + 1))
    Q_a[:n, :n] = plant.C.T @ np.diag(settings.q_weights) @ plant.C
    Q_a[n, n] = settings.integral_weight
    return A_a, B_a, Q_a, np.array([[settings.r_weight]])


class LQIntegral(ResyncsAppliedTorque):
    """Discrete LQ state feedback with integral action on the hub angle.

    Parameters
    ----------
    dlin : DiscreteLinearModel
        Discretised linear model with ``Ts``.
    settings : LQSettings, optional
    equilibrium : callable, optional
        ``equilibrium(q_ref) -> (x_ref (n,), z_ref)``, e.g. from the nonlinear model's
        ``equilibrium``. Called only when the set-point changes. Default: `linear_equilibrium`.

    Attributes
    ----------
    K : ndarray, shape (1, n+1)
        Gain [K_x, K_w] on the augmented state.
    """

    def __init__(self, dlin: Any, settings: LQSettings | None = None,
                 equilibrium: Callable[[float], tuple[Any, float]] | None = None) -> None:
        self.settings = settings if settings is not None else LQSettings()
        if not isinstance(self.settings, LQSettings):
            raise TypeError(f"settings: expected LQSettings, got {type(self.settings).__name__}")
        self.plant = plant_matrices(dlin)
        self.n_state = self.plant.n
        A_a, B_a, Q_a, R = lq_integral_problem(self.plant, self.settings)
        # Imported here, not at the top: LQSettings is in the controller table
        # (construction.py), which flexlink-bringup and scenario_node import; they never design
        # a gain and need not pay scipy.linalg's import (docs/performance.md, "Start-up").
        import scipy.linalg
        P = scipy.linalg.solve_discrete_are(A_a, B_a, Q_a, R)
        self.K = np.linalg.solve(R + B_a.T @ P @ B_a, B_a.T @ P @ A_a)
        self._K_x = self.K[0, : self.n_state].copy()
        self._K_w = float(self.K[0, self.n_state])
        self._equilibrium_fn = equilibrium
        self.reset()

    @property
    def integral(self) -> float:
        """The integral of the angle error w [rad s] (handed to a re-tuned controller)."""
        return self._w

    def carry_over(self) -> dict[str, float]:
        """What a successor built with new settings continues from: the integral."""
        return {"integral": self._w}

    def run_metrics(self) -> dict:
        """No run metrics of its own."""
        return {}

    def reset(self, z_prev: float | None = None, integral: float = 0.0) -> None:
        """Start a new run with the integral ``integral`` and the previous torque ``z_prev``."""
        self._w = float(integral)
        self._z_prev = self.plant.z_e if z_prev is None else float(z_prev)
        if not (math.isfinite(self._w) and math.isfinite(self._z_prev)):
            raise ValueError("reset: z_prev and integral must be finite")
        self._cached_q_ref: float | None = None
        self._x_ref = self.plant.x_e
        self._z_ref = self.plant.z_e

    def _reference(self, q_ref: float) -> tuple[np.ndarray, float]:
        if q_ref != self._cached_q_ref:
            if self._equilibrium_fn is None:
                x_ref, z_ref = linear_equilibrium(self.plant, q_ref)
            else:
                x_ref, z_ref = self._equilibrium_fn(q_ref)
                x_ref = np.asarray(x_ref, dtype=float).reshape(-1)
                if x_ref.shape != (self.n_state,):
                    raise ValueError(f"equilibrium({q_ref}) must return x_ref of shape ({self.n_state},)")
            self._x_ref, self._z_ref = x_ref, float(z_ref)
            self._cached_q_ref = q_ref
        return self._x_ref, self._z_ref

    def observe(self, x_hat: Any, q_ref: float) -> None:
        """A sample that gets no command (it came too late to answer): the plant holds the
        previous torque through it; the integral of the angle error still runs, as in ``step``
        for an unsaturated law. Non-finite input is ignored."""
        x = self._plant_state(x_hat)
        q_ref = float(q_ref)
        if math.isfinite(q_ref) and np.all(np.isfinite(x)):
            self._w += self.plant.Ts * self._angle_error(x, q_ref)

    def _plant_state(self, x_hat: Any) -> np.ndarray:
        """The plant's n states of an estimate (trailing observer states dropped), shape-checked."""
        x = np.asarray(x_hat, dtype=float)
        if x.ndim != 1 or x.size < self.n_state:
            raise ValueError(f"x_hat: expected shape ({self.n_state},) (extra trailing entries "
                             f"allowed), got {x.shape}")
        return x[: self.n_state]

    def _angle_error(self, x: np.ndarray, q_ref: float) -> float:
        return q_ref - float(self.plant.q_row @ (x - self.plant.x_e)) - self.plant.y_e[1]

    def step(self, x_hat: Any, q_ref: float) -> ControlResult:
        """Torque for this sample from the absolute estimate ``x_hat`` (extra trailing entries,
        e.g. observer disturbance states, are ignored) and the set-point ``q_ref`` [rad]."""
        t0 = time.perf_counter()
        x = self._plant_state(x_hat)
        s = self.settings
        q_ref = float(q_ref)
        if not (math.isfinite(q_ref) and np.all(np.isfinite(x))):
            z = self._z_prev  # hold: no finite law to apply
            return ControlResult(z, "hold", time.perf_counter() - t0, 0, {"reason": "invalid_input"})
        x_ref, z_ref = self._reference(q_ref)
        z_ff = z_ref if s.feedforward else 0.0
        z_raw = z_ff - float(self._K_x @ (x - x_ref)) - self._K_w * self._w
        z = min(max(z_raw, self._z_prev - s.torque_rate_max), self._z_prev + s.torque_rate_max)
        z = min(max(z, s.torque_min), s.torque_max)
        error = self._angle_error(x, q_ref)
        saturated = z != z_raw
        # Conditional integration: freeze w while saturation holds the torque back from the law.
        if not saturated or (z_raw - z) * (-self._K_w * error) < 0:
            self._w += self.plant.Ts * error
        self._z_prev = z
        return ControlResult(z, "solved", time.perf_counter() - t0, 0,
                             {"saturated": bool(saturated), "integral": self._w})
