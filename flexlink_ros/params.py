"""Declared ROS parameters with descriptors, range checks and clear messages.

Every tunable of a flexlink node is declared from a :class:`ParameterSpec`, which becomes a
``rcl_interfaces/ParameterDescriptor`` (type, description, ``FloatingPointRange`` /
``IntegerRange``), so ``ros2 param describe`` shows the allowed values.

rclpy already enforces descriptor ranges: at declare time an out-of-range override (from
``--ros-args -p`` or ``--params-file``) raises ``InvalidParameterValueException`` with a message
that does not say what the parameter is for, and a wrong type raises
``InvalidParameterTypeException``; at run time ``set_parameters`` is refused with a reason.
Allowed *choices* (for strings) have no descriptor field, so they are checked here. This module
turns all of these into one kind of message, ``"parameter 'NAME' = VALUE is not allowed: must be
RANGE (DESCRIPTION)"``, raised as :class:`ParameterConfigError` at start-up (``node_main.run``
logs it and exits with code 2) and returned as the refusal reason at run time.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import yaml

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

__all__ = ["ParameterSpec", "ParameterConfigError", "declare_parameters", "check_value",
           "LINK_PARAMETERS_FILE", "ParametersDescribed", "describing", "describing_active",
           "format_parameters", "command_line_parameters", "ros_assignments", "BUILTIN_PARAMETERS"]

_INT64_MIN, _INT64_MAX = -2**63, 2**63 - 1

_TYPE_OF = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}
_TYPE_NAME = {bool: "bool", int: "integer", float: "double", str: "string"}


def _article(word: str) -> str:
    return ("an " if word[0] in "aeiou" else "a ") + word


class ParameterConfigError(ValueError):
    """A parameter value is not allowed (wrong type, out of range, not one of the choices)."""


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter.

    Parameters
    ----------
    name : str
        Parameter name (dots allowed for groups, e.g. ``"mpc.horizon"``).
    default : bool | int | float | str | list
        Default value; its Python type is the parameter's type unless ``type`` is given.
    description : str
        What it is, with its unit, e.g. ``"control period [s]"``.
    min_value, max_value : float or int, optional
        Inclusive bounds (either may be left open). Only for int and float parameters.
    choices : sequence, optional
        Allowed values (typically for strings).
    type : type, optional
        ``bool``, ``int``, ``float``, ``str`` or ``list`` (defaults to ``type(default)``).
    read_only : bool
        If true the value can only be set at start-up.
    """

    name: str
    default: Any
    description: str
    min_value: float | int | None = None
    max_value: float | int | None = None
    choices: Sequence[Any] | None = None
    type: type | None = None
    read_only: bool = False

    def __post_init__(self):
        ptype = self.value_type
        if ptype not in (bool, int, float, str, list):
            raise TypeError(f"parameter spec {self.name!r}: unsupported type {ptype!r}")
        if (self.min_value is not None or self.max_value is not None) and ptype not in (int, float):
            raise TypeError(f"parameter spec {self.name!r}: a range needs an int or float type")
        if self.choices is not None:
            object.__setattr__(self, "choices", tuple(self.choices))
        problem = _problem(self, self.default)
        if problem:
            raise ValueError(f"parameter spec {self.name!r}: default {self.default!r} {problem}")

    @property
    def value_type(self) -> type:
        return self.type if self.type is not None else type(self.default)

    def allowed(self) -> str:
        """Human-readable description of the allowed values."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo = "-inf" if self.min_value is None else repr(self.min_value)
        hi = "inf" if self.max_value is None else repr(self.max_value)
        if self.min_value is None and self.max_value is None:
            return _article(_TYPE_NAME.get(self.value_type, "list"))
        return f"{_article(_TYPE_NAME[self.value_type])} in [{lo}, {hi}]"

    def descriptor(self) -> ParameterDescriptor:
        ptype = self.value_type
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.choices is not None:
            d.additional_constraints = self.allowed()
        if ptype is float and (self.min_value is not None or self.max_value is not None):
            d.floating_point_range = [FloatingPointRange(
                from_value=-math.inf if self.min_value is None else float(self.min_value),
                to_value=math.inf if self.max_value is None else float(self.max_value),
                step=0.0)]
        elif ptype is int and (self.min_value is not None or self.max_value is not None):
            d.integer_range = [IntegerRange(
                from_value=_INT64_MIN if self.min_value is None else int(self.min_value),
                to_value=_INT64_MAX if self.max_value is None else int(self.max_value),
                step=1)]
        return d


def _problem(spec: ParameterSpec, value: Any) -> str | None:
    """Return why ``value`` is not allowed for ``spec``, or None if it is."""
    ptype = spec.value_type
    if ptype is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"is not a number: must be {spec.allowed()}"
        if not math.isfinite(value):
            return f"is not finite: must be {spec.allowed()}"
    elif ptype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            return f"is not an integer: must be {spec.allowed()}"
    elif ptype is not list and not isinstance(value, ptype):
        return f"has the wrong type: must be {spec.allowed()}"
    if spec.min_value is not None and value < spec.min_value:
        return f"is out of range: must be {spec.allowed()}"
    if spec.max_value is not None and value > spec.max_value:
        return f"is out of range: must be {spec.allowed()}"
    if spec.choices is not None and value not in spec.choices:
        return f"is not allowed: must be {spec.allowed()}"
    return None


def _message(spec: ParameterSpec, value: Any, problem: str) -> str:
    return f"parameter '{spec.name}' = {value!r} {problem} ({spec.description})"


def _override(node, name: str):
    """The value given for ``name`` on the command line / in a params file (for messages)."""
    # rclpy keeps overrides in a private dict; fall back to a placeholder if that changes.
    param = getattr(node, "_parameter_overrides", {}).get(name)
    return param.value if param is not None else "<override>"


#: The link model of a node (sim, estimator, controllers): the same parameter in each.
LINK_PARAMETERS_FILE = ParameterSpec(
    "link_parameters_file", "",
    "YAML file of link parameters (flexlink_model); empty = paper Table I defaults",
    read_only=True)


#: How often a node publishes its status on /diagnostics: the name and default of ROS's
#: diagnostic_updater, so a parameter file written for other drivers means the same here. Fixed at
#: start-up (the status timer is made once).
DIAGNOSTICS_PERIOD = ParameterSpec(
    "diagnostic_updater.period", 1.0,
    "period of this node's status on /diagnostics [s], wall clock",
    min_value=0.01, max_value=60.0, read_only=True)


def check_value(spec: ParameterSpec, value: Any) -> None:
    """Raise :class:`ParameterConfigError` if ``value`` is not allowed for ``spec``."""
    problem = _problem(spec, value)
    if problem:
        raise ParameterConfigError(_message(spec, value, problem))


class ParametersDescribed(Exception):
    """Raised by :func:`declare_parameters` in :func:`describing` mode, carrying the specs: the
    node's constructor stops there, before it opens a device or starts a loop."""

    def __init__(self, specs: Sequence[ParameterSpec]):
        super().__init__(f"{len(specs)} parameter specs")
        self.specs = list(specs)


