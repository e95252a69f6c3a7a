"""Reference scenarios: timed hub-angle set-points (ROS-free).

The presets are the paper's experiments (section VII):

- ``test1``: +15 deg, then a step to -10 deg (Table II, "Test 1"),
- ``test2``: -15 deg, then a step to +10 deg ("Test 2"),
- ``lq-vs-mpc``: 0 deg, then a 5 deg step (the MPC vs LQ comparison, Fig. 15-17).

The paper does not state when the step happens or how long it is recorded; we hold the start
set-point for ``STEP_TIME`` (1 s, so the loop settles at the start point first) and record long
enough to see the slowest reported transient end (LQ strain above the detection band for more
than 5 s -> 8 s for ``lq-vs-mpc``; 3 s settling for the MPC tests -> 6 s).

A YAML file gives the same structure::

    name: my-steps             # optional, defaults to the file name
    duration: 6.0              # [s], >= the last set-point time
    unit: deg                  # deg (default) or rad, for the set-point values
    setpoints:                 # [time s, angle] pairs, times increasing, the first at 0
      - [0.0, 15.0]
      - [1.0, -10.0]
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import yaml

__all__ = ["Scenario", "PRESETS", "STEP_TIME", "load_scenario", "scenario_from_yaml",
           "ScenarioError"]

STEP_TIME = 1.0


class ScenarioError(ValueError):
    """A scenario definition is not valid."""


@dataclass(frozen=True)
class Scenario:
    """Timed set-points.

    Attributes
    ----------
    name : str
    setpoints : tuple of (time [s], q_ref [rad])
        Sorted by time, first at t = 0; each holds until the next.
    duration : float
        Total length [s]; the scenario ends there.
    """

    name: str
    setpoints: tuple
    duration: float

    def __post_init__(self):
        pts = tuple((float(t), float(q)) for t, q in self.setpoints)
        if not pts:
            raise ScenarioError(f"scenario {self.name!r}: needs at least one set-point")
        for t, q in pts:
            if not (math.isfinite(t) and math.isfinite(q)):
                raise ScenarioError(f"scenario {self.name!r}: set-point ({t}, {q}) is not finite")
        times = [t for t, _ in pts]
        if times[0] != 0.0:
            raise ScenarioError(f"scenario {self.name!r}: the first set-point must be at t = 0, "
                                f"got {times[0]}")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ScenarioError(f"scenario {self.name!r}: set-point times must increase, got {times}")
        if not (math.isfinite(self.duration) and self.duration >= times[-1] and self.duration > 0):
            raise ScenarioError(f"scenario {self.name!r}: duration {self.duration} must be > 0 "
                                f"and >= the last set-point time {times[-1]}")
        object.__setattr__(self, "setpoints", pts)
        object.__setattr__(self, "duration", float(self.duration))

    @property
    def initial_angle(self) -> float:
        """The first set-point [rad] (where the rig should start)."""
        return self.setpoints[0][1]

    def reference_at(self, t: float) -> float:
        """The set-point [rad] in force at time ``t`` [s]."""
        q = self.setpoints[0][1]
        for ts, qs in self.setpoints:
            if ts <= t:
                q = qs
        return q


def _deg(name: str, pts_deg: Sequence[tuple[float, float]], duration: float) -> Scenario:
    return Scenario(name, tuple((t, math.radians(q)) for t, q in pts_deg), duration)


PRESETS = {
    "test1": _deg("test1", [(0.0, 15.0), (STEP_TIME, -10.0)], 6.0),
    "test2": _deg("test2", [(0.0, -15.0), (STEP_TIME, 10.0)], 6.0),
    "lq-vs-mpc": _deg("lq-vs-mpc", [(0.0, 0.0), (STEP_TIME, 5.0)], 8.0),
}


def scenario_from_yaml(path: str | Path) -> Scenario:
    """Read a scenario file (format in the module docstring)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict) or "setpoints" not in data or "duration" not in data:
        raise ScenarioError(f"{path}: expected a mapping with 'setpoints' and 'duration'")
    unit = data.get("unit", "deg")
    if unit not in ("deg", "rad"):
        raise ScenarioError(f"{path}: unit must be 'deg' or 'rad', got {unit!r}")
    try:
        pts = [(float(t), float(q)) for t, q in data["setpoints"]]
        duration = float(data["duration"])
    except (TypeError, ValueError):
        raise ScenarioError(f"{path}: setpoints must be [time, angle] pairs and duration a "
                            "number") from None
    if unit == "deg":
        pts = [(t, math.radians(q)) for t, q in pts]
    return Scenario(str(data.get("name", path.stem)), tuple(pts), duration)


def load_scenario(name_or_path: str) -> Scenario:
    """A preset by name (``test1``, ``test2``, ``lq-vs-mpc``) or a YAML file path."""
    if name_or_path in PRESETS:
        return PRESETS[name_or_path]
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ScenarioError(f"scenario file {path} does not exist")
        return scenario_from_yaml(path)
    raise ScenarioError(f"unknown scenario {name_or_path!r}: use one of "
                        f"{', '.join(PRESETS)} or a YAML file")
