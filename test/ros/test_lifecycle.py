"""Managed nodes (flexlink_ros.managed_node) driven by a plain rclpy client over the standard
lifecycle_msgs services: configure, activate, deactivate, cleanup, shutdown, with the torque
at each state, and an invalid transition refused without ending the node.

Real processes over the real middleware; the plant is sim_node in real time (the torque it
applies is the effort of its samples and the torque its loop wrote, on its diagnostics) or the
hardware bridge against the UDP device emulator, judged on what the device received.
"""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import pytest

from support.ros_process import START_TIMEOUT_S, NodeProcess, RosProbe, ask_until_answered

pytestmark = pytest.mark.ros

# A torque well inside the link's limit (Table I rig: 10 N m) and reached in 0.5 ms at the
# plant's 1000 N m/s rate bound, so every sample once the drive is enabled has exactly it.
TORQUE = 0.5


class PlainLifecycleClient:
    """The standard services called as any ROS 2 client does (``ros2 lifecycle set``), written
    from lifecycle_msgs' definitions, not from flexlink_ros.lifecycle_client: ChangeState with the
    transition's id (lifecycle_msgs/msg/Transition), GetState for the state's label."""

    def __init__(self, node, target: str):
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState, GetState
        self._change = node.create_client(ChangeState, f"{target}/change_state")
        self._get = node.create_client(GetState, f"{target}/get_state")
        # shutdown as these tests ask for it: from unconfigured (after cleanup)
        self._ids = {"configure": Transition.TRANSITION_CONFIGURE,
                     "cleanup": Transition.TRANSITION_CLEANUP,
                     "activate": Transition.TRANSITION_ACTIVATE,
                     "deactivate": Transition.TRANSITION_DEACTIVATE,
                     "shutdown": Transition.TRANSITION_UNCONFIGURED_SHUTDOWN}

    def services_ready(self) -> bool:
        return self._change.service_is_ready() and self._get.service_is_ready()

    def change_async(self, transition: str):
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        return self._change.call_async(
            ChangeState.Request(transition=Transition(id=self._ids[transition])))

    def state_async(self):
        from lifecycle_msgs.srv import GetState
        return self._get.call_async(GetState.Request())


def _result(probe: RosProbe, future, what: str):
    assert probe.spin_until(future.done, START_TIMEOUT_S), f"no answer to {what}"
    return future.result()


def _change(probe, client, transition: str) -> bool:
    return _result(probe, client.change_async(transition), transition).success


def _state(probe, client) -> str:
    response = ask_until_answered(client.state_async, probe.spin_until)
    assert response is not None, "no answer to get_state"
    return response.current_state.label


