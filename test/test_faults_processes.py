"""Fault injection with real node processes over the real middleware (ROS_DOMAIN_ID isolated by
conftest.py).

- Closed loop in real-time mode (sim_node, estimator_node, mpc_node; the reference from the test):
  SIGKILL the controller -> the sim applies zero torque within its watchdog time (measured on
  the sim's own sample stamps in ``joint_states``); restart the controller -> it resumes
  without a torque jump beyond its rate limit; SIGKILL the estimator -> zero torque again.
- The recorder killed with SIGTERM / SIGINT (bag complete) and with SIGKILL (what is left on
  disk, exactly: sqlite3 rows up to the last commit; mcap: see the test).
- A torque_command storm at 10x the loop rate: the sim keeps its loop, counts every command,
  and its queues are bounded by the QoS depth.
Timeouts bound how long a failing test hangs; the only time measured is the watchdog reaction,
on the plant's own stamps, with a generous margin for a loaded machine.
"""
from __future__ import annotations

import signal
import sqlite3
import time

import numpy as np
import pytest

from ros_process import NodeProcess, RosProbe

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 60.0
WATCHDOG_S = 0.2
# The watchdog is checked on every 1 ms tick of the sim; on two loaded cores a tick can be late
# by tens of ms, so the zero-torque reaction is allowed WATCHDOG_S + 0.5 s (it measured
# 0.20-0.25 s). The rate bound of mpc_test1 is 0.5 N m per sample.
REACTION_MARGIN_S = 0.5
RATE_LIMIT_NM = 0.5
Q_REF = 0.05      # rad; holding torque ~0.43 N m: a visible, steady command


def _stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


class _Efforts:
    """(sample stamp, applied torque) of every joint_states sample the probe receives."""

    def __init__(self, probe):
        from sensor_msgs.msg import JointState

        from flexlink_ros import qos, topics
        self.samples: list[tuple[float, float]] = []
        probe.node.create_subscription(
            JointState, topics.JOINT_STATES,
            lambda m: self.samples.append((_stamp(m), m.effort[0])), qos.SAMPLES)

    def since(self, index: int) -> np.ndarray:
        return np.asarray(self.samples[index:]).reshape(-1, 2)


def _commanded_for(efforts: _Efforts, seconds: float):
    """True when the last ``seconds`` of samples all carry a non-zero torque (controller on)."""
    s = efforts.since(0)
    if s.shape[0] < 10:
        return False
    recent = s[s[:, 0] >= s[-1, 0] - seconds]
    return s[-1, 0] - s[0, 0] > seconds and np.all(recent[:, 1] != 0.0)


def _zero_reaction(efforts: _Efforts, kill_index: int) -> float:
    """Sim time [s] from the last sample before the kill to the first zero-torque one."""
    s = efforts.since(kill_index - 1)
    zero = np.flatnonzero(s[:, 1] == 0.0)
    assert zero.size, "torque never went to zero"
    return float(s[zero[0], 0] - s[0, 0])


