"""A FollowJointTrajectory goal for the hub joint, checked and followed (ROS-free).

The rules of ``control_msgs/action/FollowJointTrajectory`` as the controller nodes apply them
(the node, :mod:`flexlink_ros.trajectory_action`, only converts messages):

- The goal names exactly the joint ``hub`` (else ``INVALID_JOINTS``); every point has one finite
  position inside ``[-position_limit, position_limit]``, the times increase (else
  ``INVALID_GOAL``); a trajectory that ended before the latest sample is ``OLD_HEADER_TIMESTAMP``.
  Each refusal says what was wrong and what is allowed.
- The path: from the estimated hub angle when the goal starts, straight lines to each point at
  its time (``header.stamp + time_from_start``; a zero stamp means "at the latest sample").
  The controller is given this path as set-points every :data:`SETPOINT_STEP_S` (the controllers
  track set-points; a step every 20 ms is far above the link's first modes, so the link follows
  the line, not the steps).
- ``path_tolerance`` (position, velocity): while the trajectory runs, the estimated hub angle and
  velocity must stay that close to the path's; else ``PATH_TOLERANCE_VIOLATED``.
- ``goal_tolerance``: from the trajectory's end, the goal succeeds at the first sample within it
  (position, velocity), and fails with ``GOAL_TOLERANCE_VIOLATED`` if none is by
  ``end + goal_time_tolerance``.
- A tolerance of 0 is "unspecified": the defaults below; -1 is "erased": not checked.
"""
from __future__ import annotations

import enum
import math
from typing import NamedTuple, Sequence

import numpy as np

__all__ = ["ErrorCode", "GoalRefused", "Tolerance", "JointTrajectoryGoal", "Progress",
           "SETPOINT_STEP_S", "DEFAULT_GOAL_TOLERANCE", "DEFAULT_GOAL_TIME_TOLERANCE_S"]

JOINT = "hub"

#: Spacing [s] of the set-points the controller is given along the path.
SETPOINT_STEP_S = 0.02
#: Goal tolerance when the goal gives none: 0.5 deg (0.0087 rad, near the 0.01 rad often given
#: to ros2_controllers' trajectory controller; the LQ preset, linearised at 0 deg, is still
#: 0.2 deg off at 10 deg 1.5 s after a move: its integral action takes that last part slowly)
#: and no velocity check.
DEFAULT_GOAL_TOLERANCE_RAD = math.radians(0.5)
#: Time after the trajectory's end to get within the goal tolerance, when the goal gives none:
#: the settling-time target of a step (1 s).
DEFAULT_GOAL_TIME_TOLERANCE_S = 1.0


class ErrorCode(enum.IntEnum):
    """``FollowJointTrajectory.Result.error_code`` values (control_msgs' definition)."""
    SUCCESSFUL = 0
    INVALID_GOAL = -1
    INVALID_JOINTS = -2
    OLD_HEADER_TIMESTAMP = -3
    PATH_TOLERANCE_VIOLATED = -4
    GOAL_TOLERANCE_VIOLATED = -5


class GoalRefused(ValueError):
    """A goal that cannot be followed: ``code`` and a message saying what is allowed."""

    def __init__(self, code: ErrorCode, message: str):
        super().__init__(message)
        self.code = code


class Tolerance(NamedTuple):
    """Position [rad] and velocity [rad/s] bounds; ``math.inf``: not checked."""
    position: float = math.inf
    velocity: float = math.inf

    def violated(self, position_error: float, velocity_error: float) -> str | None:
        """What exceeds the tolerance, or None."""
        if abs(position_error) > self.position:
            return f"position error {position_error:+.4g} rad beyond {self.position:.4g} rad"
        if abs(velocity_error) > self.velocity:
            return f"velocity error {velocity_error:+.4g} rad/s beyond {self.velocity:.4g} rad/s"
        return None


DEFAULT_GOAL_TOLERANCE = Tolerance(DEFAULT_GOAL_TOLERANCE_RAD)


def tolerance_from(entries: Sequence[tuple[str, float, float]], default: Tolerance,
                   what: str) -> Tolerance:
    """``Tolerance`` from ``(joint name, position, velocity)`` entries (JointTolerance):
    0 = the default's value, -1 = not checked, otherwise a positive bound."""
    position, velocity = default
    for name, pos, vel in entries:
        if name != JOINT:
            raise GoalRefused(ErrorCode.INVALID_JOINTS,
                              f"{what} names joint {name!r}; this controller drives only {JOINT!r}")
        values = []
        for value, fallback in ((pos, position), (vel, velocity)):
            if not math.isfinite(value) or (value < 0 and value != -1):
                raise GoalRefused(ErrorCode.INVALID_GOAL,
                                  f"{what}: {value!r} is not a tolerance (a positive bound, "
                                  "0 for the default, -1 for none)")
            values.append(fallback if value == 0 else math.inf if value == -1 else float(value))
        position, velocity = values
    return Tolerance(position, velocity)


class Progress(NamedTuple):
    """What one sample means for the goal."""
    desired_position: float
    desired_velocity: float
    done: ErrorCode | None       # None: still running
    message: str = ""


