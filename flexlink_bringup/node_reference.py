"""flexlink-node-reference: writes docs/nodes.md, the reference of every node.

The parameter tables come from what each node declares (its ``declare_parameters`` call, read
without running the node: :func:`flexlink_ros.node_main.node_parameters`), so they cannot drift
from the code; the topic and service tables are written here from :mod:`flexlink_common.topics` and
:mod:`flexlink_ros.qos`. ``test_node_reference.py`` fails when docs/nodes.md differs from what
this module writes; after changing a node's parameters run::

    flexlink-node-reference docs/nodes.md
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from flexlink_ros import qos, readiness
from flexlink_common import topics

from .node_roles import module_of, role

from .description_node import DESCRIPTION_QOS as _DESCRIPTION_QOS
from .visualizer_node import _LATEST, DISPLAY_QOS as _DISPLAY_QOS, TF_QOS, TF_STATIC_QOS

__all__ = ["NODES", "render", "main"]


def _qos_text(profile: QoSProfile) -> str:
    rel = "reliable" if profile.reliability == ReliabilityPolicy.RELIABLE else "best effort"
    dur = ("transient-local" if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
           else "volatile")
    return f"{rel}, {dur}, depth {profile.depth}"


_PUB = qos.publisher_profile
_JS = (topics.JOINT_STATES, topics.RIG_TOPICS[topics.JOINT_STATES])
_STRAIN = (topics.STRAIN, topics.RIG_TOPICS[topics.STRAIN])
_CMD = (topics.TORQUE_COMMAND, topics.RIG_TOPICS[topics.TORQUE_COMMAND])
_REF = (topics.REFERENCE, topics.RIG_TOPICS[topics.REFERENCE])
_TRAJ = (topics.REFERENCE_TRAJECTORY, topics.RIG_TOPICS[topics.REFERENCE_TRAJECTORY])
_EST = (topics.ESTIMATED_STATE, topics.RIG_TOPICS[topics.ESTIMATED_STATE])
_EST_STRAIN = (topics.ESTIMATED_STRAIN, topics.RIG_TOPICS[topics.ESTIMATED_STRAIN])
_DIAG = (topics.DIAGNOSTICS, topics.RIG_TOPICS[topics.DIAGNOSTICS], _PUB(qos.DIAGNOSTICS),
         "status every diagnostic_updater.period (1 s); name = the node's full name; in a "
         "namespace `<ns>/diagnostics`")
_CLOCK = (topics.CLOCK, "rosgraph_msgs/msg/Clock")


def _ready(when: str, *keys: str) -> tuple:
    """The node's readiness topic (flexlink_ros.readiness): when it is published, its keys."""
    names = ", ".join(f"`{k}`" for k in (readiness.PID_KEY, *keys))
    return ("pub", readiness.READY_TOPIC, readiness.READY_TYPE, readiness.ready_qos(),
            f"once per process, {when}; keys {names} (docs/ros.md)")

#: What every controller node subscribes and publishes (controller_node_base).
_CONTROLLER_TOPICS = [
    ("sub", *_EST, qos.ESTIMATE, "each estimate is answered by one command"),
    ("sub", *_REF, qos.REFERENCE, "hub-angle set-point [rad], from the next estimate; any "
     "publisher matches (a default-QoS one too)"),
    ("sub", *_TRAJ, qos.REFERENCE_TRAJECTORY, "scheduled set-points, each from header.stamp + "
     "time_from_start by sample stamp (the set-point in force holds until the first); "
     "the newest of the two wins; no set-point: no command (in lock-step sim time then stands "
     "at 0)"),
    ("pub", *_CMD, _PUB(qos.COMMAND), "requested hub torque [N m]"),
    ("pub", *_DIAG),
    _ready("when it is active (its first activation) and has matched an estimated_state "
           "publisher", "controller")]

#: Both plants' services (flexlink_ros.estop_services).
_ESTOP_SERVICES = [("estop", "std_srvs/srv/Trigger", "latch zero torque"),
                   ("reset_estop", "std_srvs/srv/Trigger", "release the latch (refused, with "
                    "the reason, while its cause persists)")]

#: The managed nodes' lifecycle services (rclpy.lifecycle; flexlink_ros.managed_node).
_LIFECYCLE_SERVICES = [
    ("~/change_state", "lifecycle_msgs/srv/ChangeState", "configure, activate, deactivate, "
     "cleanup, shutdown (docs/ros.md, \"Managed nodes\"); an invalid one is refused"),
    ("~/get_state", "lifecycle_msgs/srv/GetState", "the current state"),
    ("~/get_available_transitions", "lifecycle_msgs/srv/GetAvailableTransitions", "also "
     "`~/get_available_states`, `~/get_transition_graph`; `~/transition_event` is published, "
     "and `~/process`, latched: the process's `pid` (docs/ros.md)")]

