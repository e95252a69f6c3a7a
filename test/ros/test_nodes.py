"""The algorithm nodes (sim, estimator, MPC, LQ) as real processes over the real middleware:
bad parameters and bad messages are rejected with clear messages, counted, never acted on, and
the nodes keep running.

Every node here is started as its console script in its own process; the test talks to it from
an rclpy node in the test process (:class:`support.ros_process.RosProbe`). Timeouts only bound how long
a failing test hangs (start-up takes 1-2 s, more on a loaded machine); nothing is timed.
"""
from __future__ import annotations

import re
import math
import textwrap
import time

import numpy as np
import pytest

from support.ros_process import REALTIME_LOOP_ENV, NodeProcess, RosProbe, header_stamp

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 60.0   # generous: two cores shared with other test sessions
# The nodes whose /diagnostics counters a test waits for publish their status every 0.1 s
# instead of every 1 s: each wait for a count is then a tenth as long. No test here judges
# anything over a status period (the counters are cumulative, the period statistics a sliding
# window of samples), so only the waiting changes.
DIAG_PERIOD = ["-p", "diagnostic_updater.period:=0.1"]


# ----------------------------------------------------------------------------- helpers
def _diagnostics_listener(probe: RosProbe, node_name: str):
    """The latest diagnostics of ``node_name`` (a :class:`DiagnosticsTap`: ``tap[key]``,
    ``tap.get(key)``, ``tap.count(key)``, ``tap.message``)."""
    from flexlink_ros.diagnostics_tap import DiagnosticsTap
    return DiagnosticsTap(probe.node, node_name)


def _count(diag, key: str) -> int:
    return diag.count(key)


def _joint_state(stamp_s: float, name="hub", position=(0.1,), velocity=(0.0,), effort=(0.5,)):
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    msg = JointState()
    ns = int(round(stamp_s * 1e9))
    msg.header.stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
    msg.name = [name] if isinstance(name, str) else list(name)
    msg.position, msg.velocity, msg.effort = list(position), list(velocity), list(effort)
    return msg


def _start_all(commands):
    """Start several node processes at once (their start-ups overlap)."""
    return [NodeProcess(c) for c in commands]


# ----------------------------------------------------------------------------- parameters
def test_bad_parameters_at_startup_exit_with_a_clear_message(tmp_path):
    """Out-of-range values, wrong types and unknown choices, from the command line and from a
    params file: the node does not start (exit code 2, nothing was built, no torque) and says
    which parameter, the value and what is allowed."""
    params_file = tmp_path / "bad.yaml"
    params_file.write_text(textwrap.dedent("""\
        mpc_node:
          ros__parameters:
            control_period: 1      # an integer where a double is required
        """))
    cases = [
        (["sim_node", "--ros-args", "-p", "control_period:=5.0"],
         ["'control_period'", "5.0", "out of range", "[0.0001, 0.1]"]),
        (["sim_node", "--ros-args", "-p", "watchdog_timeout:=-1.0"],
         ["'watchdog_timeout'", "out of range", "[0.001, 10.0]"]),
        (["sim_node", "--ros-args", "-p", "lockstep:=3"],
         ["'lockstep'", "wrong type", "bool"]),
        (["estimator_node", "--ros-args", "-p", "estimator_type:=steady"],
         ["'estimator_type'", "'steady'", "'kalman'", "'ekf'"]),
        (["mpc_node", "--ros-args", "--params-file", str(params_file)],
         ["'control_period'", "wrong type", "double"]),
        (["lq_node", "--ros-args", "-p", "settings_file:=/nonexistent/lq.yaml"],
         ["/nonexistent/lq.yaml"]),
    ]
    procs = _start_all([c for c, _ in cases])
    try:
        for proc, (command, expected) in zip(procs, cases):
            rc = proc.wait(START_TIMEOUT_S)
            out = proc.output
            assert rc == 2, f"{command}: exit code {rc}, expected 2 (configuration error)\n{out}"
            for text in expected:
                assert text in out, f"{command}: {text!r} missing from the message:\n{out}"
    finally:
        for proc in procs:
            if proc.proc.poll() is None:
                proc.stop()


