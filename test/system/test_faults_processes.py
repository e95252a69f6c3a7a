"""Fault injection with real node processes over the real middleware (ROS_DOMAIN_ID isolated by
conftest.py).

- Closed loop in real-time mode at a 5 ms period (PERIOD_S; sim_node, estimator_node, mpc_node;
  the reference from the test):
  SIGKILL the controller -> the sim applies zero torque within its watchdog time (measured on
  the sim's own sample stamps in ``joint_states``); restart the controller -> it resumes
  without a torque jump beyond its rate limit; SIGKILL the estimator -> zero torque again.
- Restart the estimator while sim and controller (lq_node) run -> it resynchronises
  (within 3 encoder counts from 1 s of sample time on) and the controller resumes within the
  rate limit. A subscriber that joins while a publisher runs may be handed up to the
  publisher's 1000-sample transient-local history although it subscribes VOLATILE (seen in 3 of
  4 estimator starts next to a running sim: the first sample was 1.2-2.4 s old); the estimator
  now skips such samples at start (``EstimatorNode.START_MAX_AGE_S``).
- The recorder killed with SIGTERM / SIGINT (bag complete) and with SIGKILL (what is left on
  disk, exactly: sqlite3 rows up to the last commit; mcap: see the test).
- A diverging simulation (10 N m held): the sim's last diagnostics status, ERROR, is in the bag.
- A torque_command storm at 10 kHz, into the sim and into the hardware bridge (UDP
  emulator): the loop keeps running, only valid commands are applied, everything is counted,
  and the queues are bounded by the QoS depth.
Timeouts bound how long a failing test hangs; what is timed (the watchdog reaction, the
backlog after a storm) is measured on the plant's own stamps or the device's log, with margins
for a loaded machine stated where they are used.
"""
from __future__ import annotations

import copy
import math
import os
import signal
import re
import sqlite3
import time

import numpy as np
import pytest

from flexlink_ros import diagnostics_keys as keys
from flexlink_ros.diagnostics_tap import DiagnosticsTap
from support.ros_process import (REALTIME_LOOP_ENV, NodeProcess, RosProbe, bag_diagnostics,
                         spare_domain_id)
from support.ros_process import throttled as _throttled

# pytest.mark.realtime: SCHED_FIFO loops (docs/testing.md rule 5), never beside another real-time
# test under xdist (test/conftest.py)
pytestmark = [pytest.mark.ros, pytest.mark.realtime]

START_TIMEOUT_S = 60.0
WATCHDOG_S = 0.2
# The watchdog is checked on every tick of the sim; on two loaded cores a tick can be late
# by tens of ms, so the zero-torque reaction is allowed WATCHDOG_S + 0.5 s (it measured
# 0.20-0.25 s). The rate bound of mpc_test1 is 0.5 N m per sample.
REACTION_MARGIN_S = 0.5
# Measured: the zero-torque reaction is the watchdog time only when the loop keeps up. On a
# loaded machine the reliable KEEP_LAST 1000 queues still hold samples, estimates and commands
# when a node dies; they are processed after the kill (about 1 ms each) and feed the watchdog
# with stale commands. Worst case: 3 hops (sim -> estimator -> controller -> sim) x 1000 x 1 ms.
STALE_BACKLOG_S = 3 * 1000 * 1e-3
RATE_LIMIT_NM = 0.5
# The real-time loops whose *fault behaviour* is judged here (kill, restart, stall) run at 5 ms,
# not the default 1 ms: these tests are about the watchdog and the restarts, not 1 kHz timing
# (that is bench/). A controller answers an estimate only while it is at most
# ``stale_after_periods`` (3) periods old; on two loaded cores estimates arrived 3-7 ms after
# their sample (measured under load; docs/testing.md rule 5), so at 1 kHz the controllers rightly answered
# none of them and nothing could be judged. At 5 ms the bound is 15 ms, and each node needs a
# fifth of the CPU. The estimator and the controllers are designed for the period they are
# given (discretised model, Riccati gains, the MPC's horizons in samples).
PERIOD_S = 5e-3
PERIOD = ["-p", f"control_period:={PERIOD_S}"]
Q_REF = 0.05      # rad; holding torque ~0.43 N m: a visible, steady command
# The longest a test here listens to the plant (its waits are bounded by START_TIMEOUT_S each).
PROBE_HISTORY_S = 4 * START_TIMEOUT_S


def _stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


class _Efforts:
    """(sample stamp, applied torque) of every joint_states sample the probe receives."""

    def __init__(self, probe, positions: bool = False):
        from sensor_msgs.msg import JointState

        from flexlink_ros import qos
        from flexlink_common import topics
        self.samples: list[tuple[float, float]] = []
        self.positions: dict[float, float] = {}     # stamp (rounded to 1 ns) -> encoder angle

        def on_sample(msg):
            stamp = _stamp(msg)
            self.samples.append((stamp, msg.effort[0]))
            if positions:
                self.positions[round(stamp, 9)] = msg.position[0]
        # One subscription per topic, and little work in it. Its reader history holds a whole
        # test (PROBE_HISTORY_S of 1 kHz samples): on a loaded machine the probe's executor
        # falls seconds behind the plant, and with the contract's depth (1000, one second) a
        # full KEEP_LAST history drops the oldest samples, which broke the runs of consecutive
        # samples the rate checks judge. Fast DDS takes them in on its own thread meanwhile.
        profile = copy.copy(qos.SAMPLES)
        profile.depth = int(PROBE_HISTORY_S / 1e-3)
        probe.node.create_subscription(JointState, topics.JOINT_STATES, on_sample, profile)

    def since(self, index: int) -> np.ndarray:
        return np.asarray(self.samples[index:]).reshape(-1, 2)