#: The controllers' action server (flexlink_ros.trajectory_action), listed with the services.
_CONTROLLER_ACTIONS = [
    ("~/follow_joint_trajectory", "control_msgs/action/FollowJointTrajectory",
     "action: move `hub` along a trajectory (tolerances, feedback, cancel holds the angle; "
     "docs/ros.md)")]

#: node executable -> (node class in the module of its entry point (flexlink_bringup.node_roles),
#: what it is, [(direction, topic, type, qos, note)],
#: [(service, type, meaning)])
NODES = {
    "sim_node": ("SimNode", "The simulated rig (nonlinear model, sensors, "
                 "actuator). Real-time mode paces itself on the wall clock; lock-step mode "
                 "publishes `/clock` and steps once per command.", [
                     ("pub", *_JS, _PUB(qos.SAMPLES), "joint `hub`; effort = applied torque"),
                     ("pub", *_STRAIN, _PUB(qos.SAMPLES), "measured strain at the gauge"),
                     ("pub", *_CLOCK, _PUB(qos.CLOCK), "lock-step only; in a namespace "
                      "`<ns>/clock`"),
                     ("pub", *_DIAG),
                     ("sub", *_CMD, qos.COMMAND_LATEST, "only the newest command is applied"),
                     _ready("on its first activation (the first sample still waits for the "
                            "start gate)")],
                 _ESTOP_SERVICES),
    "hw_bridge_node": ("HwBridgeNode", "The bridge to the real rig "
                       "(UDP device or NI-DAQmx boards), same topics as the simulator.", [
                           ("pub", *_JS, _PUB(qos.SAMPLES), "joint `hub`; effort = applied torque "
                            "(the device's; the commanded one is `torque_sent` on diagnostics)"),
                           ("pub", *_STRAIN, _PUB(qos.SAMPLES), "strain, bias removed"),
                           ("pub", *_DIAG),
                           ("sub", *_CMD, qos.COMMAND_LATEST, "only the newest is applied"),
                           _ready("on its first activation (driver open, loop running)",
                                  "driver")],
                       [*_ESTOP_SERVICES,
                        ("acknowledge_rehome", "std_srvs/srv/Trigger", "after a device restart: "
                         "the link is at initial_angle again (docs/hardware.md)")]),
    "estimator_node": ("EstimatorNode", "Kalman observer "
                       "(steady-state or extended) from hub angle and applied torque.", [
                           ("sub", *_JS, qos.SAMPLES, ""),
                           ("pub", *_EST, _PUB(qos.ESTIMATE), "header stamp = the sample's; "
                            "named state entries (docs/ros.md)"),
                           ("pub", *_EST_STRAIN, _PUB(qos.ESTIMATE), "strain from the estimate"),
                           ("pub", *_DIAG),
                           _ready("on its first activation", "observer")], []),
    "mpc_node": ("MPCNode", "Incremental MPC (paper section IV).", _CONTROLLER_TOPICS,
                 _CONTROLLER_ACTIONS),
    "lq_node": ("LQNode", "LQ with integral action (paper eq. 26-30).", _CONTROLLER_TOPICS,
                _CONTROLLER_ACTIONS),
    "controller_node": ("PluginControllerNode", "A controller from outside the package, named "
                        "by `controller` (docs/extending.md); also `settings_file` (default: its "
                        "settings class's defaults) and one parameter per settings field, as "
                        "for `mpc_node`.", _CONTROLLER_TOPICS, _CONTROLLER_ACTIONS),
    "scenario_node": ("ScenarioNode", "Plays a scenario's timed "
                      "set-points; `set_point` sets one at run time.", [
                          ("pub", *_TRAJ, qos.REFERENCE_TRAJECTORY, "the whole schedule, once; "
                           "a late subscriber gets it"),
                          ("sub", *_JS, qos.SAMPLES, "only with start_on_first_sample, until "
                           "the first sample"),
                          _ready("when the start set-point or the schedule is out")], []),
    "excitation_node": ("ExcitationNode", "An identification "
                        "experiment (hold + excitation) in place of estimator and controller "
                        "(`flexlink-bringup --experiment`, docs/your-rig.md).", [
                            ("sub", *_JS, qos.SAMPLES, "each sample is answered by one command"),
                            ("pub", *_CMD, _PUB(qos.COMMAND), "hold + excitation [N m]"),
                            _ready("when it listens for samples", "experiment")], []),
    "description_node": ("DescriptionNode", "Publishes the "
                         "rig's URDF, generated from the link file (docs/visualization.md).", [
                             ("pub", topics.ROBOT_DESCRIPTION,
                              topics.DISPLAY_TOPICS[topics.ROBOT_DESCRIPTION], _DESCRIPTION_QOS,
                              "a late subscriber gets it"),
                             ("pub", *_DIAG),
                             _ready("when robot_description is out")], []),
    "visualizer_node": ("VisualizerNode", "The deflected link "
                        "as markers and the hub TF, at a display rate, off the loop.", [
                            ("sub", *_EST, _LATEST, "newest only, taken on each display tick"),
                            ("sub", topics.TRUE_STATE, topics.DISPLAY_TOPICS[topics.TRUE_STATE],
                             _LATEST, "the simulator's true state (sim_node true_state_rate)"),
                            ("sub", *_JS, _LATEST, "newest only"),
                            ("pub", topics.LINK_MARKERS, topics.DISPLAY_TOPICS[topics.LINK_MARKERS],
                             _PUB(_DISPLAY_QOS), "namespaces `estimate` and `true`"),
                            ("pub", topics.TF, topics.DISPLAY_TOPICS[topics.TF], TF_QOS,
                             "base -> link at the hub angle, as robot_state_publisher would"),
                            ("pub", topics.TF_STATIC, topics.DISPLAY_TOPICS[topics.TF_STATIC],
                             TF_STATIC_QOS, "the URDF's fixed joints, once"),
                            ("pub", *_DIAG),
                            _ready("when its display timer runs")], []),
    "foxglove_node": ("FoxgloveNode", "The live view: a Foxglove WebSocket server (optional "
                      "`foxglove-sdk`) streaming the rig's topics, the URDF and the transforms "
                      "as CDR with `ros2msg` schemas (docs/visualization.md).", [
                          ("sub", "(the rig's and the display topics)", "", None, "reliable; "
                           "transient-local for robot_description, /tf_static and "
                           "reference_trajectory; taken every publish_rate tick, newest only "
                           "for the sample-rate topics"),
                          ("pub", *_DIAG),
                          _ready("when its server listens", "port", "url")], []),
    "recorder_node": ("RecorderNode", "Records the rig's topics "
                      "to a rosbag2 (sqlite3 or mcap), matching each publisher's QoS.", [
                          ("sub", "(every rig topic)", "", None, "transient-local, plus volatile "
                           "where a publisher offers it (see docs/recording.md)"),
                          ("sub", *_CLOCK, qos.CLOCK, "with record_clock"),
                          ("pub", *_DIAG),
                          _ready("when it records and every topic of ready_topics has a matched "
                                 "publisher", "bag")], []),
}


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _parameter_table(specs) -> list[str]:
    from flexlink_ros.params import _default_text   # the same rendering as --help
    rows = ["| parameter | type | default | allowed | run time | description |",
            "|---|---|---|---|---|---|"]
    for s in specs:
        kind = {bool: "bool", int: "integer", float: "double", str: "string"}.get(
            s.value_type, "list")
        bounded = s.choices is not None or s.min_value is not None or s.max_value is not None
        rows.append(f"| `{s.name}` | {kind} | `{_default_text(s)}` | "
                    f"{_cell(s.allowed()) if bounded else 'any'} | "
                    f"{'read-only' if s.read_only else 'writable'} | {_cell(s.description)} |")
    return rows


