"""config/nodes_default.yaml documents every parameter of the algorithm nodes with its default:
check that it says what the code declares (no ROS needed), and that the nodes accept it."""
from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from support.ros_process import VENV_BIN, NodeProcess, RosProbe

CONFIG = Path(__file__).resolve().parents[2] / "config" / "nodes_default.yaml"


def _declared():
    from flexlink_ros import estimator_node
    from flexlink_control.construction import controller_kind
    from flexlink_ros.controller_node_base import COMMON_PARAMETERS
    from flexlink_ros import sim_node

    # The controllers' settings parameters take their defaults from settings_file (one of
    # config/mpc_*.yaml, lq.yaml): this file documents only what precedes them.
    def controller(name):
        return {**{s.name: s.default for s in COMMON_PARAMETERS},
                "settings_file": controller_kind(name).default_settings}

    return {
        "sim_node": {s.name: s.default for s in sim_node.PARAMETERS},
        "estimator_node": {s.name: s.default for s in estimator_node.PARAMETERS},
        "mpc_node": controller("mpc"),
        "lq_node": controller("lq"),
    }


def _documented() -> dict:
    """The file with its commented-out keys (those flexlink-bringup sets) put back."""
    return yaml.safe_load(re.sub(r"^(    )# (?=[a-z_.]+: )", r"\1", CONFIG.read_text(), flags=re.M))


def test_defaults_file_lists_every_parameter_with_its_declared_default():
    data = _documented()
    declared = _declared()
    assert set(data) == set(declared)
    for node, defaults in declared.items():
        documented = data[node]["ros__parameters"]
        assert documented == defaults, f"{node}: {CONFIG.name} and the code disagree"
        for name, value in documented.items():
            # A params file integer for a double parameter is refused by rclpy at start-up.
            assert type(value) is type(defaults[name]), f"{node}.{name}: {value!r}"


def test_the_bring_up_accepts_the_defaults_file_as_shipped_and_sets_what_it_comments_out(capsys):
    """The template is the file to copy for --params: the bring-up accepts it as it is in every
    mode, and the keys it comments out are exactly those the bring-up sets (so a copy that
    uncomments one is refused, naming it, rather than silently overridden)."""
    from flexlink_bringup.bringup import main
    shipped = yaml.safe_load(CONFIG.read_text())
    commented = {node: set(values["ros__parameters"]) - set(shipped[node]["ros__parameters"])
                 for node, values in _documented().items()}
    wired = {node: set() for node in commented}
    for argv in ([], ["--lockstep"], ["--rate", "500", "--visualize"], ["--controller", "lq", "--rate", "200"],
                 ["--estimator", "ekf", "--lockstep", "--record", "/tmp/unused"]):
        assert main([*argv, "--params", str(CONFIG), "--dry-run"]) == 0, capsys.readouterr().err
        for line in capsys.readouterr().out.splitlines():
            # the executable: the first word of the line after its environment
            node = next((w for w in line.split() if w.endswith("_node")), "").rsplit("/", 1)[-1]
            if node in wired:
                wired[node] |= set(re.findall(r"-p ([\w.]+):=", line)) - {"use_sim_time"}
    assert commented == wired


@pytest.mark.ros
def test_every_node_starts_with_the_defaults_file():
    nodes = ("sim_node", "estimator_node", "mpc_node", "lq_node")
    procs = [NodeProcess([node, "--ros-args", "--params-file", str(CONFIG)]) for node in nodes]
    try:
        with RosProbe() as probe:
            for node, proc in zip(nodes, procs):
                assert probe.wait_ready(node, proc.pid, timeout=60.0), proc.output
                assert proc.proc.poll() is None, proc.output
    finally:
        for proc in procs:
            assert proc.stop() == 0, proc.output   # SIGINT: an orderly stop is exit code 0


ROS_NODES = ("sim_node", "estimator_node", "mpc_node", "lq_node", "scenario_node",
             "recorder_node", "hw_bridge_node")


@pytest.fixture(scope="module")
def help_outputs():
    """``{node: (exit status, stdout, stderr)}`` of ``<node> --help`` for every node, all run at
    once (each is one short process that starts no node; they do not talk to each other).

    Apart: the help is the executable's stdout, while the middleware logs on stderr. Building
    the node to read its parameters creates a DDS participant, and a dozen created at once in
    one domain contend for Fast DDS's shared-memory port locks; on a loaded machine one can wait
    past Fast DDS's 2 s lock timeout and log "[RTPS_TRANSPORT_SHM Error] Failed init_port
    ...: open_and_lock_file failed" before the help (Fast DDS then goes on with the port)."""
    import subprocess
    procs = {node: subprocess.Popen([str(VENV_BIN / node), "--help"], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
             for node in ROS_NODES}
    try:
        out = {}
        for node, proc in procs.items():
            stdout, stderr = proc.communicate(timeout=60)
            out[node] = (proc.returncode, stdout, stderr)
        return out
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.mark.ros
@pytest.mark.parametrize("node", ROS_NODES)
def test_every_node_answers_help_with_its_parameters_without_starting(node, help_outputs):
    from flexlink_bringup.node_executables import node_class
    from flexlink_ros.node_main import node_parameters
    specs = node_parameters(node_class(node))
    assert specs, f"{node} declares no parameters?"
    code, out, err = help_outputs[node]
    assert code == 0, out + err
    assert out.startswith(f"usage: {node}"), out + err
    for spec in specs:
        assert f"  {spec.name} (" in out, (spec.name, out)
        assert ("read-only" if spec.read_only else "writable at run time") in out
    # Nothing started: no node logged (a started node logs through rcl: "[INFO] [...]").
    for text in (out, err):
        assert "[INFO]" not in text and "Traceback" not in text, out + err


def test_help_lists_what_the_module_declares():
    """Two paths to one list: the module's own PARAMETERS and what the constructor declares."""
    from flexlink_ros import estimator_node
    from flexlink_ros.node_main import node_parameters
    from flexlink_ros import sim_node
    assert node_parameters(sim_node.SimNode) == list(sim_node.PARAMETERS)
    assert node_parameters(estimator_node.EstimatorNode) == list(estimator_node.PARAMETERS)


@pytest.mark.ros
def test_unknown_command_line_parameter_is_refused():
    with NodeProcess(["scenario_node", "--ros-args", "-p", "scenaro:=test2"]) as proc:
        assert proc.wait(60) == 2, proc.output
    assert "unknown parameter(s) ['scenaro'] in -p" in proc.output, proc.output
    assert "'scenario'" in proc.output      # the declared names are listed


@pytest.mark.ros
def test_bad_namespace_is_a_configuration_error_not_a_traceback():
    with NodeProcess(["scenario_node", "--ros-args", "-r", "__ns:=/rig-1"]) as proc:
        assert proc.wait(60) == 2, proc.output
    assert "configuration error: bad ROS arguments" in proc.output, proc.output
    assert "Traceback" not in proc.output
