"""Reading flat settings dataclasses from mappings and YAML files, with errors that name the key.

Used by `KalmanSettings`, `LQSettings` and `MPCSettings`.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping, TypeVar

import yaml

__all__ = ["settings_from_mapping", "settings_from_yaml", "settings_to_dict", "require",
           "SettingsFile"]

T = TypeVar("T")


def settings_from_mapping(cls: type[T], data: Any, label: str) -> T:
    """Build the dataclass ``cls`` from ``data``; unknown keys raise `ValueError` listing the allowed."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ValueError(f"{label}: expected a mapping of field -> value, got {type(data).__name__}")
    allowed = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(allowed), key=repr)  # YAML keys may mix types
    if unknown:
        raise ValueError(f"{label}: unknown key(s) {unknown}; allowed: {allowed}")
    return cls(**dict(data))


#: yaml.safe_load's loader in C (libyaml, in PyYAML's wheels): the same mapping from a settings
#: file in ~1/20 of the time (~0.1-0.3 ms against 2-7 ms), and every run and node reads several.
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def settings_from_yaml(cls: type[T], path: str | Path, label: str) -> T:
    """Load a flat YAML mapping into ``cls``; errors are prefixed with the file name."""
    path = Path(path)
    try:
        with path.open("r", encoding="utf-8") as stream:
            data = yaml.load(stream, Loader=_SAFE_LOADER)
    except yaml.YAMLError as exc:  # a ValueError names the file; nodes exit 2 on it
        raise ValueError(f"{path}: not valid YAML: {exc}") from None
    try:
        return settings_from_mapping(cls, data, label)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def settings_to_dict(obj: Any) -> dict[str, Any]:
    """Plain mapping of a settings dataclass (tuples become lists) for YAML/JSON."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


def require(name: str, value: Any, *, low: float | None = None, high: float | None = None,
            low_open: bool = False, integer: bool = False) -> float:
    """Check one numeric field; raise `ValueError` naming it and the allowed range."""
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    try:
        finite = ok_type and math.isfinite(value)
    except OverflowError:  # an int too large for a float (a YAML value with 400 digits)
        finite = False
    if isinstance(value, bool) or not ok_type or not finite:
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"{name}: expected {kind}, got {value!r}")
    lo_txt = "-inf" if low is None else f"{low}"
    hi_txt = "inf" if high is None else f"{high}"
    rng = f"{'(' if low_open else '['}{lo_txt}, {hi_txt}]"
    if low is not None and (value <= low if low_open else value < low):
        raise ValueError(f"{name}: must be in {rng}, got {value}")
    if high is not None and value > high:
        raise ValueError(f"{name}: must be in {rng}, got {value}")
    return value


class SettingsFile:
    """``from_dict``, ``from_yaml`` and ``to_dict`` for a flat settings dataclass that derives
    from it (what :class:`flexlink_control.construction.ControllerKind` needs of a settings
    class): unknown keys are refused with the allowed ones, tuples become lists."""

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):
        return settings_from_mapping(cls, data, f"{cls.__name__}")

    @classmethod
    def from_yaml(cls, path: str | Path):
        return settings_from_yaml(cls, path, f"{cls.__name__}")

    def to_dict(self) -> dict[str, Any]:
        return settings_to_dict(self)