def render() -> str:
    """The whole of docs/nodes.md."""
    import importlib

    from flexlink_ros.node_main import node_parameters
    out = ["# Node reference",
           "",
           "Generated by `flexlink-node-reference docs/nodes.md` from the nodes' declared "
           "parameters; do not edit by hand. Topic names are relative (a namespace holds one "
           "rig) except `/clock`, `/diagnostics`, `/tf` and `/tf_static`; a node started in a "
           "namespace moves `/clock` and `/diagnostics` into it (`-r __ns:=/rig1` gives "
           "`/rig1/clock`, `/rig1/diagnostics`) and prefixes its frames with it (`rig1/base`). "
           "Every node also answers `--help` with its "
           "parameters. *writable* parameters can be changed at run time "
           "(`ros2 param set`) and take effect at once (a request with several values, "
           "SetParameters or SetParametersAtomically, is applied all or nothing); *read-only* "
           "ones only at start-up "
           "(`-p name:=value` or `--params-file`). An unknown name, a wrong type or a value "
           "outside its range stops the node at start-up with exit code 2, and is refused "
           "with a reason at run time.",
           ""]
    for name, (cls, about, endpoints, services) in NODES.items():
        specs = node_parameters(getattr(importlib.import_module(module_of(name)), cls))
        out += [f"## {name}", "", about, "", "| | topic | type | QoS | note |", "|---|---|---|---|---|"]
        for direction, topic, msgtype, profile, note in endpoints:
            out.append(f"| {direction} | `{topic}` | {msgtype and f'`{msgtype}`'} | "
                       f"{_qos_text(profile) if profile is not None else ''} | {_cell(note)} |")
        out.append("")
        if role(name).managed:
            services = [*services, *_LIFECYCLE_SERVICES]
        if services:
            out += ["| service | type | meaning |", "|---|---|---|"]
            out += [f"| `{s}` | `{t}` | {m} |" for s, t, m in services]
            out.append("")
        out += _parameter_table(specs) if specs else ["(no parameters)"]
        out.append("")
    return "\n".join(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="flexlink-node-reference",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("out", nargs="?", help="file to write (default: print)")
    args = parser.parse_args(argv)
    text = render()
    if args.out:
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