def test_bad_parameters_at_run_time_are_refused_and_the_node_keeps_running():
    """Through rclpy's parameter service client: an out-of-range value, a wrong type and a
    read-only parameter are refused with a reason naming the parameter and the allowed range;
    a good value is taken; the simulator keeps publishing samples throughout."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics

    with NodeProcess(["sim_node"]) as sim, RosProbe("param_probe") as probe:
        samples = []
        probe.node.create_subscription(JointState, topics.JOINT_STATES, samples.append,
                                       qos.SAMPLES)
        # The plant streams only once its loop is connected (a command publisher too).
        probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        assert probe.spin_until(lambda: len(samples) > 10, START_TIMEOUT_S), sim.output
        client = AsyncParameterClient(probe.node, "sim_node")
        assert client.wait_for_services(timeout_sec=START_TIMEOUT_S)

        def set_one(name, value):
            future = client.set_parameters([Parameter(name, value=value)])
            assert probe.spin_until(future.done, START_TIMEOUT_S)
            return future.result().results[0]

        out_of_range = set_one("watchdog_timeout", -1.0)
        assert not out_of_range.successful
        # rclpy's own descriptor check answers first ("Parameter watchdog_timeout out of range
        # Min: 0.001, Max: 10.0, value: -1.0"): it names the parameter, the value and the range.
        for text in ("watchdog_timeout", "0.001", "10.0", "-1.0"):
            assert text in out_of_range.reason, out_of_range.reason

        wrong_type = set_one("watchdog_timeout", "fast")
        assert not wrong_type.successful
        # rclpy's type check runs before any on-set callback and answers "Wrong parameter type,
        # expected 'Type.DOUBLE' got 'Type.STRING'" (the parameter is the one that was set; the
        # message does not repeat its name).
        assert "DOUBLE" in wrong_type.reason and "STRING" in wrong_type.reason, wrong_type.reason

        read_only = set_one("control_period", 2e-3)
        assert not read_only.successful, "control_period is fixed at start-up"
        assert "control_period" in read_only.reason or "read-only" in read_only.reason.lower(), \
            read_only.reason

        good = set_one("watchdog_timeout", 0.2)
        assert good.successful, good.reason
        future = client.get_parameters(["watchdog_timeout", "control_period"])
        assert probe.spin_until(future.done, START_TIMEOUT_S)
        values = [v.double_value for v in future.result().values]
        assert values == [0.2, 1e-3]     # the refused sets changed nothing

        before = len(samples)
        assert probe.spin_until(lambda: len(samples) > before + 10, START_TIMEOUT_S)
        assert sim.proc.poll() is None, "the simulator must keep running\n" + sim.output


# ----------------------------------------------------------------------------- bad messages
def test_sim_lockstep_rejects_bad_commands_and_never_steps_on_them():
    """In lock-step mode every simulated step is caused by exactly one valid command, so a NaN
    or Inf command that were acted on would show up as a new sample. The test plays the
    controller: after sample 0 it sends NaN and Inf (no step may follow; the sample is only
    re-published with its own stamp after ``lockstep_timeout``), then a valid 2 N m command,
    which must produce sample 1 with effort 2 N m. The rejections are seen on diagnostics."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics

    with NodeProcess(["sim_node", "--ros-args", "-p", "lockstep:=true",
                      "-p", "lockstep_timeout:=0.2", *DIAG_PERIOD]) as sim, RosProbe("lockstep_probe") as probe:
        samples = []
        probe.node.create_subscription(JointState, topics.JOINT_STATES, samples.append,
                                       qos.SAMPLES)
        diag = _diagnostics_listener(probe, "sim_node")
        command = probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        assert probe.spin_until(lambda: samples, START_TIMEOUT_S), sim.output

        def stamp(msg):
            return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec

        assert stamp(samples[0]) == 0.0
        # One at a time: the plant keeps only the newest command (qos.COMMAND_LATEST), so a
        # burst would reach it as its last message only.
        for bad in (math.nan, math.inf, -math.inf):
            command.publish(Float64(data=bad))
            probe.spin_for(0.1)
        # Longer than the re-publish timeout (0.2 s): re-publications of sample 0 arrive, no step.
        probe.spin_for(0.7)
        assert all(stamp(m) == 0.0 for m in samples), \
            f"the simulator stepped on a rejected command: stamps {[stamp(m) for m in samples]}"
        assert len(samples) >= 2, "sample 0 should have been re-published after lockstep_timeout"

        command.publish(Float64(data=2.0))
        assert probe.spin_until(lambda: stamp(samples[-1]) > 0.0, START_TIMEOUT_S), sim.output
        assert stamp(samples[-1]) == pytest.approx(1e-3, abs=1e-9)
        assert samples[-1].effort[0] == 2.0       # the valid command, applied as sent
        assert probe.spin_until(lambda: _count(diag, "safety.rejected_nonfinite") == 3
                                and _count(diag, "commands") == 1, START_TIMEOUT_S), diag
        assert _count(diag, "lockstep_republished") >= 1, diag
        assert sim.proc.poll() is None, sim.output