def test_sim_node_lifecycle_from_a_plain_client_with_the_torque_at_each_state():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from std_srvs.srv import Trigger

    from flexlink_ros.diagnostics_tap import DiagnosticsTap

    # watchdog 10 s (its maximum): the test's own publisher, 50 Hz from a Python timer, may
    # stall for long on a loaded machine; the watchdog is not what this test is about.
    proc = NodeProcess(["sim_node", "--ros-args", "-p", "autostart:=false",
                        "-p", "watchdog_timeout:=10.0", "-p", "diagnostic_updater.period:=0.1"])
    probe = RosProbe("lifecycle_client")
    try:
        node = probe.node
        client = PlainLifecycleClient(node, "/sim_node")
        tap = DiagnosticsTap(node, "sim_node")
        samples: list[tuple[float, float]] = []      # (stamp [s], effort [N m])
        node.create_subscription(
            JointState, "joint_states",
            lambda m: samples.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
                                      m.effort[0])),
            QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE))
        command = node.create_publisher(Float64, "torque_command", 10)
        node.create_timer(0.02, lambda: command.publish(Float64(data=TORQUE)))
        estop = node.create_client(Trigger, "estop")    # relative, as the node offers it

        def status_in(state: str) -> bool:
            return tap.get("lifecycle_state") == state

        assert probe.spin_until(client.services_ready, START_TIMEOUT_S), proc.output
        # unconfigured: no rig, no loop; nothing to stop. An invalid transition is refused, the
        # node stays where it was and keeps running (rclpy alone would end the process).
        assert _state(probe, client) == "unconfigured"
        assert not _change(probe, client, "activate")
        assert _state(probe, client) == "unconfigured" and proc.poll() is None
        # the node logs before it answers, but its output reaches this process by a pipe: wait
        assert proc.wait_for_output("is not valid in state unconfigured"), proc.output
        assert probe.spin_until(estop.service_is_ready, START_TIMEOUT_S)
        answer = _result(probe, estop.call_async(Trigger.Request()), "estop")
        assert not answer.success and "not configured" in answer.message

        # inactive: the rig is built, its loop runs, the start gate is closed: zero torque, the
        # drive disabled, and simulated time does not run although commands arrive.
        assert _change(probe, client, "configure")
        assert _state(probe, client) == "inactive"
        assert probe.spin_until(lambda: status_in("inactive"), START_TIMEOUT_S)
        assert float(tap.get("torque_sent_nm")) == 0.0 and tap.get("drive_enabled") == "False"
        assert float(tap.get("sim_time_s")) == 0.0 and samples == []

        # active: samples flow and the commanded torque is applied.
        assert _change(probe, client, "activate")
        assert _state(probe, client) == "active"
        assert probe.spin_until(lambda: any(e == TORQUE for _, e in samples), START_TIMEOUT_S), \
            (samples[-3:], proc.output[-2000:])
        assert probe.spin_until(lambda: status_in("active") and tap.get("drive_enabled") == "True",
                                START_TIMEOUT_S)
        assert float(tap.get("torque_sent_nm")) == TORQUE

        # inactive again: the deactivate wrote zero with the drive disabled before it answered;
        # simulated time stops (the statuses after it all show one time) and no sample comes.
        assert _change(probe, client, "deactivate")
        assert _state(probe, client) == "inactive"
        assert probe.spin_until(lambda: status_in("inactive"), START_TIMEOUT_S)
        stopped_at = tap.get("sim_time_s")
        received = tap.received
        assert float(tap.get("torque_sent_nm")) == 0.0 and tap.get("drive_enabled") == "False"
        assert probe.spin_until(lambda: tap.received >= received + 3, START_TIMEOUT_S)
        assert tap.get("sim_time_s") == stopped_at

        # unconfigured: the rig is dropped; a later configure would build a new one.
        assert _change(probe, client, "cleanup")
        assert _state(probe, client) == "unconfigured"
        assert probe.spin_until(lambda: status_in("unconfigured"), START_TIMEOUT_S)
        answer = _result(probe, estop.call_async(Trigger.Request()), "estop")
        assert not answer.success

        # shutdown (from any state): finalized, and the process ends with exit code 0.
        assert _change(probe, client, "shutdown")
        assert proc.wait(START_TIMEOUT_S) == 0, proc.output[-2000:]
    finally:
        probe.close()
        proc.stop()


def test_a_node_started_by_hand_still_configures_and_activates_itself():
    """autostart (default true): the estimator started without a manager is active at once."""
    proc = NodeProcess(["estimator_node"])
    probe = RosProbe("autostart_client")
    try:
        client = PlainLifecycleClient(probe.node, "/estimator_node")
        assert probe.wait_ready("estimator_node", proc.pid), proc.output
        assert probe.spin_until(client.services_ready, START_TIMEOUT_S)
        assert _state(probe, client) == "active"
    finally:
        probe.close()
        proc.stop()


def test_a_failed_configure_is_refused_with_the_reason_and_the_node_stays_unconfigured(tmp_path):
    missing = tmp_path / "no_such_link.yaml"
    proc = NodeProcess(["estimator_node", "--ros-args", "-p", "autostart:=false",
                        "-p", f"link_parameters_file:={missing}"])
    probe = RosProbe("failing_client")
    try:
        client = PlainLifecycleClient(probe.node, "/estimator_node")
        assert probe.spin_until(client.services_ready, START_TIMEOUT_S), proc.output
        assert not _change(probe, client, "configure")
        assert _state(probe, client) == "unconfigured" and proc.poll() is None
        assert proc.wait_for_output("lifecycle configure failed", START_TIMEOUT_S)
        assert proc.wait_for_output(str(missing)), proc.output
    finally:
        probe.close()
        proc.stop()