@pytest.mark.timeout(300)
def test_killed_controller_and_estimator_zero_the_torque_and_restart_resumes_smoothly():
    from std_msgs.msg import Float64

    from flexlink_ros import qos, topics

    sim = NodeProcess(["sim_node", "--ros-args", "-p", f"watchdog_timeout:={WATCHDOG_S}"])
    estimator = NodeProcess(["estimator_node"])
    controller = NodeProcess(["mpc_node"])
    procs = [sim, estimator, controller]
    try:
        with RosProbe("fault_probe") as probe:
            efforts = _Efforts(probe)
            reference = probe.node.create_publisher(Float64, topics.REFERENCE, qos.REFERENCE)
            reference.publish(Float64(data=Q_REF))       # transient-local: late joiners get it
            assert probe.spin_until(lambda: _commanded_for(efforts, 1.0), START_TIMEOUT_S), \
                controller.output[-2000:]

            # 1. SIGKILL the controller: no on_shutdown, no last message. The sim must cut.
            kill_index = len(efforts.samples)
            controller.proc.send_signal(signal.SIGKILL)
            assert probe.spin_until(lambda: efforts.samples[-1][1] == 0.0, START_TIMEOUT_S)
            reaction_controller = _zero_reaction(efforts, kill_index)
            probe.spin_for(0.5)
            after = efforts.since(len(efforts.samples) - 200)
            assert np.all(after[:, 1] == 0.0), "torque came back with nobody commanding"

            # 2. Restart it while the rest runs: it resumes, no jump beyond the rate limit.
            restart_index = len(efforts.samples)
            controller = NodeProcess(["mpc_node"])
            procs.append(controller)
            assert probe.spin_until(lambda: _commanded_for(efforts, 1.0), START_TIMEOUT_S), \
                controller.output[-2000:]
            resumed = efforts.since(restart_index)[:, 1]
            jumps = np.abs(np.diff(resumed))
            k = int(np.argmax(jumps))
            print("around the largest jump:", resumed[max(k - 3, 0):k + 4],
                  "controller log:", controller.output[-1500:])
            assert jumps.max() <= RATE_LIMIT_NM + 1e-9, (
                f"torque jump {jumps.max():.3f} N m after the restart (rate limit "
                f"{RATE_LIMIT_NM} N m/sample)")
            assert "ready" in controller.output

            # 3. SIGKILL the estimator: the controller gets no estimates, sends nothing.
            kill_index = len(efforts.samples)
            estimator.proc.send_signal(signal.SIGKILL)
            assert probe.spin_until(lambda: efforts.samples[-1][1] == 0.0, START_TIMEOUT_S)
            reaction_estimator = _zero_reaction(efforts, kill_index)

            print(f"watchdog reaction: controller killed {reaction_controller * 1e3:.0f} ms, "
                  f"estimator killed {reaction_estimator * 1e3:.0f} ms "
                  f"(watchdog_timeout {WATCHDOG_S * 1e3:.0f} ms); max torque step after "
                  f"restart {jumps.max():.3f} N m")
            for reaction in (reaction_controller, reaction_estimator):
                assert reaction <= WATCHDOG_S + REACTION_MARGIN_S, reaction
            assert sim.proc.poll() is None and controller.proc.poll() is None, sim.output
    finally:
        for proc in procs:
            if proc.proc.poll() is None:
                proc.stop()
    assert sim.proc.returncode == 0, sim.output     # the plant itself never failed


# ----------------------------------------------------------------------------- recorder
N = 200


def _publish_strain(probe, n):
    from std_msgs.msg import Float64

    from flexlink_ros import qos, topics
    pub = probe.node.create_publisher(Float64, topics.STRAIN, qos.SAMPLES)
    assert probe.wait_for_subscribers(pub)
    for i in range(n):
        pub.publish(Float64(data=float(i)))
    return pub


def _recorded(probe, n, timeout=START_TIMEOUT_S):
    """Wait until the recorder's diagnostics say it wrote ``n`` strain messages."""
    from diagnostic_msgs.msg import DiagnosticArray

    from flexlink_ros import qos, topics
    seen = {}

    def on_diag(msg):
        for status in msg.status:
            if status.name.endswith("recorder_node"):
                seen.update({kv.key: kv.value for kv in status.values})
    probe.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.DIAGNOSTICS)
    return probe.spin_until(lambda: int(seen.get("count./strain", "0")) >= n, timeout)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("storage,stop_signal", [("sqlite3", signal.SIGTERM),
                                                 ("mcap", signal.SIGINT)])
def test_recorder_stopped_by_signal_leaves_a_complete_bag(tmp_path, storage, stop_signal):
    """The pairs test_recorder.py does not cover (it has sqlite3/SIGINT and mcap/SIGTERM)."""
    from rosbags.rosbag2 import Reader
    bag = tmp_path / "bag"
    with NodeProcess(["recorder_node", str(bag), "--storage", storage]) as rec:
        assert rec.wait_for_output("recording"), rec.output
        with RosProbe("rec_probe") as probe:
            _publish_strain(probe, N)
            assert _recorded(probe, N), rec.output
        rec.send_signal(stop_signal)
        assert rec.wait() == 0, rec.output
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        values = [int(np.frombuffer(raw[4:12], "<f8")[0]) for c, _, raw in reader.messages()
                  if c.topic == "/strain"]
    assert counts["/strain"] == N and values == list(range(N))


