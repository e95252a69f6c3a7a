"""flexlink-bringup: start a flexlink system (plant, estimator, controller, scenario, recorder).

``ros2 launch`` is not available, so this script does its job: it starts every node as its own
process (or all in one process with ``--composed``), prefixes their output with the node name,
watches them, and stops everything in order at the end of the scenario, on Ctrl-C, or when a
node dies (SIGINT, then SIGTERM, then SIGKILL, see :mod:`flexlink_bringup.supervisor`). With
``--restart-policy restart`` a dead estimator or controller is started again instead (at most
``--max-restarts`` times each); the plant, the recorder, the scenario and the emulator never are
(see :data:`RESTARTABLE`). With ``--record DIR`` it records a bag and then writes the report
next to it.

Example (the main job)::

    flexlink-bringup --plant sim --controller mpc --estimator kalman --scenario test1 \\
        --lockstep --record out/demo
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .node_executables import find_executable, node_class
from flexlink_control.construction import CONTROLLERS, ESTIMATORS
from flexlink_common.config_files import config_path
from flexlink_control.scenarios import PRESETS, get_scenario
from .supervisor import ChildSpec, Supervisor

__all__ = ["main", "build_parser", "plan_nodes", "NodeLaunch"]

# Plant first: on shutdown it zeroes the torque it applies, before anyone else goes away.
# The recorder last, so it records until everything else has stopped.
_CONTROLLER_NODES = tuple(kind.node for kind in CONTROLLERS.values())
STOP_ORDER = ("sim_node", "hw_bridge_node", *_CONTROLLER_NODES, "estimator_node",
              "scenario_node", "udp_emulator", "visualizer_node", "description_node",
              "recorder_node")

#: Nodes ``--restart-policy restart`` may start again. They hold no state that the run depends
#: on: a new estimator starts from the measured angle, the reported velocity and the applied
#: torque (and keeps the plant's strain zero), a new controller from the applied torque, and the
#: plant's watchdog holds zero torque in between. Never restarted:
#: - the plant (sim_node, hw_bridge_node): a new simulator starts the link again at rest at the
#:   initial angle (a jump of the "physical" state), and a new bridge would zero the incremental
#:   encoder at initial_angle wherever the link is and measure the strain bias with the link
#:   possibly moving, so every later angle and strain would be wrong;
#: - the recorder: a new one cannot append to the bag (it would need a second bag, and after a
#:   SIGKILL the first has no metadata), and the record is what the run is for;
#: - the scenario: it would play the set-points again from t = 0;
#: - the UDP emulator: it is the device (a new one starts at rest, on another port).
RESTARTABLE = ("estimator_node", *_CONTROLLER_NODES)

#: Nodes on the sample's path, which ``--rt-priority`` / ``--cpu-dma-latency`` apply to. The
#: recorder and the scenario player stay normal processes: at a real-time priority a recorder
#: writing a burst would hold a CPU the loop needs; it catches up from its queue instead. The
#: UDP emulator (--emulate) is the device that paces the hardware loop.
LOOP_NODES = ("sim_node", "udp_emulator", "hw_bridge_node", "estimator_node",
              *_CONTROLLER_NODES)
DEFAULT_MAX_RESTARTS = 3


@dataclass
class NodeLaunch:
    """One node to start: executable name, its own arguments and parameter overrides."""

    name: str
    arguments: list = field(default_factory=list)   # before --ros-args (e.g. the bag path)
    parameters: dict = field(default_factory=dict)  # -p name:=value
    finishes_run: bool = False
    wait_ready: bool = False                          # start the next node once it is ready
    ros: bool = True                                  # a ROS node (False: udp_emulator)
    start_after: tuple = ()                           # nodes that must be ready before it starts
    # Not a ROS node: the file it writes when it is ready (flexlink_ros.readiness).
    ready_file: Path | None = None
    # Parameters whose value another child reports when it is ready: name -> (child, parse),
    # parse(readiness values) -> value.
    late_parameters: dict = field(default_factory=dict)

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
    p.add_argument("--controller", choices=sorted(CONTROLLERS), default="mpc",
                   help="; ".join(f"{k}: {v.description}" for k, v in CONTROLLERS.items()))
    p.add_argument("--estimator", choices=sorted(ESTIMATORS), default="kalman",
                   help="; ".join(f"{k}: {v.description}" for k, v in ESTIMATORS.items()))
    p.add_argument("--scenario", default="test1",
                   help=f"preset ({', '.join(PRESETS)}) or a scenario YAML file")
    p.add_argument("--experiment", metavar="NAME",
                   help="instead of a scenario: run identification experiments, the preset "
                        "'identify' or a YAML file (docs/your-rig.md), one bag each with "
                        "--record; excitation_node replaces estimator and controller")
    p.add_argument("--params", nargs="+", default=[], metavar="FILE",
                   help="ROS parameter files for every node (--ros-args --params-file; "
                        "sections per node name or '/**')")
    p.add_argument("--record", metavar="DIR", help="record a bag (and write the report) in a "
                   "new run folder under DIR")
    p.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3")
    p.add_argument("--namespace", metavar="NS", help="put the whole rig in this namespace (a ROS "
                   "name: letters, digits and _, tokens separated by /, not starting with a digit)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="sample and control rate of the whole loop (control_period of plant, "
                        "estimator and controller, and the emulator's period); default: the "
                        "nodes' own, 1000 Hz")
    p.add_argument("--lockstep", action="store_true",
                   help="simulator lock-step mode: sim time on /clock, the simulator waits for "
                        "the command that answers each sample")
    p.add_argument("--composed", action="store_true",
                   help="run all nodes in this process on one executor")
    p.add_argument("--executor", choices=("single", "events"), default="events",
                   help="executor for --composed (events: far fewer overruns at 1 kHz, see "
                        "docs/performance.md)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="1-99",
                   help="run the loop nodes (plant, estimator, controller) at this SCHED_FIFO "
                        "priority (needs CAP_SYS_NICE; 0: off); what it gains at 1 kHz: "
                        "docs/performance.md")
    p.add_argument("--cpu-dma-latency", type=int, default=None, metavar="US",
                   help="hold the kernel's CPU wake-up latency limit (/dev/cpu_dma_latency) at "
                        "US microseconds while the loop nodes run; 0 keeps idle CPUs polling "
                        "(needs root; idle CPUs spin); with --rt-priority, see "
                        "docs/performance.md")
    p.add_argument("--driver", choices=("udp", "nidaqmx"),
                   help="hardware driver for --plant hw (hw_bridge_node 'driver'; default: the "
                        "bridge's parameters, udp to the configured device)")
    p.add_argument("--emulate", action="store_true",
                   help="with --plant hw --driver udp: also start udp_emulator (a software rig "
                        "on 127.0.0.1, free port); without it only the configured device is used")
    p.add_argument("--restart-policy", choices=("stop", "restart"), default="stop",
                   help="when a node dies mid-run: stop everything (default, the safe choice) "
                        "or start the estimator / controller again (never the plant, recorder, "
                        "scenario or emulator); the plant's watchdog holds zero torque meanwhile")
    p.add_argument("--max-restarts", type=int, default=None, metavar="N",
                   help=f"with --restart-policy restart: restarts per node, 1..100 (default "
                        f"{DEFAULT_MAX_RESTARTS}); one more death stops the run")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="stop (as a failure) if the run takes longer than S wall-clock seconds")
    p.add_argument("--visualize", action="store_true",
                   help="also start description_node (robot_description) and visualizer_node "
                        "(link markers, hub transform; with the simulator also the true state), "
                        "recorded with the rest (docs/visualization.md)")
    p.add_argument("--no-report", action="store_true", help="do not write the report")
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    return p


def controller_settings_file(controller: str, scenario) -> Path | None:
    """The shipped settings file of the controller for this scenario (MPC: the scenario's Table II
    preset; LQ: ``config/lq.yaml``), or None if it is not there (the node then uses its defaults)."""
    try:
        preset = (scenario.mpc_preset if controller == "mpc"
                  else CONTROLLERS[controller].default_settings)
        return config_path(preset).resolve()
    except ValueError:
        return None


def plan_nodes(args, scenario, bag: Path | None) -> list[NodeLaunch]:
    """The nodes of the system, in start order (recorder, scenario, estimator, controller, plant).

    The plant starts last: it drives the loop, so everyone who listens to it is up by then; in
    both modes, and the hardware bridge too, it also waits for ``start_min_subscribers`` on
    ``joint_states`` (estimator, plus the recorder) and a ``torque_command`` publisher before
    the first sample, so the bag misses nothing and the loop is closed from the first sample.
    Parameters set here are the system's wiring (modes, start angle, settings files); everything
    else comes from ``--params`` files.

    Start order rests on each node's readiness, its latched ``~/ready`` status
    (:mod:`flexlink_ros.readiness`), never on log text. Real time (no ``--lockstep``: the
    hardware, or the simulator's wall-clock mode): the estimator and the controller must be
    ready before the plant's first sample (the MPC builds its QP matrices for seconds), so each
    is waited for before the next node starts, and the scenario's clock starts
    with the plant's first sample (``start_on_first_sample``), since the hardware bridge
    publishes nothing while it measures the strain bias.
    """
    sim_time = {"use_sim_time": True} if args.lockstep else {}
    # One period for the whole loop: the observer's and the controller's models are discretised
    # with it, so it must be the plant's.
    period = {"control_period": 1.0 / args.rate} if getattr(args, "rate", None) else {}
    realtime = not args.lockstep
    nodes = []
    if bag is not None:
        # The recorder is ready once it has matched the publishers of the nodes that start
        # before the plant; the plant waits for that (below).
        nodes.append(NodeLaunch("recorder_node", [str(bag), "--storage", args.storage],
                                {"ready_topics": ",".join(UPSTREAM_TOPICS), **sim_time}))
    scenario_params = {"scenario": args.scenario, **sim_time}
    if realtime:
        scenario_params["start_on_first_sample"] = True
    nodes.append(NodeLaunch("scenario_node", [], scenario_params, finishes_run=True))
    initial_angle = float(scenario.initial_angle)
    # The estimated strain is referred to the plant's start (where it takes its strain bias),
    # not to the estimator's first sample, so an estimator restarted mid-run keeps that zero.
    estimator = {"estimator_type": args.estimator, "strain_zero": "angle",
                 "strain_zero_angle": initial_angle, **sim_time, **period}
    nodes.append(NodeLaunch("estimator_node", [], estimator, wait_ready=realtime))
    controller = {**sim_time, **period}
    settings = controller_settings_file(args.controller, scenario)
    if settings is not None:
        controller["settings_file"] = str(settings)
    nodes.append(NodeLaunch(CONTROLLERS[args.controller].node, [], controller,
                            wait_ready=realtime))
    # The plant's first sample waits for every joint_states subscriber of the system (its start
    # gate), and the plant starts only once the controller is ready, which it is when it has
    # matched the estimator: otherwise a real-time plant runs while Fast DDS still discovers a
    # participant (seen: 1.9 s of a run with no command, the link held, when only the scenario
    # and recorder counted).
    joint_states_readers = 1 + (bag is not None) + realtime   # estimator, recorder, scenario
    plant_after = (("recorder_node",) if bag is not None else ()) + (
        CONTROLLERS[args.controller].node,)
    if args.plant == "sim":
        sim = {"lockstep": bool(args.lockstep), "initial_angle": initial_angle,
               "start_min_subscribers": joint_states_readers, **period}
        nodes.append(NodeLaunch("sim_node", [], sim, start_after=plant_after))
    else:
        # The encoder is incremental: the bridge zeroes it at initial_angle, so the (emulated)
        # link must start there. Bad input is rejected by the bridge's parameter ranges.
        hw = {"initial_angle": initial_angle, "start_min_subscribers": joint_states_readers,
              **period}
        if args.driver:
            hw["driver"] = args.driver
        late = {}
        if args.emulate:
            # A fresh key per run, mode 0600 in a private temporary folder: both sides get only
            # its path (the key never appears on a command line or in a parameter).
            import atexit
            import shutil
            from flexlink_hw.key_file import write_run_key_file
            key_path = write_run_key_file()
            atexit.register(shutil.rmtree, key_path.parent, ignore_errors=True)
            hw["udp.key_file"] = str(key_path)
            ready_file = key_path.parent / "udp_emulator.ready"
            nodes.append(NodeLaunch(
                "udp_emulator", ["--bind", "127.0.0.1", "--port", "0", "--key-file", str(key_path),
                                 "--ready-file", str(ready_file),
                                 "--initial-position", repr(initial_angle)]
                + (["--period", repr(period["control_period"])] if period else []),
                wait_ready=True, ros=False, ready_file=ready_file))
            hw["udp.device_host"] = "127.0.0.1"
            late["udp.device_port"] = ("udp_emulator", emulator_port)
        nodes.append(NodeLaunch("hw_bridge_node", [], hw, late_parameters=late,
                                start_after=plant_after))
    if getattr(args, "visualize", False):
        add_display_nodes(nodes, sim_time)
    return nodes


# ---------------------------------------------------------------- display (visualizer) nodes
#: Display rate of the markers and of the simulator's true state [Hz] (wall clock).
DISPLAY_RATE_HZ = 30.0


def add_display_nodes(nodes: list, sim_time: dict) -> None:
    """Put description_node and visualizer_node in front of the plant (``--visualize``).

    Off the loop: the plant does not wait for them (they are not in its start gate) and nothing
    in the loop reads what they publish. With the simulator, its ``true_state_rate`` is set so
    the visualiser draws the true link beside the estimate.
    """
    plant = nodes[-1]
    if plant.name == "sim_node":
        plant.parameters["true_state_rate"] = DISPLAY_RATE_HZ
    nodes[-1:-1] = [
        NodeLaunch("description_node", [], dict(sim_time)),
        NodeLaunch("visualizer_node", [], {"display_rate": DISPLAY_RATE_HZ, **sim_time},
                   wait_ready=True)]


#: Topics published by the nodes that start before the plant; the recorder must have matched
#: their publishers before the plant starts. Fast DDS sometimes discovers a participant only
#: after > 1 s, and the scenario player's schedule is published once, so without this wait a
#: bag could miss the set-points.
UPSTREAM_TOPICS = ("reference_trajectory", "estimated_state", "estimated_strain", "torque_command")


def emulator_port(ready: dict) -> int:
    """The port in the emulator's ready file (``udp_emulator --ready-file``)."""
    try:
        return int(ready["port"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"cannot read the emulator's port from its ready file {ready!r} "
                         "(expected a JSON object with an integer 'port')") from None


def readiness_conditions(nodes: list, namespace: str | None):
    """``{name: ready(pid)}`` for the supervisor, and the listener to close after the run.

    A ROS node is ready when its latched ``~/ready`` status from that very process has arrived
    (a status left by an earlier process of the same name does not count); the emulator when
    its ready file from that process exists.
    """
    from flexlink_common.ready_file import read_ready_file
    from flexlink_ros.readiness import ReadinessListener
    ros_nodes = [n.name for n in nodes if n.ros]
    listener = ReadinessListener(namespace) if ros_nodes else None
    conditions = {}
    for n in nodes:
        if n.ros:
            listener.watch(n.name)
            conditions[n.name] = lambda pid, name=n.name: listener.status(name, pid)
        elif n.ready_file is not None:
            conditions[n.name] = lambda pid, path=n.ready_file: read_ready_file(path, pid)
    return conditions, listener


def supervise(nodes: list, commands: dict, namespace: str | None, realtime_env: dict, *,
              loop_nodes=LOOP_NODES, stop_order=STOP_ORDER, restartable=(),
              **supervisor_options) -> int:
    """Run the planned nodes under one :class:`~flexlink_bringup.supervisor.Supervisor`.

    Each child starts once the children it waits for are ready (:func:`readiness_conditions`);
    the nodes in ``loop_nodes`` get ``realtime_env``; they stop in ``stop_order`` (the plant
    first: it zeroes its torque). ``supervisor_options`` go to the Supervisor as they are.
    Returns the run's exit status.
    """
    ready, listener = readiness_conditions(nodes, namespace)
    try:
        return Supervisor(
            [ChildSpec(n.name, commands[n.name], finishes_run=n.finishes_run,
                       ready=ready.get(n.name), wait_ready=n.wait_ready,
                       start_after=n.start_after, restartable=n.name in restartable,
                       env=realtime_env if n.name in loop_nodes else {}) for n in nodes],
            stop_order=[name for name in stop_order if name in commands],
            **supervisor_options).run().exit_status
    finally:
        if listener is not None:
            listener.close()


def check_restart_options(args) -> str | None:
    """What is wrong with ``--restart-policy`` / ``--max-restarts`` (a message), or None; sets
    ``args.max_restarts`` to the default when it was not given."""
    if args.max_restarts is not None and args.restart_policy != "restart":
        return ("--max-restarts needs --restart-policy restart (with the default policy 'stop' "
                "nothing is restarted)")
    if args.max_restarts is None:
        args.max_restarts = DEFAULT_MAX_RESTARTS
    if not 1 <= args.max_restarts <= 100:
        return f"--max-restarts {args.max_restarts}: must be an integer in 1..100"
    if args.restart_policy == "restart" and args.composed:
        return ("--restart-policy restart needs separate processes: with --composed every node "
                "runs in one process, which cannot restart one of them")
    return None


#: Allowed --rate [Hz]: the nodes' control_period range is 1e-4 .. 0.1 s.
RATE_RANGE_HZ = (10.0, 10000.0)


def realtime_environment(args) -> dict[str, str]:
    """The environment that asks ``node_main`` for the real-time set-up of ``args``."""
    from flexlink_plant import realtime
    env = {}
    if args.rt_priority:
        env[realtime.PRIORITY_ENV] = str(args.rt_priority)
    if args.cpu_dma_latency is not None:
        env[realtime.DMA_LATENCY_ENV] = str(args.cpu_dma_latency)
    return env


def check_realtime_options(args) -> str | None:
    """What is wrong with ``--rt-priority`` / ``--cpu-dma-latency`` (a message), or None."""
    from flexlink_plant.realtime import RealtimeRequest
    try:
        RealtimeRequest(priority=args.rt_priority, cpu_dma_latency_us=args.cpu_dma_latency)
    except ValueError as exc:
        return f"--rt-priority / --cpu-dma-latency: {exc}"
    return None


def check_rate_option(args) -> str | None:
    """What is wrong with ``--rate`` (a message), or None."""
    rate = getattr(args, "rate", None)
    if rate is None:
        return None
    low, high = RATE_RANGE_HZ
    if not (math.isfinite(rate) and low <= rate <= high):
        return f"--rate {rate:g}: must be a sample rate in {low:g}..{high:g} Hz"
    return None


def check_plant_options(args) -> str | None:
    """What is wrong with the plant/driver options (a message), or None."""
    if args.plant != "hw":
        if args.driver or args.emulate:
            return "--driver/--emulate need --plant hw"
        return None
    if args.lockstep:
        return "--lockstep is a simulator mode; the hardware (--plant hw) runs in real time"
    if args.emulate and args.driver not in (None, "udp"):
        return f"--emulate starts a UDP device emulator; it cannot stand in for --driver {args.driver}"
    if args.emulate and args.composed:
        return ("--emulate with --composed is not supported (the emulator is a separate process, "
                "not a node): run without --composed")
    if args.driver == "nidaqmx":
        from flexlink_plant.driver import DriverError
        from flexlink_hw.nidaqmx_driver import _import_nidaqmx
        try:
            _import_nidaqmx()
        except DriverError as exc:
            return f"--driver nidaqmx: {exc}"
    return None


def check_namespace(args) -> str | None:
    """What is wrong with ``--namespace`` as a ROS namespace (a message), or None."""
    if not getattr(args, "namespace", None):
        return None
    from rclpy.exceptions import InvalidNamespaceException
    from rclpy.validate_namespace import validate_namespace
    ns = "/" + args.namespace.strip("/")
    try:
        validate_namespace(ns)
    except InvalidNamespaceException as exc:
        reason = str(exc).splitlines()[0]
        return (f"--namespace {args.namespace!r} is not a valid ROS namespace ({reason}); use "
                "letters, digits and '_', tokens separated by '/', none starting with a digit, "
                "e.g. rig_1")
    return None


def _params_file_values(path: Path) -> dict:
    """``{section: {name: value}}`` of a ROS params file (flattened names, dots for groups)."""
    import yaml
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not a YAML parameter file: {exc}") from None
    out = {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a parameter file maps node names to ros__parameters")

    def flatten(mapping, prefix=""):
        for key, value in mapping.items():
            if isinstance(value, dict):
                yield from flatten(value, f"{prefix}{key}.")
            else:
                yield f"{prefix}{key}", value
    for section, body in data.items():
        if isinstance(body, dict) and isinstance(body.get("ros__parameters"), dict):
            out[str(section)] = dict(flatten(body["ros__parameters"]))
    return out


def _same_value(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)
    return str(a) == str(b)


def wiring_conflicts(nodes: list, params_files: list[Path], namespace: str | None) -> list[str]:
    """Where a ``--params`` file sets a parameter that the bring-up wires itself to another
    value (its ``-p`` would silently win). Sections that apply to a node: its name, its fully
    qualified name, ``/**`` and ``**``."""
    ns = "/" + namespace.strip("/") if namespace else ""
    problems = []
    files = [(f, _params_file_values(f)) for f in params_files]
    for n in nodes:
        if not n.ros:
            continue
        sections = {n.name, f"{ns}/{n.name}", f"{ns}/{n.name}".lstrip("/"), "/**", "**"}
        for f, values in files:
            for section, params in values.items():
                if section not in sections:
                    continue
                for key, wired in n.parameters.items():
                    if key in params and not _same_value(params[key], wired):
                        problems.append(f"{f} [{section}] sets {n.name} {key} = {params[key]!r}, "
                                        f"but the bring-up sets it to {wired!r}")
    return problems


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
        if not n.ros:
            raise ValueError(f"{n.name} is not a node and cannot be composed")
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


def _command(n: NodeLaunch, executable: str, common: list):
    """The command of one child: a list, or (``late_parameters``) a function of the readiness
    values of the children started before it (see :class:`flexlink_bringup.supervisor.ChildSpec`)."""
    if not n.ros:
        return [executable, *n.arguments]
    if not n.late_parameters:
        return [executable, *n.arguments, *n.ros_args(common)]

    def command(ready_values: dict, dry_run: bool = False) -> list:
        params = dict(n.parameters)
        for name, (child, parse) in n.late_parameters.items():
            params[name] = f"<port from {child}>" if dry_run else parse(ready_values[child])
        return [executable, *n.arguments,
                *NodeLaunch(n.name, n.arguments, params).ros_args(common)]
    return command


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scenario = get_scenario(args.scenario)
    except (ValueError, OSError) as exc:
        print(f"flexlink-bringup: {exc}", file=sys.stderr)
        return 2
    if Path(args.scenario).suffix in (".yaml", ".yml", ".json"):
        args.scenario = str(Path(args.scenario).resolve())
    problem = (check_namespace(args) or check_plant_options(args) or check_rate_option(args)
               or check_restart_options(args) or check_realtime_options(args))
    if problem:
        print(f"flexlink-bringup: {problem}", file=sys.stderr)
        return 2
    params_files = [Path(f) for f in args.params]
    missing = [str(f) for f in params_files if not f.is_file()]
    if missing:
        print(f"flexlink-bringup: parameter file(s) not found: {', '.join(missing)}",
              file=sys.stderr)
        return 2
    params_files = [f.resolve() for f in params_files]
    if args.experiment:
        return _run_experiments(args, params_files)

    run_dir = bag = None
    if args.record:
        run_dir = Path(args.record) / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario.name}"
        bag = run_dir / "bag"
    nodes = plan_nodes(args, scenario, bag)
    try:
        conflicts = wiring_conflicts(nodes, params_files, args.namespace)
    except (OSError, ValueError) as exc:
        print(f"flexlink-bringup: {exc}", file=sys.stderr)
        return 2
    if conflicts:
        print("flexlink-bringup: --params conflicts with the bring-up's own settings (from "
              "--scenario, --lockstep, --rate, --controller, ...); remove these keys from the "
              "file or change the option:\n  " + "\n  ".join(conflicts), file=sys.stderr)
        return 2
    common = _common_ros_args(args, params_files)
    try:
        commands = {n.name: _command(n, find_executable(n.name), common) for n in nodes}
    except FileNotFoundError as exc:
        print(f"flexlink-bringup: {exc}", file=sys.stderr)
        return 2
    restart = (f", restart policy restart (at most {args.max_restarts} per node)"
               if args.restart_policy == "restart" else "")
    print(f"[bringup] scenario {scenario.name!r} ({scenario.duration_s:g} s), plant {args.plant}, "
          f"controller {args.controller}, estimator {args.estimator}"
          f"{', lock-step' if args.lockstep else ''}{restart}; params: "
          f"{', '.join(map(str, params_files)) or 'node defaults'}", flush=True)
    realtime_env = realtime_environment(args)
    if args.dry_run:
        for n in nodes:
            cmd = commands[n.name]
            if callable(cmd):   # shown with what it will get from the earlier child
                cmd = cmd({}, dry_run=True)
            env = realtime_env if n.name in LOOP_NODES else {}
            print(" ".join([f"{k}={v}" for k, v in env.items()] + list(cmd)))
        return 0
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=False)

    if args.composed:
        os.environ.update(realtime_env)     # one process: the recorder shares its set-up
        status = _run_composed(nodes, common, args.executor)
    else:
        status = supervise(nodes, commands, args.namespace, realtime_env,
                           restartable=RESTARTABLE, max_duration=args.timeout,
                           restart_policy=args.restart_policy, max_restarts=args.max_restarts)

    if bag is not None:
        print(f"[bringup] bag: {bag}", flush=True)
        if not args.no_report:
            status = _write_report(bag, run_dir / "report") or status
    return status


def _run_experiments(args, params_files: list[Path]) -> int:
    from flexlink_sim.identification import experiments_from

    from .experiment_runs import check_experiment_options, run_experiments
    try:
        experiments = experiments_from(args.experiment)
    except ValueError as exc:
        print(f"flexlink-bringup: --experiment: {exc}", file=sys.stderr)
        return 2
    problem = check_experiment_options(args, experiments)
    if problem:
        print(f"flexlink-bringup: {problem}", file=sys.stderr)
        return 2
    return run_experiments(args, experiments, args.experiment, params_files)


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