def _commanded_for(efforts: _Efforts, seconds: float):
    """True when the last ``seconds`` of samples all carry a non-zero torque (controller on)."""
    s = efforts.since(0)
    if s.shape[0] < 10:
        return False
    recent = s[s[:, 0] >= s[-1, 0] - seconds]
    return s[-1, 0] - s[0, 0] > seconds and np.all(recent[:, 1] != 0.0)


def _zero_reaction(efforts: _Efforts, kill_time: float) -> float:
    """Seconds from the kill to the stamp from which the torque stays zero. In real-time mode
    the sim stamps samples with its ROS clock = the system clock, the clock of ``kill_time``
    (``time.time()``), so the probe's own reception lag does not enter the measurement."""
    s = efforts.since(0)
    s = s[s[:, 0] >= kill_time]
    nonzero = np.flatnonzero(s[:, 1] != 0.0)
    start = 0 if nonzero.size == 0 else nonzero[-1] + 1
    assert start < s.shape[0], "torque never went to zero"
    return float(s[start, 0] - kill_time)


def _rate_steps(efforts: _Efforts, index: int, period_s: float = PERIOD_S):
    """Changes of the applied torque between consecutive samples from ``index`` on, except drops
    to exactly zero (the watchdog removes torque at once, by design). Only pairs less than 1.5
    periods apart are judged: the probe may miss a sample on a loaded machine, and two steps
    seen as one would look like a jump (the sim ticks on a grid of periods, so a missed sample
    shows as a gap of two periods)."""
    s = efforts.since(index)
    consecutive = np.diff(s[:, 0]) < 1.5 * period_s
    to_nonzero = s[1:, 1] != 0.0
    return np.abs(np.diff(s[:, 1]))[consecutive & to_nonzero]


def _kill_and_watch(victim: str, domain_id: int) -> None:
    """Run sim + estimator + MPC in ROS domain ``domain_id``, SIGKILL ``victim`` once the
    controller commands, and judge the plant's zero-torque reaction (assertions raise)."""
    from flexlink_ros import qos, reference_msg
    from flexlink_common import topics
    from trajectory_msgs.msg import JointTrajectory

    env = {**REALTIME_LOOP_ENV, "ROS_DOMAIN_ID": str(domain_id)}
    sim = NodeProcess(["sim_node", "--ros-args", *PERIOD, "-p", f"watchdog_timeout:={WATCHDOG_S}"],
                      env=env)
    nodes = {"estimator_node": NodeProcess(["estimator_node", "--ros-args", *PERIOD], env=env),
             "mpc_node": NodeProcess(["mpc_node", "--ros-args", *PERIOD], env=env)}
    procs = [sim, *nodes.values()]
    try:
        with RosProbe(f"fault_probe_{victim}", domain_id=domain_id) as probe:
            efforts = _Efforts(probe)
            reference = probe.node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY,
                                                     qos.REFERENCE_TRAJECTORY)
            reference.publish(reference_msg.constant_message(Q_REF))       # transient-local: late joiners get it
            assert probe.spin_until(_throttled(lambda: _commanded_for(efforts, 1.0)), START_TIMEOUT_S), \
                (victim, nodes["mpc_node"].output[-2000:])
            # SIGKILL: no on_shutdown, no last message. The plant must cut the torque by itself.
            kill_time = time.time()
            nodes[victim].proc.send_signal(signal.SIGKILL)
            # Judged on the sim's stamps (the clock of kill_time), never on what the probe has
            # received by a given moment: its executor can fall seconds behind the plant, and
            # its latest samples may still be the controller's steady torque from before the
            # kill. Listen until the samples reach one second past the latest allowed zero.
            bound = WATCHDOG_S + STALE_BACKLOG_S + REACTION_MARGIN_S
            assert probe.spin_until(lambda: efforts.samples[-1][0] >= kill_time + bound + 1.0,
                                    START_TIMEOUT_S), victim
            reaction = _zero_reaction(efforts, kill_time)
            print(f"watchdog reaction, {victim} killed: {reaction * 1e3:.0f} ms "
                  f"(watchdog_timeout {WATCHDOG_S * 1e3:.0f} ms)")
            # Zero from kill + reaction to the last sample, at least a second: no torque came
            # back. The message lists the torque the sim applied after the watchdog's time.
            after = efforts.since(0)
            after = after[(after[:, 0] >= kill_time + WATCHDOG_S) & (after[:, 1] != 0.0)]
            assert reaction <= bound, (
                f"{victim} killed: the torque stays zero only from {reaction:.3f} s after the "
                f"kill (bound {bound:g} s); non-zero samples from the watchdog's time on "
                f"(s after the kill, N m): {[(round(t - kill_time, 3), q) for t, q in after[:20]]}"
                f"{' ...' if len(after) > 20 else ''} of {len(after)}")
            assert sim.proc.poll() is None, sim.output
    finally:
        for proc in procs:
            if proc.proc.poll() is None:
                proc.stop()
    assert sim.proc.returncode == 0, sim.output     # the plant itself never failed


# The two victims are two independent loops: they run at the same time, each in its own ROS
# domain (the session's and a spare one) so neither sees the other's topics, each judged by its
# own probe in its own thread. Each loop is 3 processes at a 5 ms period (a fifth of a core
# each, see PERIOD_S) under the real-time set-up, so the two together fit on two cores; what is
# judged (the reaction on the plant's own stamps, no torque for a second) does not depend on
# the other loop.
@pytest.mark.timeout(300)
def test_killed_controller_or_estimator_zero_the_torque():
    from concurrent.futures import ThreadPoolExecutor

    domains = {"mpc_node": int(os.environ["ROS_DOMAIN_ID"]), "estimator_node": spare_domain_id()}
    with ThreadPoolExecutor(max_workers=len(domains)) as pool:
        runs = [pool.submit(_kill_and_watch, victim, domain) for victim, domain in domains.items()]
        for run in runs:
            run.result()                            # re-raises a failed assertion of that loop