def test_sim_realtime_watchdog_zeroes_torque_and_bad_commands_are_not_applied():
    """Real-time mode: a steady 1.5 N m command is applied; NaN/Inf in between are rejected and
    counted and never show in the applied torque (``effort``); when the commands stop, the
    watchdog zeroes the torque."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics

    # torque_rate_limit high enough that the plant's rate limiter lets each command through
    # in one period: this test is about which torques may ever be applied, not about slew.
    with NodeProcess(["sim_node", "--ros-args", "-p", "watchdog_timeout:=0.3",
                      "-p", "torque_rate_limit:=1000000.0", *DIAG_PERIOD]) as sim, \
            RosProbe("watchdog_probe") as probe:
        efforts = []
        probe.node.create_subscription(JointState, topics.JOINT_STATES,
                                       lambda m: efforts.append(m.effort[0]), qos.SAMPLES)
        diag = _diagnostics_listener(probe, "sim_node")
        command = probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        assert probe.spin_until(lambda: efforts, START_TIMEOUT_S), sim.output
        assert probe.wait_for_subscribers(command)
        # 1.5 N m, a bad value, 1.5 N m, another bad value, 1.5 N m. The plant keeps only the
        # newest command (qos.COMMAND_LATEST): a bad value is followed by nothing until the
        # plant has counted it, or on a loaded machine the next command replaces it unread.
        def hold(seconds):
            for _ in range(int(seconds / 0.01)):
                command.publish(Float64(data=1.5))
                probe.spin_for(0.01)
        n_bad = 0
        for bad in (math.nan, math.inf):
            hold(0.2)
            command.publish(Float64(data=bad))
            n_bad += 1
            assert probe.spin_until(lambda: _count(diag, "safety.rejected_nonfinite") == n_bad,
                                    START_TIMEOUT_S), diag
        hold(0.2)
        assert probe.spin_until(lambda: efforts[-1] == 1.5, 5.0), efforts[-20:]
        applied = np.asarray(efforts)
        assert np.all(np.isfinite(applied))
        assert set(np.unique(applied[applied != 0.0])) <= {1.5, float(applied[0])}, \
            "only the initial holding torque, zero and the valid command may ever be applied"
        n_before_stop = len(efforts)
        # Stop commanding: within the watchdog timeout (0.3 s) the torque must go to zero.
        assert probe.spin_until(lambda: efforts[-1] == 0.0, START_TIMEOUT_S), efforts[-10:]
        assert len(efforts) > n_before_stop
        assert probe.spin_until(lambda: _count(diag, "safety.rejected_nonfinite") == n_bad
                                and diag.get("watchdog_tripped") == "True", START_TIMEOUT_S), diag
        assert sim.proc.poll() is None, sim.output


def test_estimator_rejects_malformed_samples_and_answers_duplicates_without_updating():
    """Wrong joint name, sizes that do not match the names, NaN position: rejected, counted,
    no estimate published. A good sample gives one estimate with its stamp; the same stamp
    again re-sends that estimate unchanged (lock-step re-publication); an older stamp is
    rejected as out of order."""
    from sensor_msgs.msg import JointState

    from flexlink_ros import qos, state_msg
    from flexlink_common import topics

    with NodeProcess(["estimator_node", "--ros-args", *DIAG_PERIOD]) as est, \
            RosProbe("estimator_probe") as probe:
        estimates = []
        probe.node.create_subscription(state_msg.LinkState, topics.ESTIMATED_STATE,
                                       estimates.append, qos.ESTIMATE)
        diag = _diagnostics_listener(probe, "estimator_node")
        samples = probe.node.create_publisher(JointState, topics.JOINT_STATES, qos.SAMPLES)
        assert probe.wait_for_subscribers(samples, timeout=START_TIMEOUT_S), est.output
        assert est.wait_for_output("ready", START_TIMEOUT_S), est.output

        samples.publish(_joint_state(0.001, name="elbow"))
        samples.publish(_joint_state(0.002, position=(0.1, 0.2)))
        samples.publish(_joint_state(0.003, position=(math.nan,)))
        assert probe.spin_until(lambda: _count(diag, "rejected") == 3, START_TIMEOUT_S), diag
        assert _count(diag, "rejected.missing_joint") == 1
        assert _count(diag, "rejected.wrong_size") == 1
        assert _count(diag, "rejected.non_finite") == 1
        assert estimates == [], "a rejected sample must not produce an estimate"

        samples.publish(_joint_state(0.010, position=(0.1,)))
        assert probe.spin_until(lambda: len(estimates) == 1, START_TIMEOUT_S)
        first = state_msg.decode_state(estimates[0])
        assert first.stamp == pytest.approx(0.010, abs=1e-9)
        assert first.names[:13][-1] == "q" and first.values[12] == pytest.approx(0.1, abs=1e-3)

        samples.publish(_joint_state(0.010, position=(0.3,)))   # same stamp: a re-delivery
        assert probe.spin_until(lambda: len(estimates) == 2, START_TIMEOUT_S)
        assert estimates[1] == estimates[0], \
            "a re-delivered sample must not update the observer"
        samples.publish(_joint_state(0.005, position=(0.1,)))   # older: out of order
        assert probe.spin_until(lambda: _count(diag, "rejected.out_of_order") == 1
                                and _count(diag, "duplicate_samples") == 1, START_TIMEOUT_S), diag
        assert len(estimates) == 2
        assert est.proc.poll() is None, est.output
        # Nothing was corrupted by the refused samples: the next, newer one is an update again.
        samples.publish(_joint_state(0.011, position=(0.1,)))
        assert probe.spin_until(lambda: len(estimates) == 3, START_TIMEOUT_S)
        assert state_msg.decode_state(estimates[2]).stamp == pytest.approx(0.011, abs=1e-9)
        assert _count(diag, "rejected") == 4 and est.proc.poll() is None


def test_estimator_starts_from_the_reported_velocity_and_keeps_the_plants_strain_zero():
    """An estimator (re)started while the plant runs: a first sample older than 0.2 s on its
    clock (a publisher's history) is skipped; the first current sample's angle and velocity are
    the prior (start_state), and with strain_zero:=angle (as flexlink-bringup starts it) the
    estimated strain is referred to the plant's start-up configuration, not to that sample.

    Expected values from the model: at rest the first update only corrects a prior that is
    already at the measured angle, so the estimated strain is the equilibrium strain at 0.05 rad
    minus the one at the plant's start (0 rad), 2.7e-6, exact but for round-off (the linear
    strain row is exact in the deflection; offline the difference was 6e-21)."""
    from std_msgs.msg import Float64
    from sensor_msgs.msg import JointState

    from flexlink_model import FlexibleLinkModel, LinkParameters
    from flexlink_ros import qos, state_msg
    from flexlink_common import topics

    model = FlexibleLinkModel(LinkParameters())
    q, velocity = 0.05, 0.3                          # mid-swing, as after a restart
    hold = model.equilibrium(q).torque
    expected = model.strain(model.equilibrium(q).x) - model.strain(model.equilibrium(0.0).x)
    with NodeProcess(["estimator_node", "--ros-args", "-p", "strain_zero:=angle",
                      "-p", "strain_zero_angle:=0.0"]) as est, \
            RosProbe("estimator_zero_probe") as probe:
        estimates, strains = [], []
        probe.node.create_subscription(state_msg.LinkState, topics.ESTIMATED_STATE,
                                       estimates.append, qos.ESTIMATE)
        probe.node.create_subscription(Float64, topics.ESTIMATED_STRAIN,
                                       lambda m: strains.append(m.data), qos.ESTIMATE)
        samples = probe.node.create_publisher(JointState, topics.JOINT_STATES, qos.SAMPLES)
        assert probe.wait_for_subscribers(samples, timeout=START_TIMEOUT_S), est.output
        assert est.wait_for_output("ready", START_TIMEOUT_S), est.output
        probe.spin_for(0.5)                          # let discovery finish on the node's side
        # A sample 1 s old on the node's (wall) clock is history, not the present: skipped.
        samples.publish(_joint_state(time.time() - 1.0, position=(-0.2,), effort=(0.0,)))
        # The present: a sample stamped when it is sent. On a loaded machine it can reach the
        # node more than 0.2 s later, and then it is rightly skipped as well: send the same
        # state, stamped anew, until the node starts (it only skips until then, so which copy
        # it starts from does not matter; the first estimate answers it).
        deadline = time.monotonic() + START_TIMEOUT_S
        while not (estimates and strains) and time.monotonic() < deadline:
            samples.publish(_joint_state(time.time(), position=(q,), velocity=(velocity,),
                                         effort=(hold,)))
            probe.spin_until(lambda: estimates and strains, 1.0)
        assert estimates and strains, est.output
        assert est.wait_for_output("sample(s) older than 0.2 s", 10.0), est.output
        skipped = int(re.search(r"skipped (\d+) sample\(s\) older", est.output).group(1))
        assert skipped >= 1, est.output
        first = state_msg.decode_state(estimates[0])
        names = list(first.names)
        assert first.values[names.index("q")] == pytest.approx(q, abs=1e-12)
        # The velocity is the prior; the correction by an angle that matches it is zero.
        assert first.values[names.index("dq")] == pytest.approx(velocity, abs=1e-12)
        assert first.applied_torque == hold
        assert strains[0] == pytest.approx(expected, abs=1e-12) and expected > 2e-6
        assert first.strain == strains[0]            # the same value in both messages


def _rest_estimate():
    """(model, estimate labels, x at rest at 0.05 rad with a zero torque offset)."""
    from flexlink_model import FlexibleLinkModel, LinkParameters
    from flexlink_ros import state_msg

    model = FlexibleLinkModel(LinkParameters())
    names = state_msg.state_names(model.n_elastic, ("torque_offset",))
    return model, names, np.append(model.equilibrium(0.05).x, 0.0)


def _controller_harness(probe, ctrl, controller):
    """Wire the probe to a controller process: (commands it sent, its diagnostics, estimate
    publisher, reference publisher), once the controller is ready and both are matched."""
    from std_msgs.msg import Float64

    from flexlink_ros import qos, state_msg
    from flexlink_common import topics
    commands = []
    probe.node.create_subscription(Float64, topics.TORQUE_COMMAND,
                                   lambda m: commands.append(m.data), qos.COMMAND)
    diag = _diagnostics_listener(probe, controller)
    estimate = probe.node.create_publisher(state_msg.LinkState, topics.ESTIMATED_STATE,
                                           qos.ESTIMATE)
    reference = probe.node.create_publisher(Float64, topics.REFERENCE, qos.REFERENCE)
    assert probe.wait_for_subscribers(estimate, timeout=START_TIMEOUT_S), ctrl.output
    assert probe.wait_for_subscribers(reference, timeout=START_TIMEOUT_S), ctrl.output
    # Ready means the controller has matched an estimated_state publisher from its side: a
    # volatile reader that has not yet matched the writer drops what the writer sends.
    assert probe.wait_ready(controller, pid=ctrl.proc.pid), ctrl.output
    return commands, diag, estimate, reference


def _set_point_latched(probe, q_ref: float):
    """Set ``q_ref`` on ``reference_trajectory`` (transient-local): unlike the volatile
    ``reference``, it reaches the controller however late its reader matches ours."""
    from trajectory_msgs.msg import JointTrajectory

    from flexlink_ros import qos, reference_msg
    from flexlink_common import topics
    publisher = probe.node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY,
                                            qos.REFERENCE_TRAJECTORY)
    publisher.publish(reference_msg.constant_message(q_ref))
    return publisher


def _publish_judged(probe, diag, estimate, encode, stamp: float, judged) -> float:
    """Publish ``encode(stamp)`` until ``judged()``; returns the stamp that was judged.

    The set-point and the estimate travel on different topics, so the estimate may arrive
    first: it is then counted as ``waiting_for_reference`` (no command, no other count) and
    sent again 1 us later (a stamp must be newer than the last one taken)."""
    for _ in range(20):
        waiting = _count(diag, "waiting_for_reference")
        estimate.publish(encode(stamp))
        assert probe.spin_until(
            lambda: judged() or _count(diag, "waiting_for_reference") > waiting,
            START_TIMEOUT_S), diag
        if judged():
            return stamp
        stamp += 1e-6
    raise AssertionError(f"the set-point never reached the controller: {diag}")


@pytest.mark.parametrize("controller", ["mpc_node", "lq_node"])
def test_controller_rejects_bad_estimates_and_answers_each_sample_once(controller):
    """Wrong-size / wrongly labelled / NaN estimates and a NaN reference are rejected and
    counted and produce no command; a good estimate produces exactly one finite command; the
    same stamp again produces none (at most one command per sample); an older stamp is
    rejected as out of order."""
    from std_msgs.msg import Float64

    from flexlink_ros import state_msg

    model, names, x_rest = _rest_estimate()

    with NodeProcess([controller, "--ros-args", *DIAG_PERIOD]) as ctrl, \
            RosProbe(f"{controller}_probe") as probe:
        commands, diag, estimate, reference = _controller_harness(probe, ctrl, controller)

        # No reference yet: a good estimate gets no command (the node does not invent one).
        estimate.publish(state_msg.encode_state(0.001, x_rest, names))
        assert probe.spin_until(lambda: _count(diag, "waiting_for_reference") == 1,
                                START_TIMEOUT_S), diag
        reference.publish(Float64(data=math.nan))
        wrong_size = state_msg.encode_state(0.002, x_rest, names)
        wrong_size.state = list(wrong_size.state)[:-3]
        wrong_labels = state_msg.encode_state(0.003, x_rest[::-1], names[::-1])
        nan_state = state_msg.encode_state(0.004, x_rest, names)
        nan_state.state = [math.nan if i == 12 else v for i, v in enumerate(nan_state.state)]
        unlabelled = state_msg.LinkState(state=x_rest.tolist())
        for msg in (wrong_size, wrong_labels, nan_state, unlabelled):
            estimate.publish(msg)
        assert probe.spin_until(lambda: _count(diag, "rejected") == 5, START_TIMEOUT_S), diag
        assert _count(diag, "rejected.non_finite") == 2, diag        # NaN reference + NaN state
        assert commands == [], "a rejected message must not produce a command"

        _set_point = _set_point_latched(probe, 0.05)   # kept alive: it holds the latched sample
        answered = _publish_judged(probe, diag, estimate,
                                   lambda t: state_msg.encode_state(t, x_rest, names), 0.010,
                                   lambda: len(commands) == 1)
        # At rest in the equilibrium of the set-point, the answer is about the holding torque.
        assert math.isfinite(commands[0])
        assert commands[0] == pytest.approx(model.equilibrium(0.05).torque, abs=0.5)
        estimate.publish(state_msg.encode_state(answered, x_rest, names))   # same stamp
        estimate.publish(state_msg.encode_state(0.008, x_rest, names))      # older
        assert probe.spin_until(lambda: _count(diag, "duplicate_estimates") == 1
                                and _count(diag, "rejected.out_of_order") == 1,
                                START_TIMEOUT_S), diag
        probe.spin_for(0.3)
        assert len(commands) == 1, f"one command per sample stamp, got {commands}"
        assert ctrl.proc.poll() is None, ctrl.output


@pytest.mark.parametrize("controller", ["mpc_node", "lq_node"])
def test_controller_observes_but_does_not_answer_a_stale_estimate(controller):
    """An estimate that arrives more than ``stale_after_periods`` periods after its sample
    gets no command, counted as ``stale_estimates``: before the first command it is ignored (a
    restarted controller may be handed the estimator's history), afterwards it is observed; the
    next fresh one is answered. Stamps are on the wall clock, as a real-time plant stamps its
    samples.

    No outcome depends on how fast the machine delivers (answer latency 0.21 s seen on two
    loaded cores): the limit is switched at run time (``stale_after_periods`` is a run-time
    parameter). A fresh estimate is judged against 10 s (fresh_limit); a stale one is 100 s old
    (the first), or at least 0.5 s old against the default limit of 3 periods (3 ms): an
    estimate's age only grows on its way."""
    import time

    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from std_msgs.msg import Float64

    from flexlink_ros import state_msg

    _model, names, x_rest = _rest_estimate()
    fresh_limit = 10_000.0                            # periods: 10 s at the default 1 ms

    with NodeProcess([controller, "--ros-args", "-p",
                      f"stale_after_periods:={fresh_limit}", *DIAG_PERIOD]) as ctrl, \
            RosProbe(f"{controller}_stale_probe") as probe:
        commands, diag, estimate, reference = _controller_harness(probe, ctrl, controller)
        client = AsyncParameterClient(probe.node, controller)
        assert client.wait_for_services(timeout_sec=START_TIMEOUT_S)

        def set_limit(periods):
            future = client.set_parameters([Parameter("stale_after_periods", value=periods)])
            assert probe.spin_until(future.done, START_TIMEOUT_S)
            assert future.result().results[0].successful, future.result().results[0].reason

        _set_point = _set_point_latched(probe, 0.05)   # kept alive: it holds the latched sample
        _publish_judged(probe, diag, estimate,                                     # stale, first
                        lambda t: state_msg.encode_state(t, x_rest, names), time.time() - 100.0,
                        lambda: _count(diag, "stale_estimates") == 1)
        first_fresh = time.time()
        estimate.publish(state_msg.encode_state(first_fresh, x_rest, names))
        assert probe.spin_until(lambda: len(commands) == 1, START_TIMEOUT_S), ctrl.output
        # The node measures answer_latency right after it published the command, in the same
        # callback, so the command can reach this probe before the measurement is taken (seen:
        # 2.05 ms measured, command seen after 1.55 ms). An upper bound is a time after that
        # callback ended: the node runs one callback at a time, and the command seen here proves
        # the callback had begun before this parameter request was sent, so its answer comes
        # after the measurement.
        set_limit(3.0)
        latency_bounds = [time.time() - first_fresh]
        # Each stamp must be newer than the last (else it is out of order): this one is 1 ms
        # after the fresh one, sent 0.5 s later, so at least 0.5 s old on arrival.
        probe.spin_for(0.5)
        estimate.publish(state_msg.encode_state(first_fresh + 0.001, x_rest, names))  # now stale
        assert probe.spin_until(lambda: _count(diag, "stale_estimates") == 2, START_TIMEOUT_S), diag
        assert len(commands) == 1, "a stale estimate must not be answered"
        set_limit(fresh_limit)
        last_fresh = time.time()
        estimate.publish(state_msg.encode_state(last_fresh, x_rest, names))          # fresh
        assert probe.spin_until(lambda: len(commands) == 2, START_TIMEOUT_S), ctrl.output
        assert "observed, not answered" in ctrl.output
        # answer_latency (stamp -> command published) covers exactly the answered estimates,
        # and each lies between 0 and a time after it was measured (same machine clock): for
        # the second, when the status that counts it was seen (published after the measurement).
        assert probe.spin_until(lambda: _count(diag, "answer_latency.count") == 2,
                                START_TIMEOUT_S), diag
        latency_bounds.append(time.time() - last_fresh)
        assert 0.0 <= float(diag["answer_latency.max"]) <= max(latency_bounds), diag
        # receive_latency (stamp -> callback) covers every estimate judged by its age, stale
        # or not (4); the first stale one was 100 s old when it was published.
        assert _count(diag, "receive_latency.count") == 4, diag
        assert float(diag["receive_latency.max"]) >= 100.0, diag


def test_realtime_sim_starts_only_when_the_loop_is_connected():
    """Real time: with a joint_states subscriber but no torque_command publisher the simulator
    publishes nothing (its time does not run: the link rests at its initial angle); once a
    command publisher appears, samples flow, starting at the initial angle at rest."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics

    q0 = 0.2
    with NodeProcess(["sim_node", "--ros-args", "-p", f"initial_angle:={q0}"]) as sim, \
            RosProbe("gate_probe") as probe:
        samples = []
        probe.node.create_subscription(JointState, topics.JOINT_STATES, samples.append,
                                       qos.SAMPLES)
        assert sim.wait_for_output("waiting for joint_states subscribers (1/1) and a "
                                   "torque_command publisher (0/1)", START_TIMEOUT_S), sim.output
        probe.spin_for(1.0)   # > start_delay (0.5 s): it would have started by now if it could
        assert samples == [], "published before the loop was connected"
        probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        assert probe.spin_until(lambda: len(samples) > 10, START_TIMEOUT_S), sim.output
        # The first sample is the rest state at the initial angle: time had not run (the
        # encoder quantises to 2 pi / 16000 rad).
        assert abs(samples[0].position[0] - q0) <= 2 * math.pi / 16000
        assert abs(samples[0].velocity[0]) < 1e-9
        assert "publishing the first sample" in sim.output


def _recorded_stamps(bag, topic: str) -> np.ndarray:
    """The header stamps [s] of every message on ``topic`` in the bag, in recording order."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return np.array([header_stamp(store.deserialize_cdr(raw, conn.msgtype))
                         for conn, _t, raw in reader.messages(connections=conns)])


