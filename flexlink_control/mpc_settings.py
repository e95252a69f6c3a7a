"""Settings of the incremental MPC (paper section IV, Table II), validated on construction.

The settings are a frozen dataclass so a controller built from them cannot be changed behind its
back; `MPCSettings.from_yaml` / `MPCSettings.from_dict` read the presets in ``config/`` and
`MPCSettings.to_dict` writes them back. Every invalid value raises `ValueError` naming the field
and the allowed range, because these files are edited by hand.

Units: torque in N m, torque rate in N m per *sample* (the QP works on the per-sample increments
of eq. (8)), outputs y = [u_mid (rad), q (rad)].
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .settings_io import settings_from_yaml, settings_to_dict

__all__ = ["MPCSettings", "QP_BACKENDS"]

_DEG = math.pi / 180.0

#: Accepted values of ``qp_backend`` (the classes are in `flexlink_control.qp_backends`; listed
#: here so the settings load without importing any solver).
QP_BACKENDS = ("daqp", "osqp")


def _finite(value: Any) -> bool:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too large for a float
        return False


@dataclass(frozen=True)
class MPCSettings:
    """Tuning and limits of `IncrementalMPC`.

    Parameters
    ----------
    prediction_horizon : int
        Hp, number of predicted samples (Table II: 400 in Test 1, 500 in Test 2).
    control_horizon : int
        Hc, number of free torque increments, 1 <= Hc <= Hp (Table II: 10).
    prediction_max_frequency_hz : float
        Reduced-order prediction model: only the modes of the linear model up to this natural
        frequency [Hz] predict (modal truncation, `flexlink_control.model_reduction`); the
        observer keeps the full model. 0 (the default, the paper's) predicts with every mode.
    q_weights : tuple of 2 float
        Diagonal of Q on y = [u_mid, q]. Note the paper's Q(1,1) is on the angle q and Q(2,2) on
        the vibration u6, so Table II Test 1 is ``q_weights = (3000, 300)`` here.
    r_weight : float
        R on the torque increments (> 0 so the QP is strictly convex).
    torque_min, torque_max : float
        Actuator torque bounds [N m] (eq. 16).
    torque_rate_min, torque_rate_max : float
        Bounds on one torque increment [N m per sample] (eq. 16).
    output_min, output_max : tuple of 2 float
        Soft bounds on y = [u_mid (rad), q (rad)] over the horizon (eq. 16): hub range about
        +-25 deg from vertical (paper section III), mid-span rotation a few 1e-2 rad.
    output_constraints : bool
        Impose the output bounds at all (default). False leaves only the torque and rate bounds
        (the bench's "without output constraints").
    output_constraint_stride : int
        The output bounds are imposed at prediction steps stride, 2 stride, ..., Hp only: this
        keeps the QP small (the outputs are smooth on that time scale) and is why a step of the MPC
        costs tens of microseconds rather than milliseconds.
    slack_weight_linear, slack_weight_quadratic : float
        Penalty on the slack of the soft output bounds, rho_1 s + rho_2 s^2, one slack per output.
        The linear term makes the penalty exact (no violation while a feasible plan exists).
    qp_backend : str
        QP solver, one of ``QP_BACKENDS``: ``"daqp"`` (dual active set, dense; the default: the
        fastest at the p99 and exact, see ``docs/control.md``) or ``"osqp"`` (ADMM).
    qp_certificate_tol : float
        Tolerance of the KKT certificate checked after every solve (scaled residuals, see
        `flexlink_control.qp_certificate`); a solution above it is counted as uncertified.
    solver_max_iter : int
        Iteration budget per step (of the chosen back-end).
    solver_time_limit_s : float
        Time budget per step [s] (DAQP and OSQP); 0 disables it.
    solver_eps_abs, solver_eps_rel : float
        Tolerances of OSQP; DAQP solves to round-off.
    fallback_after_failures : int
        Number of consecutive failed solves after which the safe fallback law is used (see
        ``docs/control.md``, failure policy).
    """

    #: The closed range each field lies in whatever the others are: [low, high] (None: open),
    #: published as the parameters' FloatingPointRange / IntegerRange (flexlink_ros). The
    #: coupled rules (Hc <= Hp, torque_min < torque_max, ...) and the open bounds (r_weight > 0)
    #: are checked by ``__post_init__``; test_mpc_settings checks the two agree.
    PARAMETER_RANGES = {
        "prediction_horizon": (1, 5000), "control_horizon": (1, 5000),
        "prediction_max_frequency_hz": (0.0, 1e6), "r_weight": (0.0, None),
        "torque_rate_min": (None, 0.0), "torque_rate_max": (0.0, None),
        "output_constraint_stride": (1, 5000), "slack_weight_linear": (0.0, None),
        "slack_weight_quadratic": (0.0, None), "qp_certificate_tol": (0.0, 1e-2),
        "solver_max_iter": (1, 100000), "solver_time_limit_s": (0.0, 1.0),
        "solver_eps_abs": (0.0, 1.0), "solver_eps_rel": (0.0, 1.0),
        "fallback_after_failures": (1, 10000)}

    prediction_horizon: int = 400
    control_horizon: int = 10
    prediction_max_frequency_hz: float = 0.0
    q_weights: tuple[float, float] = (3000.0, 300.0)
    r_weight: float = 1.0
    torque_min: float = -10.0
    torque_max: float = 10.0
    torque_rate_min: float = -0.5
    torque_rate_max: float = 0.5
    output_min: tuple[float, float] = (-0.03, -25.0 * _DEG)
    output_max: tuple[float, float] = (0.03, 25.0 * _DEG)
    output_constraints: bool = True
    output_constraint_stride: int = 20
    slack_weight_linear: float = 1.0e3
    slack_weight_quadratic: float = 1.0e5
    qp_backend: str = "daqp"
    qp_certificate_tol: float = 1.0e-6
    solver_max_iter: int = 1000
    solver_time_limit_s: float = 0.0
    solver_eps_abs: float = 1.0e-5
    solver_eps_rel: float = 1.0e-5
    fallback_after_failures: int = 5

    def __post_init__(self) -> None:
        for name in ("q_weights", "output_min", "output_max"):
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
                raise ValueError(f"{name}: expected a list of 2 numbers [u_mid, q], got {value!r}")
            if not all(_finite(v) for v in value):
                raise ValueError(f"{name}: expected 2 finite numbers [u_mid, q], got {value!r}")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        for name in ("prediction_horizon", "control_horizon", "output_constraint_stride",
                     "solver_max_iter", "fallback_after_failures"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError(f"{name}: expected an integer, got {value!r}")
        for f in dataclasses.fields(self):
            if f.type in ("float",) and not _finite(getattr(self, f.name)):
                raise ValueError(f"{f.name}: expected a finite number, got {getattr(self, f.name)!r}")
            if f.type == "float":
                object.__setattr__(self, f.name, float(getattr(self, f.name)))

        if not isinstance(self.qp_backend, str) or self.qp_backend not in QP_BACKENDS:
            raise ValueError(f"qp_backend: expected one of {list(QP_BACKENDS)}, got {self.qp_backend!r}")
        if not 0 < self.qp_certificate_tol <= 1e-2:
            raise ValueError(f"qp_certificate_tol: must be in (0, 1e-2], got {self.qp_certificate_tol}")
        if self.qp_backend == "daqp" and (self.solver_eps_abs, self.solver_eps_rel) != (1.0e-5, 1.0e-5):
            raise ValueError(
                "solver_eps_abs/solver_eps_rel: tolerances of OSQP only; DAQP solves to round-off, "
                f"so leave them at 1e-5 or set qp_backend: osqp (got {self.solver_eps_abs}, "
                f"{self.solver_eps_rel})")
        if not isinstance(self.output_constraints, bool):
            raise ValueError(f"output_constraints: expected true or false, got {self.output_constraints!r}")
        hp, hc = self.prediction_horizon, self.control_horizon
        if not 1 <= hp <= 5000:
            raise ValueError(f"prediction_horizon: must be in [1, 5000], got {hp}")
        if not 1 <= hc <= hp:
            raise ValueError(f"control_horizon: must be in [1, prediction_horizon={hp}], got {hc}")
        if not 0 <= self.prediction_max_frequency_hz <= 1e6:
            raise ValueError(f"prediction_max_frequency_hz: must be in [0, 1e6] Hz (0 = every "
                             f"mode), got {self.prediction_max_frequency_hz}")
        if any(w < 0 for w in self.q_weights):
            raise ValueError(f"q_weights: must be >= 0, got {self.q_weights}")
        if not self.r_weight > 0:
            raise ValueError(f"r_weight: must be > 0 (strictly convex QP), got {self.r_weight}")
        if not self.torque_min < self.torque_max:
            raise ValueError(f"torque_min: must be < torque_max={self.torque_max}, got {self.torque_min}")
        if not (self.torque_rate_min < 0 < self.torque_rate_max):
            raise ValueError(
                "torque_rate_min/torque_rate_max: need torque_rate_min < 0 < torque_rate_max "
                f"(holding the torque must be allowed), got [{self.torque_rate_min}, {self.torque_rate_max}]")
        for i, label in enumerate(("u_mid", "q")):
            if not self.output_min[i] < self.output_max[i]:
                raise ValueError(f"output_min: {label} lower bound {self.output_min[i]} must be < "
                                 f"output_max {self.output_max[i]}")
        if not 1 <= self.output_constraint_stride <= hp:
            raise ValueError(f"output_constraint_stride: must be in [1, prediction_horizon={hp}], "
                             f"got {self.output_constraint_stride}")
        for name in ("slack_weight_linear", "slack_weight_quadratic"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if self.slack_weight_linear == 0 and self.slack_weight_quadratic == 0:
            raise ValueError("slack_weight_linear/slack_weight_quadratic: at least one must be > 0")
        if not 1 <= self.solver_max_iter <= 100000:
            raise ValueError(f"solver_max_iter: must be in [1, 100000], got {self.solver_max_iter}")
        if not 0 <= self.solver_time_limit_s <= 1.0:
            raise ValueError(f"solver_time_limit_s: must be in [0, 1] s (0 = no limit), "
                             f"got {self.solver_time_limit_s}")
        for name in ("solver_eps_abs", "solver_eps_rel"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name}: must be in (0, 1], got {getattr(self, name)}")
        if not 1 <= self.fallback_after_failures <= 10000:
            raise ValueError(f"fallback_after_failures: must be in [1, 10000], "
                             f"got {self.fallback_after_failures}")

    # ------------------------------------------------------------------ I/O
    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Names of all settings (the keys allowed in a YAML preset)."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "MPCSettings":
        """Build settings from a mapping; missing keys take the defaults.

        Raises
        ------
        ValueError
            On unknown keys (listing the allowed ones) or invalid values.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"MPC settings: expected a mapping of field -> value, got {type(data).__name__}")
        unknown = sorted(set(data) - set(cls.field_names()), key=repr)  # YAML keys may mix types
        if unknown:
            raise ValueError(f"MPC settings: unknown key(s) {unknown}; allowed: {list(cls.field_names())}")
        return cls(**dict(data))

    @classmethod
    def from_yaml(cls, path: str | Path) -> "MPCSettings":
        """Load a preset such as ``config/mpc_test1.yaml`` (a flat mapping of fields)."""
        return settings_from_yaml(cls, path, "MPC settings")

    def to_dict(self) -> dict[str, Any]:
        """Plain-Python mapping (lists for tuples) that `from_dict` reads back."""
        return settings_to_dict(self)

    def replace(self, **changes: Any) -> "MPCSettings":
        """Validated copy with some fields changed."""
        unknown = sorted(set(changes) - set(self.field_names()))
        if unknown:
            raise ValueError(f"MPC settings: unknown key(s) {unknown}; allowed: {list(self.field_names())}")
        return dataclasses.replace(self, **changes)
