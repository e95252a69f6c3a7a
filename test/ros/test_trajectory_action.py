"""FollowJointTrajectory from a plain rclpy ActionClient against a lock-step rig.

One rig (sim_node in lock-step, estimator_node, lq_node) serves the three goals of this module:
the link moves only while a goal gives the controller a set-point (before the first goal the
lock-step loop waits at t = 0), and it moves with the simulated time, so every judgement here
is on the samples' stamps, never on the wall clock. The action code is the controllers' shared
base (``flexlink_ros.controller_node_base``), so mpc_node serves the same action.
"""
from __future__ import annotations

import math
import re

import pytest

from flexlink_sim.sensors import COUNTS_PER_REV
from support.ros_process import START_TIMEOUT_S, NodeProcess, RosProbe, header_stamp

DEG = math.radians(1.0)
ACTION = "/lq_node/follow_joint_trajectory"
#: Bound [s of wall clock] for a goal's result: the lock-step loop runs several times slower
#: than real time on a loaded 2-core machine; a goal spans at most 3 s of simulated time.
RESULT_TIMEOUT_S = 120.0
#: The simulated encoder's resolution [rad] (flexlink_sim.sensors).
ENCODER_RESOLUTION = 2 * math.pi / COUNTS_PER_REV


@pytest.fixture(scope="module")
def rig():
    from sensor_msgs.msg import JointState
    from flexlink_common import topics
    from flexlink_ros import qos, state_msg

    procs = [NodeProcess(["estimator_node", "--ros-args", "-p", "use_sim_time:=true"]),
             NodeProcess(["lq_node", "--ros-args", "-p", "use_sim_time:=true",
                          "-p", "diagnostic_updater.period:=0.1"])]
    probe = RosProbe("trajectory_probe")
    try:
        samples, estimates = [], []
        probe.node.create_subscription(JointState, topics.JOINT_STATES, lambda m: samples.append(
            (header_stamp(m), m.position[0])), qos.publisher_profile(qos.SAMPLES))
        probe.node.create_subscription(state_msg.LinkState, topics.ESTIMATED_STATE,
                                       lambda m: estimates.append((header_stamp(m), m.hub_angle)),
                                       qos.publisher_profile(qos.ESTIMATE))
        assert probe.wait_ready("lq_node", procs[1].proc.pid), procs[1].output
        procs.append(NodeProcess(["sim_node", "--ros-args", "-p", "lockstep:=true",
                                  "-p", "initial_angle:=0.0", "-p", "max_duration:=600.0",
                                  "-p", "start_min_subscribers:=2"]))
        from control_msgs.action import FollowJointTrajectory
        from rclpy.action import ActionClient
        client = ActionClient(probe.node, FollowJointTrajectory, ACTION)
        assert probe.spin_until(lambda: client.server_is_ready() and estimates), \
            "\n".join(p.output for p in procs)
        yield {"probe": probe, "client": client, "samples": samples, "estimates": estimates,
               "procs": procs}
    finally:
        for p in reversed(procs):
            p.stop()
        probe.close()


def _goal(angle: float, duration_s: float, goal_tolerance: float = 0.0,
          goal_time_s: float = 0.0):
    from builtin_interfaces.msg import Duration
    from control_msgs.action import FollowJointTrajectory
    from control_msgs.msg import JointTolerance
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    goal = FollowJointTrajectory.Goal()
    goal.trajectory = JointTrajectory(joint_names=["hub"], points=[JointTrajectoryPoint(
        positions=[angle], time_from_start=Duration(sec=int(duration_s),
                                                    nanosec=int(duration_s % 1 * 1e9)))])
    goal.goal_tolerance = [JointTolerance(name="hub", position=goal_tolerance)]
    goal.goal_time_tolerance = Duration(sec=int(goal_time_s), nanosec=int(goal_time_s % 1 * 1e9))
    return goal


def _send(rig, goal, feedback=None):
    probe, client = rig["probe"], rig["client"]
    sent = client.send_goal_async(goal, feedback_callback=feedback)
    assert probe.spin_until(sent.done, START_TIMEOUT_S), "no answer to the goal"
    return sent.result()


def _result(rig, handle):
    probe = rig["probe"]
    done = handle.get_result_async()
    assert probe.spin_until(done.done, RESULT_TIMEOUT_S), \
        "\n".join(p.output[-2000:] for p in rig["procs"])
    return done.result()


def test_a_goal_beyond_the_position_range_is_refused_with_the_range(rig):
    from action_msgs.msg import GoalStatus
    from control_msgs.action import FollowJointTrajectory

    handle = _send(rig, _goal(40 * DEG, 1.0))
    got = _result(rig, handle)
    assert got.status == GoalStatus.STATUS_ABORTED
    assert got.result.error_code == FollowJointTrajectory.Result.INVALID_GOAL
    assert "outside the position range [-25, 25] deg" in got.result.error_string


def _wait_samples_past(rig, stamp: float) -> float:
    """The measured hub angle of the first sample after ``stamp`` [s of simulated time]."""
    samples = rig["samples"]
    assert rig["probe"].spin_until(lambda: samples and samples[-1][0] > stamp, RESULT_TIMEOUT_S)
    return next(q for t, q in samples if t > stamp)