# A restarted estimator starts from the measured angle, the reported hub velocity and the applied
# torque of its first sample (flexlink_control.kalman.start_state), so it resynchronises while the
# plant runs on. Tolerance from the physics: with zero torque (the watchdog, while no estimator
# runs) the link swings about the hanging position (0.3-0.4 rad/s measured at the restart).
# Recorded 1 kHz runs of this set-up, replayed through KalmanObserver (the node's estimates were
# bit-identical to the replay), were within 8-10 counts of the encoder during the first 0.2 s,
# 3.3 counts at 0.5 s and 0.9 counts from 1 s on with a prior at rest; with the velocity prior,
# at 500 Hz here: at most 2.2 counts in the first second and 0.72 after (4 runs). The encoder
# truncates, so the measurement is itself up to one count below the angle. Hence: within
# CONVERGED_COUNTS from CONVERGENCE_S of sample time after the first estimate the probe got.
COUNT_RAD = 2 * np.pi / 16000
CONVERGENCE_S = 1.0
CONVERGED_COUNTS = 3.0


class _Estimates:
    """(stamp, q_hat, applied_torque) of every estimated_state the probe receives, and every
    torque_command in arrival order. Transient-local, as the recorder: a new estimator's first
    estimates are received even if discovery completes after they went out."""

    def __init__(self, probe):
        from std_msgs.msg import Float64

        from flexlink_ros import qos, state_msg
        from flexlink_common import topics
        self.estimates: list[tuple[float, float, float]] = []
        self.commands: list[float] = []

        def on_estimate(msg):
            self.estimates.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec,
                                   msg.hub_angle, msg.applied_torque))

        probe.node.create_subscription(state_msg.LinkState, topics.ESTIMATED_STATE, on_estimate,
                                       qos.publisher_profile(qos.ESTIMATE))
        probe.node.create_subscription(Float64, topics.TORQUE_COMMAND,
                                       lambda m: self.commands.append(m.data), qos.COMMAND)

    def rows(self, start: int, efforts: _Efforts) -> np.ndarray:
        """(stamp, q_hat, encoder angle of that sample, applied torque) of the estimates received
        from index ``start`` on whose sample the probe also received."""
        rows = [(s, q, efforts.positions[round(s, 9)], a) for s, q, a in self.estimates[start:]
                if round(s, 9) in efforts.positions]
        return np.asarray(rows).reshape(-1, 4)


# The controller is lq_node, at PERIOD_S as the other real-time tests here: at 1 kHz a loaded
# machine made the loop's queue of estimates grow towards its 1000-deep history, the loop's
# delay with it, and the delayed loop oscillated, once until the link spun round (47 rad)
# (docs/reliability.md).