class JointTrajectoryGoal:
    """A checked goal, followed sample by sample.

    Parameters
    ----------
    start : float
        Time [s] the point times count from (``header.stamp``, or the latest sample's stamp).
    offsets, positions : sequence of float
        Each point's ``time_from_start`` [s] and hub angle [rad].
    now : float
        The latest sample's stamp [s]; ``start_angle`` [rad] the estimated hub angle then.
    position_limit : float
        Largest |hub angle| [rad] a point may ask for.
    path_tolerance, goal_tolerance : Tolerance
    goal_time_tolerance : float
        [s] after the end to get within ``goal_tolerance``.

    Raises
    ------
    GoalRefused
        See the module docstring.
    """

    def __init__(self, start: float, offsets: Sequence[float], positions: Sequence[float],
                 now: float, start_angle: float, position_limit: float,
                 path_tolerance: Tolerance = Tolerance(),
                 goal_tolerance: Tolerance = DEFAULT_GOAL_TOLERANCE,
                 goal_time_tolerance: float = DEFAULT_GOAL_TIME_TOLERANCE_S):
        if not offsets:
            raise GoalRefused(ErrorCode.INVALID_GOAL, "the trajectory has no points")
        offsets = [float(o) for o in offsets]
        if not all(math.isfinite(o) and o >= 0 for o in offsets) or any(
                b <= a for a, b in zip(offsets, offsets[1:])):
            raise GoalRefused(ErrorCode.INVALID_GOAL,
                              f"time_from_start must be >= 0 and increase, got {offsets}")
        for k, q in enumerate(positions):
            if not (math.isfinite(q) and abs(q) <= position_limit):
                raise GoalRefused(ErrorCode.INVALID_GOAL, (
                    f"point {k}: hub angle {math.degrees(q):.4g} deg is outside the position "
                    f"range [{-math.degrees(position_limit):.4g}, "
                    f"{math.degrees(position_limit):.4g}] deg (parameter goal_position_limit)"))
        if not (math.isfinite(goal_time_tolerance) and goal_time_tolerance >= 0):
            raise GoalRefused(ErrorCode.INVALID_GOAL,
                              f"goal_time_tolerance must be >= 0 s, got {goal_time_tolerance!r}")
        self.end = start + offsets[-1]
        if self.end < now:
            raise GoalRefused(ErrorCode.OLD_HEADER_TIMESTAMP, (
                f"the trajectory ended at {self.end:.6f} s, before the latest sample "
                f"({now:.6f} s): stamp 0 starts it at once"))
        # The path starts where the link is now (or at the start time if that is later).
        t0 = max(start, now)
        self._times = np.array([t0] + [start + o for o in offsets if start + o > t0])
        self._angles = np.array([start_angle] + [float(q) for o, q in zip(offsets, positions)
                                                 if start + o > t0])
        if self._times.size == 1:            # every point is due now: go straight to the last
            self._angles[0] = float(positions[-1])
        self.goal = float(positions[-1])
        self.path_tolerance = path_tolerance
        self.goal_tolerance = goal_tolerance
        self.deadline = self.end + goal_time_tolerance

    def setpoints(self) -> tuple[list[float], list[float]]:
        """The set-point schedule for the controller: ``(times, values)``, one every
        :data:`SETPOINT_STEP_S` along the path, then the goal from the end on."""
        t0 = self._times[0]
        n = int(math.floor((self.end - t0) / SETPOINT_STEP_S))
        times = [t0 + k * SETPOINT_STEP_S for k in range(n + 1) if t0 + k * SETPOINT_STEP_S < self.end]
        values = [float(np.interp(t, self._times, self._angles)) for t in times]
        return times + [self.end], values + [self.goal]

    def desired(self, t: float) -> tuple[float, float]:
        """Path angle [rad] and velocity [rad/s] at ``t`` (the last point's angle after it)."""
        if t >= self._times[-1]:
            return self.goal, 0.0
        k = max(int(np.searchsorted(self._times, t, side="right")) - 1, 0)
        dt = self._times[k + 1] - self._times[k]
        slope = (self._angles[k + 1] - self._angles[k]) / dt
        return float(np.interp(t, self._times, self._angles)), float(slope)

    def progress(self, t: float, angle: float, velocity: float) -> Progress:
        """Judge the estimate at sample ``t``: angle [rad], velocity [rad/s]."""
        q_d, dq_d = self.desired(t)
        if t < self.end:
            problem = self.path_tolerance.violated(angle - q_d, velocity - dq_d)
            if problem:
                return Progress(q_d, dq_d, ErrorCode.PATH_TOLERANCE_VIOLATED,
                                f"joint {JOINT!r} at t = {t:.4f} s: {problem} (path_tolerance)")
            return Progress(q_d, dq_d, None)
        problem = self.goal_tolerance.violated(angle - self.goal, velocity)
        if problem is None:
            return Progress(q_d, dq_d, ErrorCode.SUCCESSFUL,
                            f"joint {JOINT!r} within the goal tolerance at t = {t:.4f} s")
        if t > self.deadline:
            return Progress(q_d, dq_d, ErrorCode.GOAL_TOLERANCE_VIOLATED, (
                f"joint {JOINT!r} not within the goal tolerance by {self.deadline:.4f} s "
                f"(end + goal_time_tolerance): {problem}"))
        return Progress(q_d, dq_d, None)