def test_a_goal_to_10_deg_is_reached_within_its_tolerance(rig):
    from action_msgs.msg import GoalStatus
    from control_msgs.action import FollowJointTrajectory

    feedback = []
    # 0.5 deg: the default (flexlink_control.joint_trajectory_goal says why; the LQ preset was
    # 0.21 deg off 1.5 s after the end, measured); 2 deg/s: the link nearly still, its first
    # mode decayed.
    position_tol, velocity_tol = 0.5 * DEG, 2.0 * DEG
    goal = _goal(10 * DEG, 0.5, goal_tolerance=position_tol, goal_time_s=1.5)
    goal.goal_tolerance[0].velocity = velocity_tol
    handle = _send(rig, goal, lambda f: feedback.append(f.feedback))
    assert handle.accepted
    got = _result(rig, handle)
    assert got.status == GoalStatus.STATUS_SUCCEEDED, got.result.error_string
    assert got.result.error_code == FollowJointTrajectory.Result.SUCCESSFUL
    assert "within the goal tolerance" in got.result.error_string
    # Feedback and result come on two channels with no order between them: a loaded probe can
    # get the result while its last feedback is still mid-move. Judged once the probe
    # holds the feedback up to the stamp the result names (feedback comes every 50 ms of
    # simulated time while the goal runs, so the last one is at most 50 ms before it).
    t_reached = float(re.search(r"within the goal tolerance at t = ([0-9.]+) s",
                                got.result.error_string).group(1))
    assert rig["probe"].spin_until(
        lambda: feedback and header_stamp(feedback[-1]) >= t_reached - 0.05 - 1e-9,
        START_TIMEOUT_S), \
        (header_stamp(feedback[-1]), t_reached)
    first, last = feedback[0], feedback[-1]
    assert first.joint_names == ["hub"] and last.desired.positions[0] == pytest.approx(10 * DEG)
    assert first.error.positions[0] == pytest.approx(
        first.desired.positions[0] - first.actual.positions[0], abs=1e-15)
    # Feedback every 50 ms of simulated time (20 Hz), on the samples' stamps.
    stamps = [header_stamp(f) for f in feedback]
    assert all(b - a >= 0.05 - 1e-9 for a, b in zip(stamps, stamps[1:])) and len(stamps) >= 5
    # The encoder 0.2 s of simulated time after the goal was reached agrees: within the
    # tolerance plus its resolution of the goal, held there by the set-point.
    q = _wait_samples_past(rig, t_reached + 0.2)
    assert abs(q - 10 * DEG) < position_tol + ENCODER_RESOLUTION


def test_a_cancel_mid_move_holds_the_current_angle(rig):
    from action_msgs.msg import GoalStatus
    from flexlink_ros.diagnostics_tap import DiagnosticsTap

    probe, estimates = rig["probe"], rig["estimates"]
    tap = DiagnosticsTap(probe.node, "lq_node")
    feedback = []
    handle = _send(rig, _goal(-10 * DEG, 1.0), lambda f: feedback.append(f.feedback))
    start = estimates[-1][1]
    # Mid-move: 3 deg on the way, of about 20.
    assert probe.spin_until(lambda: feedback and feedback[-1].actual.positions[0] < start - 3 * DEG,
                            RESULT_TIMEOUT_S)
    cancel = handle.cancel_goal_async()
    assert probe.spin_until(cancel.done, START_TIMEOUT_S)
    got = _result(rig, handle)
    assert got.status == GoalStatus.STATUS_CANCELED, got.result.error_string
    # The set-point now is the estimated hub angle of the sample the cancel was taken at (the
    # diagnostics print 6 significant digits, so 5e-6 relative): between the start and the
    # goal, neither of them.
    assert probe.spin_until(lambda: tap.get("trajectory_goals.canceled") == "1")
    hold = float(tap.get("reference_rad"))
    assert start - 3 * DEG > hold > -10 * DEG + 1 * DEG, (start, hold)
    # The estimate the hold was taken from may reach this probe after the status that reports
    # the cancel (two topics, no order between them): wait until the probe holds the sample the
    # result names ("canceled at t = ... s", 4 decimals of a 1 ms grid).
    t_cancel = float(re.search(r"canceled at t = ([0-9.]+) s", got.result.error_string).group(1))
    assert probe.spin_until(lambda: estimates[-1][0] > t_cancel + 0.5e-3, START_TIMEOUT_S)
    at = [q for t, q in estimates if abs(t - t_cancel) < 0.5e-3]
    if at:
        assert abs(at[-1] - hold) <= 5e-6 * abs(hold), (t_cancel, at[-1], hold)
    else:
        # This probe lost that estimate: the lock-step loop does not wait for it, and the
        # estimator's writer keeps only its last SAMPLE_DEPTH estimates for a reader that fell
        # behind (seen beside two CPU-bound processes, load ~17). The hold must then lie between
        # the estimates either side of the gap: mid-move the hub goes one way, and a sample's
        # step is far above 5e-6 relative.
        before = [q for t, q in estimates if t < t_cancel][-1]
        after = next(q for t, q in estimates if t > t_cancel)
        slack = 5e-6 * abs(hold)
        assert min(before, after) - slack <= hold <= max(before, after) + slack, \
            (t_cancel, before, after, hold)
    # One second of simulated time later the link is there.
    q = _wait_samples_past(rig, estimates[-1][0] + 1.0)
    assert abs(q - hold) < 0.5 * DEG + ENCODER_RESOLUTION, (q / DEG, hold / DEG)