@pytest.mark.timeout(300)
def test_restarted_estimator_resynchronises_and_the_controller_resumes_smoothly():
    from flexlink_ros import qos, reference_msg
    from flexlink_common import topics
    from trajectory_msgs.msg import JointTrajectory

    period = PERIOD
    sim = NodeProcess(["sim_node", "--ros-args", *period, "-p", f"watchdog_timeout:={WATCHDOG_S}",
                       "-p", f"torque_rate_limit:={RATE_LIMIT_NM / PERIOD_S}"],
                      env=REALTIME_LOOP_ENV)
    estimator_cmd = ["estimator_node", "--ros-args", *period, "-p", "strain_zero:=angle",
                     "-p", "strain_zero_angle:=0.0"]      # as flexlink-bringup starts it
    procs = [sim, NodeProcess(estimator_cmd, env=REALTIME_LOOP_ENV),
             NodeProcess(["lq_node", "--ros-args", *period], env=REALTIME_LOOP_ENV)]
    controller = procs[2]
    try:
        with RosProbe("estimator_restart_probe") as probe:
            efforts = _Efforts(probe, positions=True)
            seen = _Estimates(probe)
            reference = probe.node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY,
                                                     qos.REFERENCE_TRAJECTORY)
            reference.publish(reference_msg.constant_message(Q_REF))
            assert probe.spin_until(_throttled(lambda: _commanded_for(efforts, 1.0)),
                                    START_TIMEOUT_S), controller.output[-2000:]
            procs[1].proc.send_signal(signal.SIGKILL)
            assert probe.spin_until(lambda: efforts.samples[-1][1] == 0.0, START_TIMEOUT_S)
            # Let the stale backlog drain (see STALE_BACKLOG_S): from now on, no command at all.
            probe.spin_for(0.5)
            assert efforts.samples[-1][1] == 0.0
            last_command, gap_commands = seen.commands[-1], len(seen.commands)
            restart_index, first_new = len(efforts.samples), len(seen.estimates)
            estimator = NodeProcess(estimator_cmd, env=REALTIME_LOOP_ENV)
            procs.append(estimator)

            def long_enough():
                # the new estimator covered CONVERGENCE_S + 2 s of samples and the controller
                # answered 300 of them (watchdog drops on a loaded machine do not matter here):
                # enough for the > 200 rate steps judged below even if the probe misses some.
                # (It waited for 100 answers once, while that check asked for 200 steps: a run
                # whose estimator was slow to catch up with its backlog failed with 102.)
                # And the probe holds the samples of those estimates: its executor may be
                # behind on joint_states while it is up to date on the estimates (at load ~18,
                # only 143 estimates had their sample at the probe when this was not waited for).
                # The rows judged below are waited for themselves, not a proxy: once, beside a
                # CPU-bound process, 3 s of estimates and 300 commands had come while only 86
                # estimates had their sample at the probe.
                new = seen.estimates[first_new:]
                return (len(new) > 1 and new[-1][0] - new[0][0] >= CONVERGENCE_S + 2.0
                        and len(seen.commands) > gap_commands + 300
                        and efforts.samples[-1][0] >= new[-1][0]
                        and seen.rows(first_new, efforts).shape[0] > 300)
            assert probe.spin_until(_throttled(long_enough), START_TIMEOUT_S), (
                f"{len(seen.estimates) - first_new} estimates from the new estimator, "
                f"{seen.rows(first_new, efforts).shape[0]} of them with their sample at the probe, "
                f"{len(seen.commands) - gap_commands} commands; estimator: "
                f"{estimator.output[-2000:]}; controller: {controller.output[-2000:]}")

            rows = seen.rows(first_new, efforts)
            # (That the first estimate sits at its sample's angle with its velocity and torque,
            # and that old samples are skipped, is checked deterministically in test_nodes.py;
            # here the probe may miss the first estimates if it discovers the new publisher
            # only after more than the 1000 its history keeps went out.)
            first = rows[0]
            error_counts = np.abs(rows[:, 1] - rows[:, 2]) / COUNT_RAD
            settled = rows[:, 0] >= first[0] + CONVERGENCE_S
            q_max = np.abs(rows[:, 2]).max()
            print(f"restarted estimator: |q_hat - encoder| max {error_counts[~settled].max():.2f} "
                  f"counts in the first {CONVERGENCE_S:g} s, {error_counts[settled].max():.2f} "
                  f"counts after ({int(settled.sum())} estimates); |q| up to {q_max:.3f} rad; "
                  f"{'it skipped old samples at start' if 'skipped' in estimator.output else 'no old samples at start'}")
            # The tolerance assumes the link stayed in the rig's range (+-25 deg), which the
            # observer is built for; after the gap the controller kicks it (measured up to
            # 0.35 rad), an overloaded loop may throw it further: then nothing can be judged.
            assert q_max < math.radians(25.0), (
                f"the real-time loop did not keep the link in the rig's range (|q| up to "
                f"{q_max:.2f} rad): the machine is too loaded to judge the resynchronisation")
            assert settled.sum() > 200, settled.sum()
            assert error_counts[settled].max() <= CONVERGED_COUNTS

            # The controller kept running. Its first command after the gap builds on its own
            # last command (it resyncs to the applied torque only after OVERRIDE_PERSISTENCE
            # samples that do not match its commands) or on the applied torque (zero, the
            # watchdog): within one rate step of one of them ...
            resumed = seen.commands[gap_commands:]
            assert resumed, "no command after the restart"
            assert min(abs(resumed[0]), abs(resumed[0] - last_command)) <= RATE_LIMIT_NM + 1e-9, \
                (last_command, resumed[:5])
            # ... and the torque the plant applied never jumps beyond the rate limit.
            steps = _rate_steps(efforts, restart_index, PERIOD_S)
            print(f"largest applied torque step after the estimator restart: {steps.max():.3f} "
                  f"N m over {steps.size} consecutive samples; first commands "
                  f"{np.round(resumed[:3], 3)} (last before the gap {last_command:.3f})")
            assert steps.size > 200
            assert steps.max() <= RATE_LIMIT_NM + 1e-9
            assert controller.proc.poll() is None and sim.proc.poll() is None
    finally:
        for proc in procs:
            if proc.proc.poll() is None:
                proc.stop()
    assert sim.proc.returncode == 0, sim.output


# ----------------------------------------------------------------------------- recorder
# The stalled-controller loop (test_stalled_controller_..., right after the recorder tests) runs in a
# spare ROS domain in a background thread while the recorder tests run: they time nothing (they
# wait on the recorder's counts), it is judged on the plant's own stamps under the real-time
# set-up, and a recorder with a 200-message probe is far lighter than the loops above. Started
# by the first test that asks for it; the stalled test collects its result, before the
# tests that judge a loop's pace under a storm.
@pytest.fixture(scope="module")
def stalled_controller_loop():
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1)
    yield pool.submit(_stall_and_watch, spare_domain_id())
    pool.shutdown(wait=True)        # bounded by the loop's own timeouts


N = 200


def _publish_strain(probe, n):
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics
    pub = probe.node.create_publisher(Float64, topics.STRAIN, qos.publisher_profile(qos.SAMPLES))
    assert probe.wait_for_subscribers(pub)
    for i in range(n):
        pub.publish(Float64(data=float(i)))
    return pub


def _recorded(probe, n, timeout=START_TIMEOUT_S):
    """Wait until the recorder's diagnostics say it wrote ``n`` strain messages."""
    tap = DiagnosticsTap(probe.node, keys.RecorderNode.NAME)
    return probe.spin_until(lambda: tap.count(keys.RecorderNode.count("/strain")) >= n, timeout)


@pytest.mark.timeout(300)
@pytest.mark.usefixtures("stalled_controller_loop")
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
@pytest.mark.usefixtures("stalled_controller_loop")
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


# ----------------------------------------------------------------------------- stalled publisher
STALL_S = 2.0


def _rate_limited_loop(env: dict) -> list:
    """sim (watchdog, and the plant's own rate limit set to the MPC's bound: in real time two
    commands can land in one period, so only the plant can promise a per-period bound),
    estimator and MPC, started with ``env``; returns ``[sim, estimator, controller]``."""
    sim = NodeProcess(["sim_node", "--ros-args", *PERIOD, "-p", f"watchdog_timeout:={WATCHDOG_S}",
                       "-p", f"torque_rate_limit:={RATE_LIMIT_NM / PERIOD_S}"], env=env)
    return [sim, NodeProcess(["estimator_node", "--ros-args", *PERIOD], env=env),
            NodeProcess(["mpc_node", "--ros-args", *PERIOD], env=env)]


