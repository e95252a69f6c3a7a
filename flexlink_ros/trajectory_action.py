"""``control_msgs/action/FollowJointTrajectory`` on a controller node (``~/follow_joint_trajectory``).

Thin: the goal's rules are :class:`flexlink_control.joint_trajectory_goal.JointTrajectoryGoal`;
this module converts the messages, hands the path to the controller's set-point schedule and
judges each estimate the controller answers (:meth:`TrajectoryAction.on_estimate`), so in
lock-step a goal moves with the simulated time, sample by sample.

- A goal is accepted, then checked: a refused one ends at once, aborted, with the error code
  and a message in the result (``error_string``), and the goal in force (if any) goes on.
- A new valid goal replaces the one in force (aborted, "replaced by a newer goal"); so does a
  message on ``reference`` or ``reference_trajectory``.
- Feedback every :data:`FEEDBACK_PERIOD_S` of sample time: desired, actual, error (position,
  velocity) of ``hub``.
- Cancel: the set-point becomes the estimated hub angle at the next sample (the link holds
  where it is), the goal ends canceled. A path-tolerance or goal-tolerance violation holds the
  angle the same way, as ros2_controllers' trajectory controller does.
"""
from __future__ import annotations

import math

from control_msgs.action import FollowJointTrajectory
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.task import Future
from trajectory_msgs.msg import JointTrajectoryPoint

from flexlink_common import topics
from flexlink_common.stamps import split_stamp_seconds, stamp_seconds
from flexlink_control.joint_trajectory_goal import (DEFAULT_GOAL_TIME_TOLERANCE_S,
                                                    DEFAULT_GOAL_TOLERANCE, ErrorCode, GoalRefused,
                                                    JointTrajectoryGoal, Tolerance, tolerance_from)

__all__ = ["TrajectoryAction", "ACTION_NAME", "FEEDBACK_PERIOD_S"]

ACTION_NAME = "~/follow_joint_trajectory"
#: Feedback spacing [s of sample time]: 20 Hz, ros2_controllers' default action_monitor_rate.
FEEDBACK_PERIOD_S = 0.05

Result = FollowJointTrajectory.Result


def _point(position: float, velocity: float) -> JointTrajectoryPoint:
    return JointTrajectoryPoint(positions=[position], velocities=[velocity])


class _Active:
    def __init__(self, handle, goal: JointTrajectoryGoal, done: Future):
        self.handle, self.goal, self.done = handle, goal, done
        self.next_feedback = -math.inf


