"""flexlink-bringup: start a flexlink system (plant, estimator, controller, scenario, recorder).

``ros2 launch`` is not available, so this script does its job: it starts every node as its own
process (or all in one process with ``--composed``), prefixes their output with the node name,
watches them, and stops everything in order at the end of the scenario, on Ctrl-C, or when a
node dies (SIGINT, then SIGTERM, then SIGKILL, see :mod:`flexlink_bringup.supervisor`). With
``--record DIR`` it records a bag and then writes the report next to it.

Example (the main job)::

    flexlink-bringup --plant sim --controller mpc --estimator steady --scenario test1 \\
        --lockstep --record out/demo
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .node_executables import find_executable, node_class
from flexlink_sim.scenarios import PRESETS, config_path, get_scenario
from .supervisor import ChildSpec, Supervisor

__all__ = ["main", "build_parser", "plan_nodes", "NodeLaunch"]

# Plant first: on shutdown it zeroes the torque it applies, before anyone else goes away.
# The recorder last, so it records until everything else has stopped.
STOP_ORDER = ("sim_node", "hw_bridge_node", "mpc_node", "lq_node", "estimator_node",
              "scenario_node", "udp_emulator", "recorder_node")


@dataclass
class NodeLaunch:
    """One node to start: executable name, its own arguments and parameter overrides."""

    name: str
    arguments: list = field(default_factory=list)   # before --ros-args (e.g. the bag path)
    parameters: dict = field(default_factory=dict)  # -p name:=value
    finishes_run: bool = False
    ready_text: str | None = None

    def ros_args(self, common: list) -> list:
        """``--ros-args`` part: remaps / params files common to all nodes, then this node's -p."""
        params = []
        for key, value in self.parameters.items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            params += ["-p", f"{key}:={text}"]
        return ["--ros-args", *common, *params]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flexlink-bringup", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plant", choices=("sim", "hw"), default="sim")
    p.add_argument("--controller", choices=("mpc", "lq"), default="mpc")
    p.add_argument("--estimator", choices=("steady", "ekf"), default="steady")
    p.add_argument("--scenario", default="test1",
                   help=f"preset ({', '.join(PRESETS)}) or a scenario YAML file")
    p.add_argument("--params", nargs="+", default=[], metavar="FILE",
                   help="ROS parameter files for every node (--ros-args --params-file; "
                        "sections per node name or '/**')")
    p.add_argument("--record", metavar="DIR", help="record a bag (and write the report) in a "
                   "new run folder under DIR")
    p.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3")
    p.add_argument("--namespace", metavar="NS", help="put the whole rig in this namespace")
    p.add_argument("--lockstep", action="store_true",
                   help="simulator lock-step mode: sim time on /clock, deterministic")
    p.add_argument("--composed", action="store_true",
                   help="run all nodes in this process on one executor")
    p.add_argument("--executor", choices=("single", "events"), default="single",
                   help="executor for --composed")
    p.add_argument("--driver", help="hardware driver for --plant hw (hw_bridge_node 'driver')")
    p.add_argument("--emulate", action="store_true",
                   help="with --plant hw: also start udp_emulator (a software rig)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="stop (as a failure) if the run takes longer than S wall-clock seconds")
    p.add_argument("--no-report", action="store_true", help="do not write the report")
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    return p


def controller_settings_file(controller: str, scenario) -> Path | None:
    """The shipped settings file of the controller for this scenario (MPC: the scenario's Table II
    preset; LQ: ``config/lq.yaml``), or None if it is not there (the node then uses its defaults)."""
    try:
        return config_path(scenario.mpc_preset if controller == "mpc" else "lq").resolve()
    except ValueError:
        return None


def plan_nodes(args, scenario, bag: Path | None) -> list[NodeLaunch]:
    """The nodes of the system, in start order (recorder, scenario, estimator, controller, plant).

    The plant starts last: it drives the loop, so everyone who listens to it is up by then; in
    lock-step mode it also waits for ``lockstep_min_subscribers`` on ``joint_states``
    (estimator, plus the recorder) before the first sample, so the bag misses nothing.
    Parameters set here are the system's wiring (modes, start angle, settings files); everything
    else comes from ``--params`` files.
    """
    sim_time = {"use_sim_time": True} if args.lockstep else {}
    nodes = []
    if bag is not None:
        nodes.append(NodeLaunch("recorder_node", [str(bag), "--storage", args.storage],
                                dict(sim_time), ready_text="recording"))
    nodes.append(NodeLaunch("scenario_node", [], {"scenario": args.scenario, **sim_time},
                            finishes_run=True))
    nodes.append(NodeLaunch("estimator_node", [], {"estimator_type": args.estimator, **sim_time}))
    controller = {**sim_time}
    settings = controller_settings_file(args.controller, scenario)
    if settings is not None:
        controller["settings_file"] = str(settings)
    nodes.append(NodeLaunch(f"{args.controller}_node", [], controller))
    if args.plant == "sim":
        sim = {"lockstep": bool(args.lockstep), "initial_angle": float(scenario.initial_angle)}
        if args.lockstep:
            sim["lockstep_min_subscribers"] = 2 if bag is not None else 1
        nodes.append(NodeLaunch("sim_node", [], sim))
    else:
        if args.emulate:
            nodes.append(NodeLaunch("udp_emulator", [], {}))
        hw = {"driver": args.driver} if args.driver else {}
        nodes.append(NodeLaunch("hw_bridge_node", [], hw))
    return nodes


def _common_ros_args(args, params_files: list[Path]) -> list[str]:
    common = []
    if args.namespace:
        ns = "/" + args.namespace.strip("/")
        common += ["-r", f"__ns:={ns}"]
        if args.lockstep:
            common += ["-r", f"/clock:={ns}/clock"]   # two lock-step rigs must not share a clock
    for f in params_files:
        common += ["--params-file", str(f)]
    return common


def _run_composed(nodes: list[NodeLaunch], common: list, executor: str) -> int:
    from flexlink_ros.node_main import run_composed
    factories = []
    for n in nodes:
        launch = n
        if n.name == "recorder_node":   # positional arguments become parameters
            launch = NodeLaunch(n.name, [], {"bag_path": n.arguments[0], "storage":
                                             n.arguments[2], **n.parameters})
        factories.append((node_class(n.name), {"cli_args": launch.ros_args(common)}))
    # Shutdown hooks run in list order: plant first, recorder last (as in STOP_ORDER).
    order = {name: i for i, name in enumerate(STOP_ORDER)}
    factories_stop_first = [f for _, f in sorted(zip([order[n.name] for n in nodes], factories),
                                                 key=lambda p: p[0])]
    return run_composed(factories_stop_first, args=["flexlink-bringup"], executor=executor)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scenario = get_scenario(args.scenario)
    except (ValueError, OSError) as exc:
        print(f"flexlink-bringup: {exc}", file=sys.stderr)
        return 2
    if Path(args.scenario).suffix in (".yaml", ".yml", ".json"):
        args.scenario = str(Path(args.scenario).resolve())
    if args.plant != "hw" and (args.driver or args.emulate):
        print("flexlink-bringup: --driver/--emulate need --plant hw", file=sys.stderr)
        return 2
    params_files = [Path(f) for f in args.params]
    missing = [str(f) for f in params_files if not f.is_file()]
    if missing:
        print(f"flexlink-bringup: parameter file(s) not found: {', '.join(missing)}",
              file=sys.stderr)
        return 2
    params_files = [f.resolve() for f in params_files]

    run_dir = bag = None
    if args.record:
        run_dir = Path(args.record) / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario.name}"
        bag = run_dir / "bag"
    nodes = plan_nodes(args, scenario, bag)
    common = _common_ros_args(args, params_files)
    try:
        commands = {n.name: [find_executable(n.name), *n.arguments, *n.ros_args(common)]
                    for n in nodes}
    except FileNotFoundError as exc:
        print(f"flexlink-bringup: {exc}", file=sys.stderr)
        return 2
    print(f"[bringup] scenario {scenario.name!r} ({scenario.duration_s:g} s), plant {args.plant}, "
          f"controller {args.controller}, estimator {args.estimator}"
          f"{', lock-step' if args.lockstep else ''}; params: "
          f"{', '.join(map(str, params_files)) or 'node defaults'}", flush=True)
    if args.dry_run:
        for cmd in commands.values():
            print(" ".join(cmd))
        return 0
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=False)

    if args.composed:
        status = _run_composed(nodes, common, args.executor)
    else:
        supervisor = Supervisor(
            [ChildSpec(n.name, commands[n.name], finishes_run=n.finishes_run,
                       ready_text=n.ready_text) for n in nodes],
            stop_order=[name for name in STOP_ORDER if name in commands],
            max_duration=args.timeout)
        result = supervisor.run()
        status = result.exit_status

    if bag is not None:
        print(f"[bringup] bag: {bag}", flush=True)
        if not args.no_report:
            status = _write_report(bag, run_dir / "report") or status
    return status


def _write_report(bag: Path, out: Path) -> int:
    if not (bag / "metadata.yaml").is_file():
        print(f"[bringup] no complete bag at {bag}, no report", file=sys.stderr)
        return 1
    from .report_cli import make_report
    try:
        files = make_report(bag, out)
    except Exception as exc:  # the run is recorded; say why the report is missing
        print(f"[bringup] report failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print(f"[bringup] report: {out} ({', '.join(p.name for p in files)})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