def _stall_and_watch(domain_id: int) -> None:
    """The loop of test_stalled_controller_... in ROS domain ``domain_id`` (assertions raise)."""
    from flexlink_ros import qos, reference_msg
    from flexlink_common import topics
    from trajectory_msgs.msg import JointTrajectory

    env = {**REALTIME_LOOP_ENV, "ROS_DOMAIN_ID": str(domain_id)}
    procs = _rate_limited_loop(env)
    sim, controller = procs[0], procs[2]
    stale = []
    try:
        with RosProbe("stall_probe", domain_id=domain_id) as probe:
            efforts = _Efforts(probe)

            def on_status(_level, _message, values):
                if keys.MpcNode.STALE_ESTIMATES in values:
                    stale.append(int(values[keys.MpcNode.STALE_ESTIMATES]))
            DiagnosticsTap(probe.node, keys.MpcNode.NAME, on_status=on_status)
            reference = probe.node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY,
                                                     qos.REFERENCE_TRAJECTORY)
            reference.publish(reference_msg.constant_message(Q_REF))
            assert probe.spin_until(_throttled(lambda: _commanded_for(efforts, 1.0)), START_TIMEOUT_S), \
                controller.output[-2000:]
            stall_time = time.time()
            controller.proc.send_signal(signal.SIGSTOP)
            probe.spin_for(STALL_S)
            controller.proc.send_signal(signal.SIGCONT)
            resumed = time.time()
            resume_index = len(efforts.samples)
            # The probe may be seconds behind the plant (its history holds them): wait until it
            # has taken samples from after the stall, then for a second of commands again.
            assert probe.spin_until(_throttled(
                lambda: efforts.samples[-1][0] >= resumed and _commanded_for(efforts, 1.0)),
                START_TIMEOUT_S), controller.output[-2000:]
            probe.spin_for(1.5)                         # a diagnostics period or more
            assert sim.proc.poll() is None and controller.proc.poll() is None
    finally:
        for proc in procs:
            if proc.proc.poll() is None:
                proc.proc.send_signal(signal.SIGCONT)
                proc.stop()
    s = efforts.since(0)
    during = s[s[:, 0] >= stall_time]
    zero = np.flatnonzero(during[:, 1] == 0.0)
    assert zero.size, "the torque never went to zero while the controller was stopped"
    reaction = float(during[zero[0], 0] - stall_time)
    print(f"stalled controller: zero torque {reaction * 1e3:.0f} ms after SIGSTOP "
          f"(watchdog {WATCHDOG_S * 1e3:.0f} ms); stale estimates observed {max(stale or [0])}")
    # The sim's watchdog, plus one diagnostics-free margin for a loaded machine.
    assert reaction <= WATCHDOG_S + REACTION_MARGIN_S, reaction
    # The backlog was observed, not answered: STALL_S / PERIOD_S estimates queued (at least a
    # third of them: the rest may have been answered before the stop took effect or after the
    # stop's own time was over).
    assert stale and max(stale) >= STALL_S / PERIOD_S / 3, stale[-3:]
    # After the stall the applied torque never jumps beyond the rate bound (drops to zero by
    # the watchdog excepted): no burst of old commands, a restart from the applied torque.
    steps = _rate_steps(efforts, resume_index)
    assert steps.size > 0.5 / PERIOD_S and steps.max() <= RATE_LIMIT_NM + 1e-9, steps.max()


@pytest.mark.timeout(300)
def test_stalled_controller_zeroes_the_torque_and_resumes_without_answering_its_backlog(
        stalled_controller_loop):
    """The controller process stalls (SIGSTOP for STALL_S) mid-run, then continues (SIGCONT): the
    sim zeroes the torque within its watchdog; meanwhile STALL_S / PERIOD_S estimates queue up for the
    stopped controller (bounded by its KEEP_LAST depth); after SIGCONT it observes them without
    answering (counted ``stale_estimates``: each is far more than 3 periods old), so no burst of
    commands computed for samples up to STALL_S old reaches the plant, and then it commands
    again from the torque actually applied (zero), within its rate bound."""
    stalled_controller_loop.result()               # re-raises a failed assertion of the loop


def _restart_controller_and_watch(domain_id: int) -> None:
    """The loop of test_restarted_controller_... in ROS domain ``domain_id`` (assertions raise)."""
    from flexlink_ros import qos, reference_msg
    from flexlink_common import topics
    from trajectory_msgs.msg import JointTrajectory

    # The plant's own rate limit is the MPC's bound (0.5 N m per sample, _rate_limited_loop);
    # the restarted controller itself starts from the applied torque (carried in the estimate).
    env = {**REALTIME_LOOP_ENV, "ROS_DOMAIN_ID": str(domain_id)}
    procs = _rate_limited_loop(env)
    controller = procs[-1]
    try:
        with RosProbe("restart_probe", domain_id=domain_id) as probe:
            efforts = _Efforts(probe)
            reference = probe.node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY,
                                                     qos.REFERENCE_TRAJECTORY)
            reference.publish(reference_msg.constant_message(Q_REF))
            assert probe.spin_until(_throttled(lambda: _commanded_for(efforts, 1.0)),
                                    START_TIMEOUT_S), controller.output[-2000:]
            controller.proc.send_signal(signal.SIGKILL)
            assert probe.spin_until(lambda: efforts.samples[-1][1] == 0.0, START_TIMEOUT_S)
            # Restart it while the rest runs: it must resume with no jump beyond the rate limit.
            restart_index = len(efforts.samples)
            controller = NodeProcess(["mpc_node", "--ros-args", *PERIOD], env=env)
            procs.append(controller)
            assert probe.spin_until(_throttled(lambda: _commanded_for(efforts, 1.0)),
                                    START_TIMEOUT_S), controller.output[-2000:]
            resumed = efforts.since(restart_index)[:, 1]
            # A drop to exactly zero is the plant's watchdog (a late command on a loaded
            # machine), which is deliberately not rate limited; every other change of the
            # applied torque between consecutive samples must stay within the rate limit
            # (_rate_steps: pairs the probe saw back to back; the probe may miss samples).
            jumps = _rate_steps(efforts, restart_index)
            print(f"largest torque step after the restart: {jumps.max():.3f} N m over "
                  f"{jumps.size} consecutive samples; watchdog drops to zero: "
                  f"{int(np.sum((resumed[1:] == 0.0) & (resumed[:-1] != 0.0)))}")
            assert jumps.size > 0.5 / PERIOD_S, jumps.size    # half of the second waited for
            assert jumps.max() <= RATE_LIMIT_NM + 1e-9, (
                f"torque jump {jumps.max():.3f} N m after the restart (rate limit "
                f"{RATE_LIMIT_NM} N m/sample)")
            assert "ready" in controller.output

    finally:
        for proc in procs:
            if proc.proc.poll() is None:
                proc.stop()


