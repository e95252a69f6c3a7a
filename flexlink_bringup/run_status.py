"""How a run ended, written where a user looks: the run folder, the bag, the report.

A run is one of

- ``finished``: the scenario (or experiment) ran to its end; exit status 0;
- ``interrupted``: SIGINT / SIGTERM cut it short; exit status 130 / 143;
- ``invalid``: the real-time loop did not keep up (the plant's deadline budget,
  :mod:`flexlink_plant.deadline_budget`): the plant stopped at zero torque; exit status 1;
- ``failed``: a node died or failed to start, or the run timed out; exit status 1.

Where it is written:

- ``status.json`` in the run folder (:data:`STATUS_FILE`: ``state``, ``valid``, ``reason``,
  ``exit_status``, and the system: scenario, controller, estimator, plant);
- the bag's ``metadata.yaml``, in rosbag2's ``custom_data`` map (keys :data:`BAG_KEYS`, strings),
  added by the bring-up once the recorder has closed the bag; ``rosbags`` and ``ros2 bag info``
  read it back;
- the report (``metrics.json`` key ``run``, and the titles of its plots), from the bag.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

__all__ = ["RunStatus", "STATUS_FILE", "BAG_KEYS", "read_bag_status", "mark_bag", "report_title"]

STATUS_FILE = "status.json"
_PREFIX = "flexlink."
#: The custom_data keys in the bag's metadata.yaml.
BAG_KEYS = ("state", "reason", "exit_status", "scenario", "controller", "estimator", "plant")
STATES = ("finished", "interrupted", "invalid", "failed")


@dataclass
class RunStatus:
    """How one run ended (module docstring)."""

    state: str
    reason: str = ""
    exit_status: int = 0
    system: dict = field(default_factory=dict)   # scenario, controller, estimator, plant

    def __post_init__(self):
        if self.state not in STATES:
            raise ValueError(f"run state must be one of {STATES}, got {self.state!r}")

    @property
    def valid(self) -> bool:
        """Only a run that finished is a valid run to evaluate."""
        return self.state == "finished"

    def as_dict(self) -> dict:
        return {**asdict(self), "valid": self.valid}

    def headline(self) -> str:
        """One line for people: ``run finished`` / ``run INTERRUPTED: ...``."""
        if self.valid:
            return "run finished"
        return f"run {self.state.upper()} (not a valid run): {self.reason}"

    def write(self, run_dir: Path) -> Path:
        """``run_dir/status.json``."""
        path = Path(run_dir) / STATUS_FILE
        path.write_text(json.dumps(self.as_dict(), indent=2, sort_keys=True) + "\n")
        return path


def _yaml_c():
    """PyYAML's safe loader and dumper in C (libyaml, in PyYAML's wheels), else its pure ones:
    the same mappings, and a bag's metadata.yaml (a QoS list per topic) is read back by every
    report and test of a run (docs/performance.md, "Reading a recorded run back")."""
    import yaml
    return (yaml, getattr(yaml, "CSafeLoader", yaml.SafeLoader),
            getattr(yaml, "CSafeDumper", yaml.SafeDumper))


def mark_bag(bag: Path, status: RunStatus) -> bool:
    """Add the status to the bag's ``metadata.yaml`` ``custom_data``; False if the bag has no
    metadata (the recorder did not close it)."""
    yaml, loader, dumper = _yaml_c()
    path = Path(bag) / "metadata.yaml"
    if not path.is_file():
        return False
    data = yaml.load(path.read_text(), Loader=loader)
    info = data["rosbag2_bagfile_information"]
    custom = dict(info.get("custom_data") or {})
    values = {"state": status.state, "reason": status.reason,
              "exit_status": status.exit_status, **status.system}
    custom.update({_PREFIX + k: str(values.get(k, "")) for k in BAG_KEYS})
    info["custom_data"] = custom
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.dump(data, Dumper=dumper, sort_keys=False))
    tmp.replace(path)
    return True


def read_bag_status(bag: Path) -> RunStatus | None:
    """The status :func:`mark_bag` wrote into ``bag``, or None (a bag recorded otherwise)."""
    yaml, loader, _ = _yaml_c()
    path = Path(bag) / "metadata.yaml"
    if not path.is_file():
        return None
    data = yaml.load(path.read_text(), Loader=loader) or {}
    info = data.get("rosbag2_bagfile_information", {})
    custom = info.get("custom_data") or {}
    if _PREFIX + "state" not in custom:
        return None
    system = {k: custom.get(_PREFIX + k, "") for k in BAG_KEYS[3:]}
    try:
        exit_status = int(custom.get(_PREFIX + "exit_status", 0))
    except ValueError:
        exit_status = 0
    return RunStatus(custom[_PREFIX + "state"], custom.get(_PREFIX + "reason", ""),
                     exit_status, {k: v for k, v in system.items() if v})


def report_title(status: RunStatus | None, controller: str | None = None) -> tuple[str, str]:
    """The report figures' title (scenario, controller, estimator, plant) and, for a run that
    did not finish, what happened to it (drawn in red). A bag without a run status (not
    recorded by flexlink-bringup) names the controller its diagnostics came from."""
    if status is None:
        return (f"flexlink run: controller {controller or 'unknown'}, plant unknown (the bag "
                "holds no run status)"), ""
    sys_ = status.system
    what = ", ".join(f"{k} {sys_[k]}" for k in ("controller", "estimator", "plant")
                     if sys_.get(k))
    scenario = f"scenario {sys_.get('scenario', 'unknown')}"
    return (f"{scenario}: {what}" if what else scenario), ("" if status.valid
                                                           else status.headline())