class TrajectoryAction:
    """The action server of one controller node.

    Parameters
    ----------
    node : rclpy.node.Node
    reference : flexlink_control.reference_schedule.ReferenceSchedule
        The controller's set-points (the goal's path goes in; a hold is a constant).
    position_limit : callable
        ``() -> float``, the largest |hub angle| [rad] a goal may ask for (a parameter).
    """

    def __init__(self, node, reference, position_limit):
        self._node = node
        self._reference = reference
        self._position_limit = position_limit
        self._active: _Active | None = None
        self._latest: tuple[float, float, float] | None = None   # stamp, angle, velocity
        self.goals = {"accepted": 0, "refused": 0, "succeeded": 0, "aborted": 0, "canceled": 0}
        self._server = ActionServer(
            node, FollowJointTrajectory, ACTION_NAME, execute_callback=self._execute,
            goal_callback=lambda _request: GoalResponse.ACCEPT,
            cancel_callback=lambda _handle: CancelResponse.ACCEPT)

    # ------------------------------------------------------------------ goals
    def _checked(self, request) -> JointTrajectoryGoal:
        trajectory = request.trajectory
        if list(trajectory.joint_names) != [topics.JOINT_NAME] or (
                request.multi_dof_trajectory.joint_names):
            raise GoalRefused(ErrorCode.INVALID_JOINTS, (
                f"the goal names joints {list(trajectory.joint_names)} and multi-DOF joints "
                f"{list(request.multi_dof_trajectory.joint_names)}; this controller drives "
                f"only [{topics.JOINT_NAME!r}]"))
        if request.component_path_tolerance or request.component_goal_tolerance:
            raise GoalRefused(ErrorCode.INVALID_GOAL, "component tolerances are for multi-DOF "
                              f"joints; {topics.JOINT_NAME!r} is revolute")
        if self._latest is None:
            raise GoalRefused(ErrorCode.INVALID_GOAL,
                              "no estimate yet: the loop is not running, nothing to start from")
        for k, point in enumerate(trajectory.points):
            if len(point.positions) != 1:
                raise GoalRefused(ErrorCode.INVALID_GOAL,
                                  f"point {k} has {len(point.positions)} positions, need 1")
        now, angle, _ = self._latest
        stamp = trajectory.header.stamp
        start = now if (stamp.sec, stamp.nanosec) == (0, 0) else stamp_seconds(stamp.sec,
                                                                                 stamp.nanosec)

        def entries(tolerances):
            return [(t.name, t.position, t.velocity) for t in tolerances]

        wait = request.goal_time_tolerance
        wait_s = wait.sec + 1e-9 * wait.nanosec
        return JointTrajectoryGoal(
            start, [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                    for p in trajectory.points],
            [p.positions[0] for p in trajectory.points], now, angle, self._position_limit(),
            path_tolerance=tolerance_from(entries(request.path_tolerance), Tolerance(),
                                          "path_tolerance"),
            goal_tolerance=tolerance_from(entries(request.goal_tolerance),
                                          DEFAULT_GOAL_TOLERANCE, "goal_tolerance"),
            goal_time_tolerance=wait_s if wait_s > 0 else DEFAULT_GOAL_TIME_TOLERANCE_S)

    async def _execute(self, handle):
        try:
            goal = self._checked(handle.request)
        except GoalRefused as refused:
            self.goals["refused"] += 1
            self._node.get_logger().warning(f"FollowJointTrajectory goal refused "
                                            f"({refused.code.name}): {refused}")
            handle.abort()
            return Result(error_code=int(refused.code), error_string=str(refused))
        self.preempt("replaced by a newer goal")
        times, values = goal.setpoints()
        self._reference.set_schedule(0.0, times, values)
        self.goals["accepted"] += 1
        self._active = _Active(handle, goal, Future())
        self._node.get_logger().info(
            f"FollowJointTrajectory goal: {math.degrees(goal.goal):.4g} deg by t = "
            f"{goal.end:.4f} s")
        return await self._active.done

    def _finish(self, code: ErrorCode, message: str, how: str) -> None:
        active, self._active = self._active, None
        getattr(active.handle, {"succeeded": "succeed", "aborted": "abort",
                                "canceled": "canceled"}[how])()
        self.goals[how] += 1
        self._node.get_logger().info(f"FollowJointTrajectory goal {how}: {message}")
        active.done.set_result(Result(error_code=int(code), error_string=message))

    def _hold(self) -> None:
        """Set-point = the latest estimated hub angle: the link stays where it is."""
        self._reference.set_constant(self._latest[1])

    def preempt(self, why: str) -> None:
        """End the goal in force (if any), aborted: something else sets the set-point now."""
        if self._active is not None:
            self._finish(ErrorCode.INVALID_GOAL, why, "aborted")

    # ------------------------------------------------------------------ samples
    def on_estimate(self, stamp: float, angle: float, velocity: float) -> None:
        """The estimate of sample ``stamp`` [s]: hub angle [rad], velocity [rad/s]."""
        self._latest = (stamp, angle, velocity)
        active = self._active
        if active is None:
            return
        if active.handle.is_cancel_requested:
            self._hold()
            self._finish(ErrorCode.SUCCESSFUL, f"canceled at t = {stamp:.4f} s: holding "
                         f"{math.degrees(angle):.4g} deg", "canceled")
            return
        progress = active.goal.progress(stamp, angle, velocity)
        if stamp >= active.next_feedback:
            active.next_feedback = stamp + FEEDBACK_PERIOD_S
            feedback = FollowJointTrajectory.Feedback(
                joint_names=[topics.JOINT_NAME],
                desired=_point(progress.desired_position, progress.desired_velocity),
                actual=_point(angle, velocity),
                error=_point(progress.desired_position - angle,
                             progress.desired_velocity - velocity))
            sec, nanosec = split_stamp_seconds(stamp)
            feedback.header.stamp.sec, feedback.header.stamp.nanosec = sec, nanosec
            active.handle.publish_feedback(feedback)
        if progress.done is ErrorCode.SUCCESSFUL:
            self._finish(progress.done, progress.message, "succeeded")
        elif progress.done is not None:
            self._hold()
            self._finish(progress.done, progress.message, "aborted")

    def destroy(self) -> None:
        self._server.destroy()