# The restarted-controller loop runs in a spare ROS domain in a background thread while the
# divergence test runs (a sim driven into divergence: it times nothing, it waits for the sim to
# stop and reads the bag); the test right after it collects the result, before the storm tests.
@pytest.fixture(scope="module")
def restarted_controller_loop():
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1)
    yield pool.submit(_restart_controller_and_watch, spare_domain_id())
    pool.shutdown(wait=True)        # bounded by the loop's own timeouts


# ----------------------------------------------------------------------------- divergence
@pytest.mark.timeout(300)
@pytest.mark.usefixtures("restarted_controller_loop")
def test_diverging_simulation_reports_error_on_diagnostics_into_the_bag(tmp_path):
    """A real input makes the real simulator diverge: 10 N m (the actuator's limit) held, which
    swings the link round until the elastic displacement passes the rig's 0.5 m plausibility
    limit (test_faults_numerics.py: ~2.3 s of simulated time). The node must stop (exit 1) and
    its last diagnostics status, at ERROR level, must say so and reach the recorder's bag, with
    every sample before it. (The integrator going non-finite and the displacement check are
    both SimulationDiverged; which trips first depends on when the commands start, at
    t = 2.3-2.4 s.)"""
    from rosbags.rosbag2 import Reader
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics
    from flexlink_plant.loop_statistics import ERROR

    bag = tmp_path / "bag"
    rec = NodeProcess(["recorder_node", str(bag)])
    # Watchdog 1 s: the test need not publish at the loop rate to hold the torque. Two
    # joint_states subscribers (the probe and the recorder) before the first sample, as the
    # bring-up does: with the default 1 the probe alone opened the gate, and on a loaded machine
    # the recorder matched after the run (1000 or 259 of ~2300 samples in the bag).
    # Statuses every 0.1 s: more running statuses judged, and the periodic status after the
    # divergence (below) is not left to chance.
    sim = NodeProcess(["sim_node", "--ros-args", "-p", "watchdog_timeout:=1.0",
                       "-p", "start_min_subscribers:=2", "-p", "diagnostic_updater.period:=0.1"])
    try:
        assert rec.wait_for_output("recording", START_TIMEOUT_S), rec.output
        with RosProbe("divergence_probe") as probe:
            efforts = _Efforts(probe)
            live = []
            DiagnosticsTap(probe.node, keys.SimNode.NAME,
                           on_status=lambda level, message, _values: live.append((level, message)))
            command = probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
            assert probe.spin_until(lambda: efforts.samples, START_TIMEOUT_S), sim.output
            # Hold 10 N m until the simulator stops by itself (bounded: 60 s of wall time).
            deadline = time.monotonic() + 60.0
            while sim.proc.poll() is None and time.monotonic() < deadline:
                command.publish(Float64(data=10.0))
                probe.spin_for(0.005)
            assert sim.wait(10.0) == 1, sim.output[-3000:]
            probe.spin_for(0.5)
            assert live and live[-1][0] == ERROR and "diverged" in live[-1][1], live[-3:]
        rec.send_signal(signal.SIGINT)
        assert rec.wait() == 0, rec.output
    finally:
        for proc in (sim, rec):
            if proc.proc.poll() is None:
                proc.stop()
    assert "simulation diverged, stopping" in sim.output
    assert "at t = 2." in live[-1][1]       # it says when (10 N m diverges after ~2.3 s)
    statuses = [(int(s.level), s.message) for s in bag_diagnostics(bag, "sim_node")]
    # The bag has the simulator's running statuses and, last, the ERROR that it diverged. A
    # status says the node's state when it is sent, so the periodic one may go out between the
    # divergence and the final one: from the first ERROR on, every status is that ERROR (it
    # was there twice in a run at load 9-13, and every time with statuses every 10 ms).
    assert len(statuses) >= 2 and statuses[-1][0] == ERROR, statuses[-3:]
    assert "simulation diverged" in statuses[-1][1] and "torque zero" in statuses[-1][1]
    first_error = next(i for i, (level, _) in enumerate(statuses) if level == ERROR)
    assert first_error >= 1 and statuses[first_error:] == [statuses[-1]] * (
        len(statuses) - first_error), statuses[first_error - 1:]
    # ... and the bag is complete: every sample, t = 0, 1 ms, ..., up to the last one before
    # the divergence (the diverged step itself is not published).
    t_stop = float(re.search(r"shutting down at t = (\d+\.\d+) s", sim.output).group(1))
    with Reader(bag) as reader:
        count = {c.topic: c.msgcount for c in reader.connections}["/joint_states"]
    assert count == round(t_stop / 1e-3) + 1, (count, t_stop)
    print(f"final sim status in the bag: {statuses[-1][1]}; {count} samples up to t = {t_stop} s")