_DESCRIBING = []


def describing_active() -> bool:
    """True inside :func:`describing` (the node is only being described)."""
    return bool(_DESCRIBING)


class describing:
    """Context manager: while active, :func:`declare_parameters` raises
    :class:`ParametersDescribed` instead of declaring (``--help``, docs/nodes.md). A node
    declares its parameters first thing after ``Node.__init__``, in one call or in several
    whose last one alone has ``refuse_unknown=True``."""

    def __enter__(self):
        _DESCRIBING.append([])
        return self

    def __exit__(self, *exc):
        _DESCRIBING.pop()
        return False


def _default_text(spec: ParameterSpec) -> str:
    if spec.value_type is bool:
        return str(spec.default).lower()
    if spec.value_type is str:
        return repr(spec.default) if spec.default else "''"
    return repr(spec.default)


def format_parameters(specs: Sequence[ParameterSpec]) -> str:
    """The parameters as plain text for ``--help``: name, type, default, allowed values,
    whether it can change at run time, and the description."""
    lines = []
    for spec in specs:
        kind = _TYPE_NAME.get(spec.value_type, "list")
        mode = "read-only" if spec.read_only else "writable at run time"
        lines.append(f"  {spec.name} ({kind}, default {_default_text(spec)}, {mode})")
        allowed = spec.allowed()
        if spec.choices is not None or spec.min_value is not None or spec.max_value is not None:
            lines.append(f"      allowed: {allowed}")
        lines.append(f"      {spec.description}")
    return "\n".join(lines)