@pytest.mark.realtime
def test_realtime_sim_warns_of_a_missed_deadline_and_restarts_its_schedule(tmp_path):
    """A stalled plant process (SIGSTOP 0.3 s, i.e. 300 periods) misses its deadlines: on
    resuming it says so (a warning at most once a second, with the worst period since the last
    one, so the stall shows even behind smaller misses), restarts its schedule
    instead of running 300 ticks back to back (counted as ``schedule_restarts``, the ticks as
    ``lost_periods``) and goes on publishing at its rate."""
    import signal

    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics

    # What the sim published is judged on a recording made as flexlink-bringup makes one beside
    # a real-time loop: recorder_node at SCHED_FIFO 10 below the loop. A normal-priority reader
    # is not a witness of the sim: a reliable writer keeps only its history (SAMPLE_DEPTH, 1 s at
    # 1 kHz) for a reader that falls behind, so on a loaded machine such a reader can miss
    # seconds of samples the sim did publish (docs/testing.md, rule 5). The probe below only
    # waits on conditions.
    loop_priority = int(REALTIME_LOOP_ENV["FLEXLINK_RT_PRIORITY"])
    bag = tmp_path / "bag"
    # The real-time set-up, as for a real-time loop: the baseline (< 10 % overruns before the
    # stall) is otherwise the machine's load, not the sim's (29 % measured at load ~15).
    with NodeProcess(["recorder_node", str(bag), "--ros-args", "-p",
                      "ready_topics:=joint_states"],
                     env={"FLEXLINK_RT_PRIORITY": str(loop_priority - 10)}) as recorder, \
            NodeProcess(["sim_node", "--ros-args", *DIAG_PERIOD], env=REALTIME_LOOP_ENV) as sim, \
            RosProbe("stall_probe") as probe:
        samples = []
        probe.node.create_subscription(
            JointState, topics.JOINT_STATES,
            lambda m: samples.append(header_stamp(m)), qos.SAMPLES)
        probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        diag = _diagnostics_listener(probe, "sim_node")
        assert probe.wait_ready("recorder_node", recorder.pid), recorder.output
        # A status from the running loop with enough periods for the ratio below to mean
        # something (one from the first few ticks, slow while the process warms up, does not).
        assert probe.spin_until(lambda: len(samples) > 200 and _count(diag, "period.count") >= 100,
                                START_TIMEOUT_S), sim.output
        lost_before = float(diag["lost_periods"])
        restarts_before = _count(diag, "schedule_restarts")   # start-up may have had one
        # period.overruns counts missed ticks (periods over 1.5 T), not jitter: against T
        # itself about half of all periods counted. On this VM a tick over 1.5 ms comes about
        # once a second (docs/performance.md); 10 % leaves room for a loaded machine.
        assert _count(diag, "period.overruns") < 0.1 * _count(diag, "period.count"), diag
        missed_before = _count(diag, "period.overruns")
        sim.send_signal(signal.SIGSTOP)
        time.sleep(0.3)
        sim.send_signal(signal.SIGCONT)
        resumed = time.time()
        pattern = r"missed deadline: \d+ sample period\(s\) over 1\.500 ms since the last report, " \
                  r"worst (\d+\.\d+) ms \(period 1\.000 ms\)"
        assert probe.spin_until(lambda: any(float(v) >= 250.0 for v in re.findall(
            pattern, sim.output)), START_TIMEOUT_S), sim.output[-2000:]
        assert probe.spin_until(lambda: _count(diag, "schedule_restarts") > restarts_before,
                                START_TIMEOUT_S), diag
        # The 300 periods the stall took are counted as lost, not hidden in a lower rate: at
        # least 250 (SIGSTOP/SIGCONT land within a few ms of the 0.3 s sleep; 50 ms leaves
        # room for a loaded machine). Waited for, not read once: on a loaded machine a small
        # stall of its own can restart the schedule first (lost_periods +2.4 in that status,
        # the SIGSTOP's 300 a status later).
        assert probe.spin_until(lambda: float(diag["lost_periods"]) - lost_before >= 250.0,
                                START_TIMEOUT_S), (diag, lost_before)
        lost, status_seen = float(diag["lost_periods"]) - lost_before, time.time()
        assert _count(diag, "period.overruns") > missed_before, diag   # the stall was one
        end = max(status_seen, resumed + 1.0)
        assert probe.spin_until(lambda: samples and samples[-1] >= end, START_TIMEOUT_S), \
            sim.output[-2000:]
        # The recorder holds what the probe saw last, and more: let it close the bag.
        sim.stop()
        # 30 s only bounds a hang (the recorder closes a bag of a few s in well under 1 s).
        assert recorder.stop(timeout=30.0) == 0, recorder.output[-2000:]
    recorded = _recorded_stamps(bag, "/" + topics.JOINT_STATES)
    assert recorded.size and recorded[-1] >= end, (recorded[-3:], end, recorder.output[-2000:])
    # No more lost periods than the recording shows missing up to that status (each gap over
    # 1.5 periods counted as ceil(gap / T) periods, at least one more than it lost): the small
    # stalls around it, which two busy processes beside it made 30 periods, are measured, not
    # allowed for.
    gaps = np.diff(recorded[recorded <= status_seen])
    missing = float(np.sum(np.ceil(gaps[gaps > 1.5e-3] / 1e-3)))
    assert 250.0 <= lost <= missing, (lost, missing, lost_before)
    # No burst of the missed ticks: the second after the stall holds about 1000 samples,
    # not 1300 (the 300 missed ones on top, stamped at once); 1150 leaves room for the
    # sim's own jitter, 500 for its lost periods (it runs with the real-time set-up).
    after = recorded[(recorded >= resumed) & (recorded < resumed + 1.0)]
    assert 500 <= len(after) <= 1150, (len(after), np.sort(np.diff(after))[-10:])
