"""One place that knows every estimator and controller, and how to build each from settings.

The nodes, the offline experiment, the bring-up and the report all build observers and
controllers here, so a lock-step run through topics and the offline run start from the same
objects, and adding a controller or an estimator means adding one entry below.

Examples
--------
>>> from flexlink_model import FlexibleLinkModel, LinkParameters
>>> model = FlexibleLinkModel(LinkParameters())
>>> settings = load_controller_settings("lq")
>>> ctrl = build_controller("lq", model, settings, period=1e-3)
>>> type(ctrl).__name__
'LQIntegral'
"""
from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from flexlink_common.config_files import config_path

__all__ = ["ControllerKind", "EstimatorKind", "CONTROLLERS", "ESTIMATORS",
           "load_controller_settings", "load_estimator_settings", "build_controller",
           "build_estimator", "controller_kind", "estimator_kind", "controller_for_node",
           "CONTROLLER_ENTRY_POINTS", "GENERIC_CONTROLLER_NODE"]

#: The entry-point group where an installed package registers its controllers: each entry
#: point, named like the controller, refers to a :class:`ControllerKind`.
CONTROLLER_ENTRY_POINTS = "flexlink.controllers"
#: The node that runs a controller from outside the package (its parameter ``controller``).
GENERIC_CONTROLLER_NODE = "controller_node"


@dataclass(frozen=True)
class ControllerKind:
    """A controller the system can run.

    Attributes
    ----------
    name : str
        Registry key (``--controller``, scenario files).
    node : str
        Executable and node name that runs it.
    default_settings : str
        Preset in ``config/`` used when no settings are given; ``""``: the settings class's
        defaults (``settings_type()``).
    description : str
    settings_type : type
        Settings class with ``from_yaml(path)``, ``from_dict(d)`` and ``to_dict()``.
    make : callable
        ``make(model, dlin, settings) -> controller`` meeting
        :class:`flexlink_control.protocols.Controller`.
    candidate_grid : callable, optional
        ``candidate_grid(base, angle_scales, vibration_scales, horizons) -> list of settings
        mappings``: what ``flexlink-tune`` searches (None: the tuner's own grid for the built-in
        controllers, else not tunable).
    """

    name: str
    node: str
    default_settings: str
    description: str
    settings_type: type
    make: Callable[[Any, Any, Any], Any]
    candidate_grid: Callable[..., list] | None = None


@dataclass(frozen=True)
class EstimatorKind:
    """An observer the system can run (same fields as :class:`ControllerKind`, ``make`` takes
    ``(model, dlin, settings, period)``)."""

    name: str
    default_settings: str
    description: str
    settings_type: type
    make: Callable[[Any, Any, Any, float], Any]


def _make_mpc(model, dlin, settings):
    from .mpc import IncrementalMPC
    # The output reference at a set-point is the nonlinear gravity equilibrium
    # [u_mid_e(q_ref), q_ref]: the beam is bent at rest, and a zero vibration reference would
    # fight the angle reference (a steady-state error).
    return IncrementalMPC(dlin, settings,
                          reference=lambda q_ref: model.outputs(model.equilibrium(q_ref).x))


def _make_lq(model, dlin, settings):
    from .lq import LQIntegral

    def equilibrium(q_ref):
        eq = model.equilibrium(q_ref)
        return eq.x, eq.torque

    return LQIntegral(dlin, settings, equilibrium=equilibrium)


def _make_kalman(model, dlin, settings, period):
    from .kalman import KalmanObserver
    return KalmanObserver(dlin, settings)


def _make_ekf(model, dlin, settings, period):
    from .ekf import ExtendedKalmanFilter
    return ExtendedKalmanFilter(model, period, settings)


def _settings_types():
    from .kalman_settings import KalmanSettings
    from .lq import LQSettings
    from .mpc_settings import MPCSettings
    return MPCSettings, LQSettings, KalmanSettings


_MPC_SETTINGS, _LQ_SETTINGS, _KALMAN_SETTINGS = _settings_types()

#: Every controller, by registry key.
CONTROLLERS: dict[str, ControllerKind] = {
    "mpc": ControllerKind("mpc", "mpc_node", "mpc_robust",
                          "incremental MPC with output, torque and torque-rate constraints "
                          "(paper section IV)", _MPC_SETTINGS, _make_mpc),
    "lq": ControllerKind("lq", "lq_node", "lq",
                         "LQ with integral action (paper section VII)", _LQ_SETTINGS, _make_lq),
}

#: Every estimator, by registry key.
ESTIMATORS: dict[str, EstimatorKind] = {
    "kalman": EstimatorKind("kalman", "kalman",
                            "stationary Kalman filter on the linear model (paper eq. 17)",
                            _KALMAN_SETTINGS, _make_kalman),
    "ekf": EstimatorKind("ekf", "kalman", "extended Kalman filter on the nonlinear model",
                         _KALMAN_SETTINGS, _make_ekf),
}