def ros_assignments(argv: Sequence[str], flags: Sequence[str]) -> list[tuple[str, str]]:
    """``(name, value)`` of every ``FLAG name:=value`` (``flags`` e.g. ``("-r", "--remap")``)
    in the ``--ros-args`` sections of ``argv``, in order."""
    out, in_ros = [], False
    argv = list(argv)
    for i, arg in enumerate(argv):
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg in flags and i + 1 < len(argv):
            name, sep, value = argv[i + 1].partition(":=")
            if sep:
                out.append((name, value))
    return out


def command_line_parameters(argv: Sequence[str]) -> list[tuple[str, str]]:
    """``(name, value)`` of every ``-p name:=value`` / ``--param name:=value`` in the
    ``--ros-args`` sections of ``argv``."""
    return ros_assignments(argv, ("-p", "--param"))


def declare_parameters(node, specs: Iterable[ParameterSpec],
                       on_change: Callable[[Mapping[str, Any]], None] | None = None,
                       refuse_unknown: bool = True) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` and return their start-up values by name.

    Parameters
    ----------
    node : rclpy.node.Node
    specs : iterable of ParameterSpec
    on_change : callable, optional
        Called with ``{name: new_value}`` after a run-time change of these parameters was
        accepted. Without it, nodes read ``node.get_parameter(name).value`` when they need it.
    refuse_unknown : bool
        Check the node's params-file section for undeclared names (default). A node that
        declares its parameters in several calls passes False to all but the last, which then
        checks against everything declared on the node.

    Returns
    -------
    dict
        ``{name: value}`` after overrides from the command line / params file.

    Raises
    ------
    ParameterConfigError
        If an override has the wrong type or is out of range / not one of the choices; the
        message names the parameter, the value and what is allowed.
    """
    specs = list(specs)
    if _DESCRIBING:
        # A node that declares in several calls passes refuse_unknown=False to all but the
        # last: those declare (the node needs their values to go on) and are collected.
        _DESCRIBING[-1].extend(specs)
        if refuse_unknown:
            raise ParametersDescribed(_DESCRIBING[-1])
    by_name = {s.name: s for s in specs}
    values = {}
    for spec in specs:
        try:
            param = node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except InvalidParameterValueException:
            # rclpy refused an out-of-range override (command line or params file).
            raise ParameterConfigError(_message(
                spec, _override(node, spec.name),
                f"is out of range: must be {spec.allowed()}")) from None
        except InvalidParameterTypeException:
            hint = " (write a double with a decimal point, e.g. 1.0)" if spec.value_type is float else ""
            raise ParameterConfigError(_message(
                spec, _override(node, spec.name),
                f"has the wrong type: must be {spec.allowed()}{hint}")) from None
        check_value(spec, param.value)
        values[spec.name] = param.value

    def _on_set(params) -> SetParametersResult:
        for p in params:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            problem = _problem(spec, p.value)
            if problem:
                return SetParametersResult(successful=False,
                                           reason=_message(spec, p.value, problem))
        return SetParametersResult(successful=True)

    if refuse_unknown:
        declared = set(by_name) | set(getattr(node, "_parameters", {}))
        _refuse_unknown_keys(node, declared)
        _refuse_unknown_command_line(node, declared)
    node.add_on_set_parameters_callback(_on_set)
    _answer_set_parameters_all_or_nothing(node)
    if on_change is not None:
        def _post_set(params):
            changed = {p.name: p.value for p in params if p.name in by_name}
            if changed:
                on_change(changed)
        node.add_post_set_parameters_callback(_post_set)
    return values


def _answer_set_parameters_all_or_nothing(node) -> None:
    """Make the node's ``~/set_parameters`` service apply a request all or nothing.

    rclpy answers SetParameters one parameter at a time, each through every on-set callback
    on its own: a request with both torque bounds applied the first (whose change then blocked
    the second) and left a half-applied pair. Here the whole request goes through
    ``set_parameters_atomically``, as ``~/set_parameters_atomically`` does, and every entry of
    the response carries that one result. (Idempotent: a node may declare in several calls.)"""
    from rcl_interfaces.srv import SetParameters
    from rclpy.exceptions import ParameterNotDeclaredException
    from rclpy.parameter import Parameter

    def all_or_nothing(request, response):
        params = [Parameter.from_parameter_msg(p) for p in request.parameters]
        try:
            result = node.set_parameters_atomically(params)
        except ParameterNotDeclaredException as exc:
            result = SetParametersResult(successful=False, reason=f"nothing applied: {exc}")
        else:
            if not result.successful and len(params) > 1:
                result = SetParametersResult(successful=False,
                                             reason=f"nothing applied: {result.reason}")
        response.results = [result] * len(params)
        return response

    for service in getattr(node, "services", ()):
        if service.srv_type is SetParameters and service.srv_name.endswith("/set_parameters"):
            service.callback = all_or_nothing


#: Parameters rclpy declares on every node by itself.
BUILTIN_PARAMETERS = ("use_sim_time", "start_type_description_service")


def _params_files(argv: Sequence[str]) -> list[str]:
    return [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == "--params-file"]


def _flatten(mapping: Mapping[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        keys.extend(_flatten(value, name + ".") if isinstance(value, Mapping) else [name])
    return keys


def _refuse_unknown_keys(node, declared: set[str], argv: Sequence[str] | None = None) -> None:
    """Refuse a key in this node's own section of a params file that the node does not declare.

    rclpy silently ignores such overrides, so a typo ('watchdog_timout') would leave a safety
    parameter at its default. Only the node's own section is checked: ``/**`` sections are
    shared by all nodes (``flexlink-bringup --params``), so keys there may belong to another;
    the bring-up refuses a ``/**`` key that none of its nodes declares
    (:func:`flexlink_bringup.planner.unknown_shared_keys`).
    """
    argv = sys.argv if argv is None else argv
    own = {node.get_name(), node.get_fully_qualified_name().lstrip("/")}
    for path in _params_files(argv):
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError):
            continue   # rcl has already parsed (or refused) the file itself
        if not isinstance(data, Mapping):
            continue
        for section, body in data.items():
            if str(section).lstrip("/") not in own or not isinstance(body, Mapping):
                continue
            params = body.get("ros__parameters", {})
            if not isinstance(params, Mapping):
                continue
            unknown = sorted(k for k in _flatten(params) if k not in declared
                             and k not in BUILTIN_PARAMETERS and not k.startswith("qos_overrides."))
            if unknown:
                raise ParameterConfigError(
                    f"{path}: unknown parameter(s) {unknown} for node '{node.get_name()}' "
                    f"(a typo would silently leave the default in force); declared: "
                    f"{sorted(declared)}")


def _refuse_unknown_command_line(node, declared: set[str], argv: Sequence[str] | None = None
                                 ) -> None:
    """Refuse ``-p name:=value`` for a name this node does not declare (rclpy ignores it, so a
    typo would leave the default in force, as in a params file)."""
    argv = sys.argv if argv is None else argv
    unknown = sorted({name for name, _ in command_line_parameters(argv)
                      if name not in declared and name not in BUILTIN_PARAMETERS
                      and not name.startswith("qos_overrides.")})
    if unknown:
        raise ParameterConfigError(
            f"unknown parameter(s) {unknown} in -p for node '{node.get_name()}' (a typo would "
            f"silently leave the default in force); declared: {sorted(declared)} "
            f"(see {node.get_name()} --help)")
