"""The FollowJointTrajectory rules for the hub (flexlink_control.joint_trajectory_goal), ROS-free.

Reference values are worked out by hand from the rules in the module docstring (straight lines
between the points, tolerances, deadlines), not taken from the code.
"""
from __future__ import annotations

import math
import re

import pytest

from flexlink_control.joint_trajectory_goal import (DEFAULT_GOAL_TIME_TOLERANCE_S,
                                                    SETPOINT_STEP_S, ErrorCode, GoalRefused,
                                                    JointTrajectoryGoal, Tolerance,
                                                    tolerance_from)

LIMIT = math.radians(25.0)
DEG = math.radians(1.0)


def goal(offsets=(1.0,), positions=(10 * DEG,), now=2.0, start=2.0, angle=0.0, **kw):
    return JointTrajectoryGoal(start, offsets, positions, now, angle, LIMIT, **kw)


def test_path_is_straight_lines_from_the_current_angle_and_setpoints_follow_it():
    g = goal(offsets=(1.0, 2.0), positions=(10 * DEG, 4 * DEG), angle=2 * DEG)
    # From 2 deg at t = 2 s to 10 deg at 3 s (8 deg/s), then to 4 deg at 4 s (-6 deg/s).
    for t, q, dq in ((2.0, 2, 8), (2.5, 6, 8), (3.25, 8.5, -6), (4.0, 4, 0), (9.0, 4, 0)):
        angle, velocity = g.desired(t)
        assert angle == pytest.approx(q * DEG, abs=1e-12) and velocity == pytest.approx(dq * DEG)
    times, values = g.setpoints()
    # One every 20 ms over the 2 s, then the goal from the end on.
    assert len(times) == round(2.0 / SETPOINT_STEP_S) + 1 and times[-1] == 4.0
    assert times[1] - times[0] == pytest.approx(SETPOINT_STEP_S)
    assert values[-1] == 4 * DEG and values[25] == pytest.approx((2 + 8 * 0.5) * DEG)


@pytest.mark.parametrize("positions, offsets, code, words", [
    ((30 * DEG,), (1.0,), ErrorCode.INVALID_GOAL, "outside the position range [-25, 25] deg"),
    ((math.nan,), (1.0,), ErrorCode.INVALID_GOAL, "outside the position range"),
    ((1 * DEG, 2 * DEG), (1.0, 1.0), ErrorCode.INVALID_GOAL, "increase"),
    ((), (), ErrorCode.INVALID_GOAL, "no points"),
])
def test_bad_goals_are_refused_with_what_is_allowed(positions, offsets, code, words):
    with pytest.raises(GoalRefused, match=re.escape(words)) as err:
        goal(offsets=offsets, positions=positions)
    assert err.value.code is code


def test_a_trajectory_that_ended_before_the_latest_sample_is_old():
    with pytest.raises(GoalRefused, match="before the latest sample") as err:
        goal(start=0.5, now=2.0, offsets=(1.0,))
    assert err.value.code is ErrorCode.OLD_HEADER_TIMESTAMP


def test_goal_tolerance_success_at_the_first_sample_within_and_failure_after_the_deadline():
    g = goal(goal_tolerance=Tolerance(0.5 * DEG))
    assert g.progress(2.9, 10 * DEG, 0.0).done is None                 # before the end
    assert g.progress(3.0, 9.0 * DEG, 0.0).done is None                # 1 deg off, still time
    assert g.progress(3.1, 9.6 * DEG, 0.0).done is ErrorCode.SUCCESSFUL
    late = g.progress(3.0 + DEFAULT_GOAL_TIME_TOLERANCE_S + 1e-3, 9.0 * DEG, 0.0)
    assert late.done is ErrorCode.GOAL_TOLERANCE_VIOLATED and "position error" in late.message


def test_path_tolerance_is_judged_against_the_path_while_it_runs():
    g = goal(path_tolerance=Tolerance(1 * DEG))
    # At t = 2.5 s the path is at 5 deg: 5.9 deg is inside 1 deg, 6.1 deg outside.
    assert g.progress(2.5, 5.9 * DEG, 10 * DEG).done is None
    out = g.progress(2.5, 6.1 * DEG, 10 * DEG)
    assert out.done is ErrorCode.PATH_TOLERANCE_VIOLATED and "path_tolerance" in out.message


def test_tolerance_entries_zero_is_default_minus_one_is_none_other_joints_refused():
    default = Tolerance(0.1, 0.2)
    assert tolerance_from([("hub", 0.0, 0.5)], default, "t") == Tolerance(0.1, 0.5)
    assert tolerance_from([("hub", -1.0, 0.0)], default, "t") == Tolerance(math.inf, 0.2)
    with pytest.raises(GoalRefused) as err:
        tolerance_from([("elbow", 0.1, 0.0)], default, "goal_tolerance")
    assert err.value.code is ErrorCode.INVALID_JOINTS
    with pytest.raises(GoalRefused, match="not a tolerance"):
        tolerance_from([("hub", -0.5, 0.0)], default, "goal_tolerance")
