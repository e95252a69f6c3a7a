"""config/nodes_default.yaml documents every parameter of the algorithm nodes with its default:
check that it says what the code declares (no ROS needed), and that the nodes accept it."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from ros_process import NodeProcess

CONFIG = Path(__file__).resolve().parent.parent / "config" / "nodes_default.yaml"


def _declared():
    from flexlink_control import estimator_node, lq_node, mpc_node
    from flexlink_control.controller_node_base import COMMON_PARAMETERS
    from flexlink_sim import sim_node

    def controller(cls):
        return {**{s.name: s.default for s in COMMON_PARAMETERS},
                "settings_file": cls.DEFAULT_SETTINGS}

    return {
        "sim_node": {s.name: s.default for s in sim_node.PARAMETERS},
        "estimator_node": {s.name: s.default for s in estimator_node.PARAMETERS},
        "mpc_node": controller(mpc_node.MPCNode),
        "lq_node": controller(lq_node.LQNode),
    }


def test_defaults_file_lists_every_parameter_with_its_declared_default():
    data = yaml.safe_load(CONFIG.read_text())
    declared = _declared()
    assert set(data) == set(declared)
    for node, defaults in declared.items():
        documented = data[node]["ros__parameters"]
        assert documented == defaults, f"{node}: {CONFIG.name} and the code disagree"
        for name, value in documented.items():
            # A params file integer for a double parameter is refused by rclpy at start-up.
            assert type(value) is type(defaults[name]), f"{node}.{name}: {value!r}"


@pytest.mark.ros
def test_every_node_starts_with_the_defaults_file():
    procs = [NodeProcess([node, "--ros-args", "--params-file", str(CONFIG)])
             for node in ("sim_node", "estimator_node", "mpc_node", "lq_node")]
    try:
        for proc, ready in zip(procs, ("simulated rig:", "ready", "ready", "ready")):
            assert proc.wait_for_output(ready, 60.0), proc.output
            assert proc.proc.poll() is None, proc.output
    finally:
        for proc in procs:
            assert proc.stop() == 0, proc.output   # SIGINT: an orderly stop is exit code 0