def controller_kind(name: str) -> ControllerKind:
    """The controller ``name``: a key of :data:`CONTROLLERS`, an entry point of the group
    :data:`CONTROLLER_ENTRY_POINTS` (an installed plugin), or ``"package.module:ATTRIBUTE"``
    naming a :class:`ControllerKind` in a module on the Python path (imported here, so a node
    process or a sweep worker reaches it by the name alone). A ValueError says what is allowed."""
    kind = CONTROLLERS.get(name) if isinstance(name, str) else None
    if kind is not None:
        return kind
    if isinstance(name, str) and ":" in name:
        kind = _import_kind(name)
    else:
        # Imported here: only a plugin name needs the installed distributions' entry points,
        # and importlib.metadata costs every process that imports this table (flexlink-bringup,
        # each controller node) its import at start-up (docs/performance.md, "Start-up").
        from importlib.metadata import entry_points
        found = (entry_points(group=CONTROLLER_ENTRY_POINTS, name=name)
                 if isinstance(name, str) else ())
        if not found:
            plugins = sorted(ep.name for ep in entry_points(group=CONTROLLER_ENTRY_POINTS))
            raise ValueError(f"unknown controller {name!r}: expected one of {sorted(CONTROLLERS)}"
                             f"{', the installed ' + ', '.join(plugins) if plugins else ''}, or "
                             "'package.module:ATTRIBUTE' naming a ControllerKind")
        kind = next(iter(found)).load()
        where = f"entry point {name!r} of {CONTROLLER_ENTRY_POINTS}"
        if not isinstance(kind, ControllerKind):
            raise ValueError(f"{where} is a {type(kind).__name__}, not a ControllerKind")
    return kind


def _import_kind(spec: str) -> ControllerKind:
    module_name, _, attribute = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"controller {spec!r}: cannot import {module_name!r} ({exc}); it must "
                         "be on the Python path (PYTHONPATH) of every process that runs it") from None
    kind = getattr(module, attribute, None)
    if not isinstance(kind, ControllerKind):
        raise ValueError(f"controller {spec!r}: {module_name}.{attribute} is "
                         f"{'missing' if kind is None else 'a ' + type(kind).__name__}, "
                         "expected a ControllerKind")
    # Named by the spec: the name every process, node parameter and report then passes on.
    return dataclasses.replace(kind, name=spec)


def estimator_kind(name: str) -> EstimatorKind:
    """The registry entry ``name``; a ValueError lists the choices otherwise."""
    try:
        return ESTIMATORS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown estimator {name!r}: expected one of {sorted(ESTIMATORS)}") from None


def controller_for_node(node_name: str) -> ControllerKind | None:
    """The controller a node (by its name, e.g. ``mpc_node``) runs, or None."""
    return next((k for k in CONTROLLERS.values() if k.node == node_name), None)


def _load(settings_type, default: str, source):
    if isinstance(source, settings_type):
        return source
    if source is None or source == "":
        if not default:
            return settings_type()
        source = default
    if isinstance(source, dict):
        return settings_type.from_dict(source)
    if isinstance(source, (str, Path)):
        return settings_type.from_yaml(config_path(str(source)))
    raise TypeError(f"settings: expected a preset name, a YAML path, a mapping or a "
                    f"{settings_type.__name__}, got {type(source).__name__}")


def load_controller_settings(name: str, source=None):
    """Settings of controller ``name`` from a preset name, a YAML path, a mapping or a settings
    object (returned as it is); None or "" gives the controller's default preset."""
    kind = controller_kind(name)
    return _load(kind.settings_type, kind.default_settings, source)


def load_estimator_settings(name: str, source=None):
    """Settings of estimator ``name`` (as :func:`load_controller_settings`)."""
    kind = estimator_kind(name)
    return _load(kind.settings_type, kind.default_settings, source)


def build_controller(name: str, model, settings, period: float, linearization_angle: float = 0.0,
                     dlin=None):
    """Controller ``name`` on ``model``'s linearisation at ``linearization_angle`` [rad],
    discretised with ``period`` [s] (or on ``dlin`` when given)."""
    kind = controller_kind(name)
    if dlin is None:
        dlin = model.linearize(linearization_angle).discretize(period)
    return kind.make(model, dlin, load_controller_settings(name, settings))


def build_estimator(name: str, model, settings, period: float, linearization_angle: float = 0.0,
                    dlin=None):
    """Estimator ``name`` for ``model`` sampled every ``period`` [s] (the stationary filter on
    the linearisation at ``linearization_angle`` [rad], or on ``dlin`` when given)."""
    kind = estimator_kind(name)
    if dlin is None and name == "kalman":
        dlin = model.linearize(linearization_angle).discretize(period)
    return kind.make(model, dlin, load_estimator_settings(name, settings), period)
