"""Bad ROS parameter files for every node (``--ros-args --params-file F``).

One file per node holds several bad values at once (a wrong type, an out-of-range value, an
unknown key); parameters are declared in a fixed order, so the *first* bad one declared is the
one reported. Every node must exit with code 2 (configuration error: nothing was built), name
the parameter, its value and the allowed range/choices, and never publish a sample (so it never
applied a torque). The seven processes start together so their 1-2 s start-ups overlap.
"""
from __future__ import annotations

import math
import textwrap

import pytest

from support.ros_process import NodeProcess, RosProbe

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 90.0    # seven rclpy processes on two loaded cores

# node -> (params-file body, texts the error must contain)
CASES = {
    "sim_node": ("""\
        control_period: 5.0          # out of range (first declared bad one)
        watchdog_timeout: "abc"      # wrong type
        no_such_parameter: 1         # unknown
        """, ["'control_period'", "5.0", "out of range", "[0.0001, 0.1]"]),
    "estimator_node": ("""\
        estimator_type: 7            # wrong type: a string is required
        control_period: -1.0
        """, ["'estimator_type'", "wrong type", "'kalman'", "'ekf'"]),
    "mpc_node": ("""\
        control_period: 1            # an integer where a double is required
        linearization_angle: 10.0
        """, ["'control_period'", "wrong type", "[0.0001, 0.1]", "decimal point"]),
    "lq_node": ("""\
        linearization_angle: 10.0    # beyond +-pi
        settings_file: 3
        """, ["'linearization_angle'", "10.0", "out of range",
              f"[{-math.pi!r}, {math.pi!r}]"]),
    "scenario_node": ("""\
        duration: -5.0               # below -1
        exit_at_end: "sometimes"
        """, ["'duration'", "-5.0", "[-1.0, 86400.0]"]),
    "recorder_node": ("""\
        bag_path: "{tmp}/bag"
        storage: zip                 # not a choice
        commit_period: 0.0           # below 0.05
        """, ["'storage'", "'zip'", "'sqlite3'", "'mcap'"]),
    "hw_bridge_node": ("""\
        watchdog_timeout: 50.0       # above 5 s
        torque_limit: "lots"
        """, ["'watchdog_timeout'", "50.0", "out of range", "[0.001, 5.0]"]),
}


def _params_file(tmp_path, node, body):
    path = tmp_path / f"{node}.yaml"
    body = textwrap.indent(textwrap.dedent(body).format(tmp=tmp_path), "    ")
    path.write_text(f"{node}:\n  ros__parameters:\n{body}")
    return path


@pytest.mark.timeout(300)
def test_every_node_refuses_a_bad_params_file(tmp_path):
    from sensor_msgs.msg import JointState

    from flexlink_ros import qos
    from flexlink_common import topics

    with RosProbe("params_probe") as probe:
        samples = []
        probe.node.create_subscription(JointState, topics.JOINT_STATES, samples.append,
                                       qos.SAMPLES)
        procs = {node: NodeProcess([node, "--ros-args", "--params-file",
                                    str(_params_file(tmp_path, node, body))])
                 for node, (body, _) in CASES.items()}
        try:
            for node, proc in procs.items():
                rc = proc.wait(START_TIMEOUT_S)
                out = proc.output
                assert rc == 2, f"{node}: exit code {rc}, expected 2 (configuration error)\n{out}"
                for text in CASES[node][1]:
                    assert text in out, f"{node}: {text!r} missing from the message:\n{out}"
                assert "Traceback" not in out, f"{node}: a clear message, not a traceback:\n{out}"
        finally:
            for proc in procs.values():
                if proc.proc.poll() is None:
                    proc.stop()
        probe.spin_for(0.5)
        assert samples == [], "a node with a bad configuration published a sample"


# A key in the node's own section that it does not declare is refused (rclpy alone would ignore
# it); keys in '/**' sections stay allowed, they are shared by all nodes.
@pytest.mark.timeout(120)
def test_unknown_key_in_a_params_file_is_refused(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("sim_node:\n  ros__parameters:\n    watchdog_timout: 0.1\n")
    with NodeProcess(["sim_node", "--ros-args", "--params-file", str(path)]) as sim:
        started = sim.wait_for_output("simulated rig:", START_TIMEOUT_S)
        assert not started and sim.wait(START_TIMEOUT_S) == 2, sim.output
        assert "watchdog_timout" in sim.output