# A restarted controller starts from the torque actually applied (carried in the estimate), so
# it resumes within its rate bound; before that fix it jumped 1.5-7.4 N m from 0.
@pytest.mark.timeout(300)
def test_restarted_controller_resumes_without_a_torque_jump(restarted_controller_loop):
    restarted_controller_loop.result()             # re-raises a failed assertion of the loop


# ----------------------------------------------------------------------------- storm
@pytest.mark.timeout(300)
def test_command_storm_is_counted_and_the_loop_keeps_running():
    from rclpy.qos import HistoryPolicy
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics

    # Every queue on the command path is bounded: KEEP_LAST with a finite depth.
    for profile in (qos.COMMAND, qos.SAMPLES, qos.ESTIMATE, qos.DIAGNOSTICS):
        assert profile.history == HistoryPolicy.KEEP_LAST and 0 < profile.depth <= 1000

    # The sim at PERIOD_S, as the loops above: this normal-priority probe must take every
    # sample to judge the applied torque, and beside two CPU-bound processes it fell ever
    # further behind a 1 kHz stream (no sample from after the storm within 60 s).
    with NodeProcess(["sim_node", "--ros-args", *PERIOD, "-p", "watchdog_timeout:=1.0",
                      "-p", "diagnostic_updater.period:=0.1"],     # the count is waited for
                     env=REALTIME_LOOP_ENV) as sim, \
            RosProbe("storm_probe") as probe:
        efforts = _Efforts(probe)
        seen = DiagnosticsTap(probe.node, keys.SimNode.NAME)
        command = probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        assert probe.spin_until(lambda: efforts.samples, START_TIMEOUT_S), sim.output
        assert probe.wait_for_subscribers(command)
        # 10 kHz for 1 s (50x the loop's rate): 10 commands per millisecond, paced.
        storm_index = len(efforts.samples)
        sent, t0 = 0, time.monotonic()
        while sent < 10_000:
            for _ in range(10):
                command.publish(Float64(data=0.25))
                sent += 1
            while time.monotonic() < t0 + sent / 10_000:
                probe.executor.spin_once(timeout_sec=0)
        # The loop kept running: judged on the samples' own stamps (the sim's clock, the system
        # clock in real time), not on their arrival at this normal-priority probe, which a
        # loaded machine starves (57 samples arrived in the second after a storm once). A
        # running loop stamps 0.5 s / PERIOD_S samples in the 0.5 s after the storm, a stalled
        # one none: at least a quarter of them.
        storm_end = time.time()
        assert probe.spin_until(_throttled(lambda: efforts.samples[-1][0] >= storm_end + 0.5),
                                START_TIMEOUT_S), "no sample from after the storm"
        stamps = efforts.since(storm_index)[:, 0]
        after = np.count_nonzero((stamps >= storm_end) & (stamps < storm_end + 0.5))
        assert after > 0.25 * 0.5 / PERIOD_S, \
            f"the sim loop stalled after the storm ({after} samples in 0.5 s)"
        # The sim counts every command it takes; under a storm the DDS KEEP_LAST history
        # (depth 1000) may drop the oldest unacknowledged ones: bounded memory, newest kept.
        assert probe.spin_until(lambda: seen.count(keys.SimNode.COMMANDS) > 0, 30.0), seen
        statuses = seen.received                     # then one more status: it counts them all
        assert probe.spin_until(lambda: seen.received > statuses, START_TIMEOUT_S), seen
        counted = seen.count(keys.SimNode.COMMANDS)
        assert 0 < counted <= sent, (counted, sent)
        applied = efforts.since(storm_index)[:, 1]
        assert np.any(applied == 0.25) and set(np.unique(applied)) <= {0.0, 0.25}
        assert sim.proc.poll() is None, sim.output
        print(f"storm: {sent} commands sent in {time.monotonic() - t0:.2f} s, {counted} taken "
              "by the sim")


# A storm through the hardware bridge and the UDP emulator (test_hw_bridge.py's set-up): 10
# commands per millisecond for 1 s, 6 valid (0.2 N m) and 4 the bridge must refuse (NaN, +Inf,
# and 150 / -1e6 N m, beyond command_reject_limit 100), interleaved so the latest accepted
# command is always 0.2 N m. What reaches the device is read from the emulator's own log.
STORM_PATTERN = (0.2, math.nan, 0.2, 150.0, 0.2, math.inf, 0.2, -1e6, 0.2, 0.2)


