"""Set-point scenarios for closed-loop runs: the paper's tests as presets, or a custom file.

A scenario is a list of (time [s], hub-angle set-point [rad]) steps starting at t = 0 (the first
entry is also the angle the rig starts at, at rest), a duration, the controllers to run and the
settings each controller runs with (a preset per controller name; a controller not named there
runs its default preset). Custom files are YAML or JSON, with angles in degrees because people
write them::

    duration_s: 6.0            # optional, default: last step + 5 s
    controllers: [mpc, lq]     # optional, default [mpc]
    controller_settings:       # optional, a name in config/ or a path per controller
      mpc: mpc_robust          #   (a controller not named runs its default: mpc_robust, lq)
    steps:                     # or the file is just this list
      - {t: 0.0, q_ref_deg: 0.0}
      - {t: 0.5, q_ref_deg: 5.0}
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from .construction import CONTROLLERS
from .metrics import HUB_RANGE_DEG

__all__ = ["Scenario", "PRESETS", "HUB_RANGE_DEG", "load_scenario", "get_scenario"]

#: Smallest spacing of two set-point times [s] (1 us: far above the 1 ns look-up tolerance,
#: far below any control period).
MIN_STEP_SPACING_S = 1e-6

_STEP_KEYS = {"t", "q_ref_deg"}
_FILE_KEYS = {"steps", "duration_s", "controllers", "controller_settings", "mpc_preset"}


@dataclass(frozen=True)
class Scenario:
    """Piecewise-constant hub-angle reference.

    Parameters
    ----------
    name : str
    steps : tuple of (float, float)
        (time [s], set-point [rad]); times start at 0 and increase by at least 1 us.
    duration_s : float
        Length of the run [s], after the last step.
    controllers : tuple of str
        Controllers to run: keys of :data:`flexlink_control.construction.CONTROLLERS`.
    controller_settings : mapping of str to str
        Settings preset per controller name: a file name in ``config/`` (without ``.yaml``) or
        a path. A controller not in it runs its default preset.
    """

    name: str
    steps: tuple[tuple[float, float], ...]
    duration_s: float
    controllers: tuple[str, ...] = ("mpc",)
    controller_settings: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.steps:
            raise ValueError(f"scenario {self.name!r}: steps: at least one (t, q_ref) step is required")
        times = [float(t) for t, _ in self.steps]
        if times[0] != 0.0:
            raise ValueError(f"scenario {self.name!r}: steps: the first step must be at t = 0 "
                             f"(it is the start angle), got t = {times[0]}")
        for i, (t, q) in enumerate(self.steps):
            if not (math.isfinite(t) and math.isfinite(q)):
                raise ValueError(f"scenario {self.name!r}: steps[{i}]: t and q_ref must be finite")
            if abs(math.degrees(q)) > HUB_RANGE_DEG:
                raise ValueError(f"scenario {self.name!r}: steps[{i}]: q_ref = {math.degrees(q):.3g} deg "
                                 f"is outside the rig's range [-{HUB_RANGE_DEG}, {HUB_RANGE_DEG}] deg")
        # Set-points are looked up with a 1 ns tolerance (float round-off of sample times), so
        # two of them closer than that could not both be played; no rig samples that fast.
        if any(b - a < MIN_STEP_SPACING_S for a, b in zip(times, times[1:])):
            raise ValueError(f"scenario {self.name!r}: steps: times must increase by at least "
                             f"{MIN_STEP_SPACING_S:g} s from one set-point to the next, got {times}")
        if not (math.isfinite(self.duration_s) and self.duration_s > times[-1]):
            raise ValueError(f"scenario {self.name!r}: duration_s must be > the last step time "
                             f"{times[-1]} s, got {self.duration_s}")
        if self.duration_s > 600:
            raise ValueError(f"scenario {self.name!r}: duration_s must be <= 600 s, got {self.duration_s}")
        unknown = sorted(set(self.controller_settings) - set(CONTROLLERS))
        if unknown or not all(isinstance(v, str) for v in self.controller_settings.values()):
            raise ValueError(f"scenario {self.name!r}: controller_settings: expected a preset name "
                             f"or path per controller of {sorted(CONTROLLERS)}, got "
                             f"{dict(self.controller_settings)}")
        bad = [c for c in self.controllers if c not in CONTROLLERS]
        if not self.controllers or bad:
            raise ValueError(f"scenario {self.name!r}: controllers: expected a non-empty list from "
                             f"{sorted(CONTROLLERS)}, got {list(self.controllers)}")

    def settings_for(self, controller: str) -> str | None:
        """The settings preset of ``controller`` in this scenario (None: its default)."""
        return self.controller_settings.get(controller)

    @property
    def initial_angle(self) -> float:
        """Start angle [rad] (the first set-point)."""
        return self.steps[0][1]

    def reference(self, t: float) -> float:
        """Set-point at time ``t`` [rad]."""
        q = self.steps[0][1]
        for ts, qs in self.steps:
            if t + 1e-9 >= ts:
                q = qs
            else:
                break
        return q


def _deg_steps(pairs) -> tuple[tuple[float, float], ...]:
    return tuple((float(t), math.radians(q)) for t, q in pairs)


PRESETS: dict[str, Scenario] = {
    # Table II Test 1: +15 -> -10 deg.
    "test1": Scenario("test1", _deg_steps([(0.0, 15.0), (0.5, -10.0)]), 10.0, ("mpc",),
                      {"mpc": "mpc_test1"}),
    # Table II Test 2: -15 -> +10 deg.
    "test2": Scenario("test2", _deg_steps([(0.0, -15.0), (0.5, 10.0)]), 10.0, ("mpc",),
                      {"mpc": "mpc_test2"}),
    # Section VII: a 5 deg step, MPC and LQ tuned to the same rise time.
    "lq-vs-mpc": Scenario("lq-vs-mpc", _deg_steps([(0.0, 0.0), (0.5, 5.0)]), 8.0, ("mpc", "lq"),
                          {"mpc": "mpc_test1"}),
}


def load_scenario(path: str | Path) -> Scenario:
    """Read a custom scenario file (YAML or JSON, see the module docstring).

    Raises
    ------
    ValueError
        On a malformed file, unknown keys, or invalid steps, naming what is wrong.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: not valid {'JSON' if path.suffix.lower() == '.json' else 'YAML'}: {exc}") from None
    if isinstance(data, list):
        data = {"steps": data}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a list of steps or a mapping with 'steps'")
    unknown = sorted(set(data) - _FILE_KEYS, key=repr)  # YAML keys may mix types
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {unknown}; allowed: {sorted(_FILE_KEYS)}")
    raw = data.get("steps")
    if not isinstance(raw, list) or not raw:
        raise ValueError(f"{path}: steps: expected a non-empty list of {{t, q_ref_deg}}")
    pairs = []
    for i, item in enumerate(raw):
        if not isinstance(item, dict) or set(item) != _STEP_KEYS:
            raise ValueError(f"{path}: steps[{i}]: expected exactly the keys {sorted(_STEP_KEYS)}, got {item!r}")
        t, q = item["t"], item["q_ref_deg"]
        for key, value in (("t", t), ("q_ref_deg", q)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{path}: steps[{i}].{key}: expected a number, got {value!r}")
            if isinstance(value, int) and abs(value) > 1e300:  # float() would overflow
                raise ValueError(f"{path}: steps[{i}].{key}: {value!r} is too large")
        pairs.append((float(t), float(q)))
    steps = _deg_steps(pairs)
    duration = data.get("duration_s", steps[-1][0] + 5.0)
    if isinstance(duration, bool) or not isinstance(duration, (int, float)):
        raise ValueError(f"{path}: duration_s: expected a number of seconds, got {duration!r}")
    if isinstance(duration, int) and abs(duration) > 1e300:  # float() would overflow
        raise ValueError(f"{path}: duration_s: {duration!r} is too large (at most 600 s)")
    controllers = data.get("controllers", ["mpc"])
    if isinstance(controllers, str):
        controllers = [controllers]
    if not isinstance(controllers, list):
        raise ValueError(f"{path}: controllers: expected a list from {sorted(CONTROLLERS)}")
    settings = data.get("controller_settings", {})
    if not isinstance(settings, dict):
        raise ValueError(f"{path}: controller_settings: expected a mapping controller -> preset "
                         f"name or path, got {settings!r}")
    settings = dict(settings)
    if "mpc_preset" in data:        # the older spelling of controller_settings: {mpc: ...}
        if "mpc" in settings:
            raise ValueError(f"{path}: mpc_preset and controller_settings.mpc both given; keep "
                             "controller_settings")
        settings["mpc"] = data["mpc_preset"]
    try:
        return Scenario(path.stem, steps, float(duration), tuple(controllers), settings)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def get_scenario(name_or_path: str) -> Scenario:
    """A preset by name (``test1``, ``test2``, ``lq-vs-mpc``) or a custom scenario file."""
    if name_or_path in PRESETS:
        return PRESETS[name_or_path]
    path = Path(name_or_path)
    if path.suffix.lower() in (".yaml", ".yml", ".json") or path.exists():
        if not path.exists():
            raise ValueError(f"scenario file {path} does not exist")
        return load_scenario(path)
    raise ValueError(f"unknown scenario {name_or_path!r}: use one of {sorted(PRESETS)} or a "
                     f".yaml/.json file")