@pytest.mark.timeout(300)
@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_recorder_sigkill_what_is_recoverable(tmp_path, storage):
    """SIGKILL cannot be handled: no metadata.yaml is written (rosbags cannot open the bag).
    sqlite3: every message up to the last commit (commit_period 0.2 s here) is in the .db3.
    mcap: rosbags' writer keeps messages in an in-memory chunk and writes chunks only when full
    or on close; a short run leaves only the file header, so nothing is recoverable."""
    from rosbags.rosbag2 import Reader
    bag = tmp_path / "bag"
    with NodeProcess(["recorder_node", str(bag), "--storage", storage, "--ros-args",
                      "-p", "commit_period:=0.2"]) as rec:
        assert rec.wait_for_output("recording"), rec.output
        with RosProbe("kill_probe") as probe:
            _publish_strain(probe, N)
            assert _recorded(probe, N), rec.output
            probe.spin_for(1.0)                     # > 2 commit periods after the last write
        rec.proc.send_signal(signal.SIGKILL)
        assert rec.wait() == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(Exception):
        Reader(bag).open()                          # not a readable rosbag2 without metadata
    if storage == "sqlite3":
        (db,) = bag.glob("*.db3")
        with sqlite3.connect(db) as conn:
            (n,) = conn.execute(
                "SELECT COUNT(*) FROM messages JOIN topics ON messages.topic_id = topics.id "
                "WHERE topics.name = '/strain'").fetchone()
        assert n == N, "every message written before the last commit must be in the .db3"
    else:
        from mcap.reader import make_reader
        (path,) = bag.glob("*.mcap")
        with path.open("rb") as stream:
            recovered = []
            try:
                for _schema, channel, message in make_reader(stream).iter_messages():
                    recovered.append(channel.topic)
            except Exception:                       # truncated file: read what is there
                pass
        # Documented: nothing is recoverable from a short mcap recording killed with SIGKILL.
        assert recovered.count("/strain") == 0, "update docs/reliability.md: mcap kept data"


# ----------------------------------------------------------------------------- storm
@pytest.mark.timeout(300)
def test_command_storm_is_counted_and_the_loop_keeps_running():
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import HistoryPolicy
    from std_msgs.msg import Float64

    from flexlink_ros import qos, topics

    # Every queue on the command path is bounded: KEEP_LAST with a finite depth.
    for profile in (qos.COMMAND, qos.SAMPLES, qos.ESTIMATE, qos.DIAGNOSTICS):
        assert profile.history == HistoryPolicy.KEEP_LAST and 0 < profile.depth <= 1000

    with NodeProcess(["sim_node", "--ros-args", "-p", "watchdog_timeout:=1.0"]) as sim, \
            RosProbe("storm_probe") as probe:
        efforts = _Efforts(probe)
        seen = {}

        def on_diag(msg):
            for status in msg.status:
                if status.name.endswith("sim_node"):
                    seen.update({kv.key: kv.value for kv in status.values})
        probe.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag,
                                       qos.DIAGNOSTICS)
        command = probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        assert probe.spin_until(lambda: efforts.samples, START_TIMEOUT_S), sim.output
        assert probe.wait_for_subscribers(command)
        # 10 kHz for 1 s (10x the 1 kHz loop): 10 commands per millisecond, paced.
        sent, t0 = 0, time.monotonic()
        while sent < 10_000:
            for _ in range(10):
                command.publish(Float64(data=0.25))
                sent += 1
            while time.monotonic() < t0 + sent / 10_000:
                probe.executor.spin_once(timeout_sec=0)
        n_before = len(efforts.samples)
        probe.spin_for(1.0)
        assert len(efforts.samples) > n_before + 100, "the sim loop stalled after the storm"
        # The sim counts every command it takes; under a storm the DDS KEEP_LAST history
        # (depth 1000) may drop the oldest unacknowledged ones: bounded memory, newest kept.
        assert probe.spin_until(lambda: int(seen.get("commands", "0")) > 0, 30.0), seen
        probe.spin_for(1.5)                          # one more diagnostics period
        counted = int(seen["commands"])
        assert 0 < counted <= sent, (counted, sent)
        assert efforts.samples[-1][1] == 0.25
        assert sim.proc.poll() is None, sim.output
        print(f"storm: {sent} commands sent in {time.monotonic() - t0:.2f} s, {counted} taken "
              "by the sim")