# ---------------------------------------------------------------- the hardware bridge
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "system"))


def test_hw_bridge_lifecycle_judged_on_what_the_device_received(tmp_path):
    """Against the UDP device emulator: unconfigured, the device hears nothing; configured, it
    gets only zero torque with the drive disabled (the bridge measures the strain bias) although
    commands arrive; active, the commanded torque with the drive enabled; after the deactivate
    answered, only zero torque with the drive disabled again."""
    from test_hw_support import (BridgeTestNode, commands, start_bridge, start_emulator, stop,
                                 wait_for)


    log = tmp_path / "emulator.jsonl"
    emu, port = start_emulator(log)
    bridge = start_bridge(port, tmp_path / "bridge.out", autostart="false",
                          watchdog_timeout=5.0, **{"diagnostic_updater.period": 0.1})
    node = BridgeTestNode("hw_lifecycle_client")
    running = threading.Event()
    running.set()

    def keep_commanding():        # the test's controller: the same torque, 50 Hz
        while running.is_set():
            node.publish(TORQUE)
            time.sleep(0.02)
    commander = threading.Thread(target=keep_commanding, daemon=True)
    commander.start()
    client = PlainLifecycleClient(node.node, "/hw_bridge_node")
    output = lambda: (tmp_path / "bridge.out").read_text()   # noqa: E731

    def change(transition):
        future = client.change_async(transition)
        wait_for(future.done, START_TIMEOUT_S, f"the answer to {transition}")
        return future.result().success

    def within(done, seconds):       # the node spins on its own thread
        try:
            return bool(wait_for(done, seconds, "an answer"))
        except AssertionError:
            return False

    def state():
        response = ask_until_answered(client.state_async, within)
        assert response is not None, f"no answer to get_state; the bridge said: {output()[-2000:]}"
        return response.current_state.label

    try:
        wait_for(client.services_ready, START_TIMEOUT_S, "the bridge's lifecycle services")
        assert state() == "unconfigured"
        assert commands(log) == [], "the device got commands before the driver was opened"

        assert change("configure") and state() == "inactive"
        wait_for(lambda: node.tap.get("calibrated") == "True", START_TIMEOUT_S,
                 "the strain bias measured while inactive")
        sent = commands(log)
        assert sent and all(c["torque"] == 0.0 and not c["enabled"] for c in sent), sent[-3:]
        assert node.joint_states == [], "the bridge published while inactive"

        assert change("activate") and state() == "active"
        wait_for(lambda: any(c["enabled"] and c["torque"] == TORQUE for c in commands(log)),
                 START_TIMEOUT_S, f"the device applying {TORQUE} N m, drive enabled")

        assert change("deactivate")
        answered = time.monotonic()
        assert state() == "inactive"
        # The device keeps being told (every period: it is read while inactive). It logs a
        # command when it takes it, so commands the bridge sent before its zero may be logged
        # after the answer on a loaded machine: judged by order, from the first disabled one
        # the device took after the answer on, every command is zero with the drive disabled.
        def disabled_after():
            after = [c for c in commands(log) if c["t"] >= answered]
            first_off = next((i for i, c in enumerate(after) if not c["enabled"]), len(after))
            return after[first_off:]
        wait_for(lambda: len(disabled_after()) >= 20, START_TIMEOUT_S,
                 "commands after the deactivate")
        assert all(c["torque"] == 0.0 and not c["enabled"] for c in disabled_after())

        assert change("cleanup") and state() == "unconfigured"
        assert "cleaned up: driver closed" in output()
        last = commands(log)[-1]
        assert last["torque"] == 0.0 and not last["enabled"]
    finally:
        running.clear()
        commander.join(2.0)
        node.close()
        stop(bridge)
        stop(emu)