@pytest.mark.timeout(300)
def test_hw_bridge_command_storm_keeps_its_loop_and_applies_only_valid_commands(tmp_path,
                                                                              monkeypatch):
    from test_hw_support import (STARTUP_TIMEOUT_S as HW_START_S, BridgeTestNode, commands,
                                 give_realtime_priority, start_bridge, start_emulator, stop,
                                 wait_for)

    log = tmp_path / "emulator.jsonl"
    emu, port = start_emulator(log)
    # The bridge and the device with the real-time set-up, as a real-time loop is run (the
    # bridge inherits the environment; the emulator, a plain program, is given SCHED_FIFO on
    # each of its threads): at normal priority two CPU-bound processes beside them left the
    # loop 232 writes in the 1 s storm, and the writes per second judged below measured the
    # machine's load.
    give_realtime_priority(emu, int(REALTIME_LOOP_ENV["FLEXLINK_RT_PRIORITY"]))
    for name, value in REALTIME_LOOP_ENV.items():
        monkeypatch.setenv(name, value)
    # The bridge's defaults (command_reject_limit 100 N m, torque_limit 10 N m, rate 1 N m per
    # ms) but the watchdog: WATCHDOG_S, as for the sim above, so the bounds are the same.
    # Status every 0.1 s: the counts below are read from a status after the storm, waited for.
    bridge = start_bridge(port, tmp_path / "bridge.out", watchdog_timeout=WATCHDOG_S,
                          **{"diagnostic_updater.period": 0.1})
    for name in REALTIME_LOOP_ENV:
        monkeypatch.delenv(name)
    node = BridgeTestNode("hw_storm_probe")
    try:
        wait_for(lambda: node.joint_states, HW_START_S, "joint_states from the bridge")
        wait_for(lambda: node.pub.get_subscription_count() > 0, HW_START_S, "the bridge")
        wait_for(lambda: node.diag, HW_START_S, "bridge diagnostics")
        published_before = node.diag_value(keys.HwBridgeNode.SAMPLES_PUBLISHED)
        sent = {"valid": 0, "nonfinite": 0, "out_of_range": 0}
        t0 = time.monotonic()
        for k in range(10_000):
            value = STORM_PATTERN[k % len(STORM_PATTERN)]
            node.publish(value)
            sent["valid" if value == 0.2 else "nonfinite" if not math.isfinite(value)
                 else "out_of_range"] += 1
            ahead = t0 + (k + 1) / 10_000 - time.monotonic()
            if ahead > 5e-4:                      # paced at 10 kHz, in bursts of ~0.5 ms
                time.sleep(ahead)
        t_last = time.monotonic()
        # Wait for what is judged below: the device's zero torque after the storm (its bound is
        # asserted below; the wait only bounds a hang), 0.5 s of quiet loop after it, then one
        # more bridge status (its counts include the whole storm).
        def quiet_half_second_logged():
            log_after = [c for c in commands(log) if c["t"] > t_last]
            zero = next((c["t"] for c in log_after if c["torque"] == 0.0), None)
            return zero is not None and log_after[-1]["t"] > zero + 0.5
        wait_for(quiet_half_second_logged, HW_START_S, "zero torque and 0.5 s of quiet loop",
                 poll=0.1)
        statuses = node.tap.received
        wait_for(lambda: node.tap.received > statuses, HW_START_S, "a bridge status after it")
        assert bridge.poll() is None, (tmp_path / "bridge.out").read_text()[-3000:]
        storm_s = t_last - t0
        got = [c for c in commands(log) if t0 <= c["t"] <= t_last]
        before = [c for c in commands(log) if t0 - 0.5 <= c["t"] < t0]
        after = [c for c in commands(log) if c["t"] > t_last]
        counted = {"valid": node.diag_value(keys.HwBridgeNode.SAFETY_COMMANDS_ACCEPTED),
                   "nonfinite": node.diag_value(keys.HwBridgeNode.SAFETY_REJECTED_NONFINITE),
                   "out_of_range": node.diag_value(keys.HwBridgeNode.SAFETY_REJECTED_OUT_OF_RANGE)}
        published = node.diag_value(keys.HwBridgeNode.SAMPLES_PUBLISHED) - published_before
    finally:
        node.close()
        stop(bridge)
        stop(emu)
    torques = [c["torque"] for c in got if c["enabled"]]
    first_zero = next((c["t"] for c in after if c["torque"] == 0.0), None)
    print(f"bridge storm: {sum(sent.values())} commands in {storm_s:.2f} s; the bridge counted "
          f"{counted}; the device got {len(got)} writes in the storm "
          f"({len(got) / storm_s:.0f}/s; {len(before)} in the 0.5 s before it); "
          f"{published:.0f} samples published in the window; "
          f"zero torque {1e3 * (first_zero - t_last):.0f} ms after the last command")
    # Only in-range commands reached the device: every write finite and within [0, 0.2] N m
    # (0 before the drive is enabled / ramps; float32 on the wire: 1e-6), and 0.2 was applied.
    assert torques and all(math.isfinite(t) and -1e-6 <= t <= 0.2 + 1e-6 for t in torques)
    assert max(torques) == pytest.approx(0.2, abs=1e-6)
    # The device was not flooded: the bridge writes once per sample and at most once more per
    # sample when a command arrives, so at most 2 writes per 1 ms period whatever the command
    # rate (10 per period here). The loop kept running through the storm: at least a quarter
    # of its 1 kHz writes (measured 736-1419 writes/s; the executor thread taking the storm
    # competes with the loop thread for the interpreter on 2 loaded cores; a stalled loop
    # writes nothing) ...
    assert 0.25 * storm_s * 1000 <= len(got) <= 2 * storm_s * 1000 + 10, len(got)
    # ... and its pace came back once the storm was over: in the 0.5 s after the torque went
    # to zero at least half the writes of the 0.5 s before the storm (the same loop, same
    # machine; half allows for the load changing between the two windows).
    quiet = [c for c in after if first_zero is not None and first_zero < c["t"] <= first_zero + 0.5]
    assert len(before) > 50 and len(quiet) >= 0.5 * len(before), (len(before), len(quiet))
    # Every kind of command was counted, none more often than it was sent (the DDS KEEP_LAST
    # 1000 history may drop the oldest under a storm: bounded memory, newest kept).
    for kind, n in sent.items():
        assert 0 < counted[kind] <= n, (kind, counted[kind], n)
    # The backlog is bounded: the torque is zero within the watchdog plus the time to drain the
    # queues (at most the subscriber's and the publisher's 1000-deep histories). Measured: the
    # bridge took the commands at 0.36-1.3 ms each during and after the storm, and zero torque
    # came 0.39-2.04 s after the last command with a 50 ms watchdog, 0.72-0.74 s with 200 ms:
    # bounded by the queue depth times that cost, not by the watchdog alone
    # (docs/reliability.md); the bound is the one used for the sim's backlog above.
    assert first_zero is not None
    assert first_zero - t_last <= WATCHDOG_S + STALE_BACKLOG_S + REACTION_MARGIN_S
