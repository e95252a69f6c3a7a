"""A ``reference_trajectory`` point in the future takes effect at its time (issue 30).

Lock-step (sim + estimator + lq_node on sim time, real processes): the probe gives the start
set-point, then a trajectory stamped 0.2 s with one point 0.3 s after it. The controller must
keep the start set-point until the sample stamped 0.5 s and switch there; before the fix the
point acted at once (a schedule's first point held from the moment it came). Judged on the
controller's own record of when its set-point changed (``reference_changes``: sample stamp,
set-point), so nothing depends on timing. Cost: about 10 s at load 10 (four node starts and
700 lock-step samples).
"""
from __future__ import annotations

import pytest

from support.ros_process import (START_TIMEOUT_S, NodeProcess, RosProbe, parse_reference_changes,
                         spare_domain_id)

pytestmark = pytest.mark.ros

PERIOD = 1e-3             # s: the nodes' default control_period
Q_START, Q_LATER = 0.0, 0.05      # rad
STAMP, OFFSET = 0.2, 0.3          # s: the trajectory's header.stamp and its point's time_from_start


def test_a_future_trajectory_point_takes_effect_at_its_time_in_lockstep():
    from flexlink_ros import diagnostics_keys as keys
    from flexlink_ros import qos, reference_msg
    from flexlink_common import topics
    from flexlink_ros.diagnostics_tap import DiagnosticsTap
    from rclpy.duration import Duration
    from trajectory_msgs.msg import JointTrajectory

    sim_time = ["-p", "use_sim_time:=true"]
    # A domain of its own: nothing else's set-points or statuses can reach this loop.
    domain = spare_domain_id()
    env = {"ROS_DOMAIN_ID": str(domain)}
    with RosProbe("reference_timing_probe", domain_id=domain) as probe:
        controller = DiagnosticsTap(probe.node, keys.LqNode.NAME)
        trajectory = probe.node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY,
                                                 qos.REFERENCE_TRAJECTORY)
        procs = [NodeProcess(["estimator_node", "--ros-args", *sim_time], env=env),
                 NodeProcess(["lq_node", "--ros-args", *sim_time,
                              "-p", "diagnostic_updater.period:=0.1"], env=env)]
        try:
            assert probe.wait_for_subscribers(trajectory, timeout=START_TIMEOUT_S), \
                procs[1].output
            # The start set-point first, and wait until the controller holds it (its status
            # leaves "waiting for a reference"), so the two messages cannot swap.
            trajectory.publish(reference_msg.constant_message(Q_START))
            assert probe.spin_until(lambda: controller.message == "running", START_TIMEOUT_S), \
                (controller, procs[1].output)
            trajectory.publish(reference_msg.schedule_message(STAMP, [(OFFSET, Q_LATER)]))
            # Delivered before the plant exists (acknowledged by the controller's reader, whose
            # executor is idle until the first estimate, seconds later: the sim must start).
            assert trajectory.wait_for_all_acked(Duration(seconds=START_TIMEOUT_S))
            procs.append(NodeProcess(["sim_node", "--ros-args", "-p", "lockstep:=true",
                                      "-p", "max_duration:=0.7"], env=env))
            assert procs[-1].wait(START_TIMEOUT_S * 4) == 0, procs[-1].output

            def changes():
                return parse_reference_changes(controller.get("reference_changes") or "")
            assert probe.spin_until(lambda: len(changes()) >= 2, START_TIMEOUT_S), \
                (controller.get("reference_changes"), procs[1].output)
        finally:
            for p in procs:
                p.stop()
    (t0, q0), (t1, q1) = changes()[:2]
    assert (t0, q0) == (0.0, Q_START)
    assert q1 == Q_LATER
    # The first sample at or after 0.5 s (sample stamps are k * PERIOD; the lookup takes a
    # point within 1 ns of a stamp as due).
    assert abs(t1 - (STAMP + OFFSET)) < PERIOD / 2, changes()
