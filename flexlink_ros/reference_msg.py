"""Set-points as ``trajectory_msgs/JointTrajectory`` on ``reference_trajectory``.

A schedule of piecewise-constant hub-angle set-points: joint ``hub``, one position per point,
each in force from ``header.stamp + time_from_start`` on (looked up by the sample stamp, see
:mod:`flexlink_control.reference_schedule`). Published TRANSIENT_LOCAL, so a controller that
starts late still gets it. A one-point trajectory stamped 0 is a constant set-point for every
sample: the latched way to give a set-point from a tool or a test.
"""
from __future__ import annotations

import math
from typing import Sequence

from builtin_interfaces.msg import Duration, Time
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flexlink_common.topics import JOINT_NAME
from flexlink_common.validation import MessageRejected

__all__ = ["schedule_message", "constant_message", "decode_schedule"]


def _split_ns(seconds: float) -> tuple[int, int]:
    ns = int(round(seconds * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def schedule_message(start_s: float, steps: Sequence[tuple[float, float]]) -> JointTrajectory:
    """The message for set-points ``steps`` = [(offset [s], q_ref [rad]), ...] from ``start_s``
    [s] (node clock: sim time in lock-step) on.

    Raises
    ------
    ValueError
        For no steps, negative or decreasing offsets, or a value that is not finite.
    """
    if not steps:
        raise ValueError("schedule_message: at least one (offset, q_ref) step is needed")
    offsets = [float(t) for t, _ in steps]
    if offsets[0] < 0 or any(b <= a for a, b in zip(offsets, offsets[1:])):
        raise ValueError(f"schedule_message: offsets must be >= 0 and increase, got {offsets}")
    if not all(math.isfinite(v) for v in (start_s, *offsets, *(q for _, q in steps))):
        raise ValueError("schedule_message: start, offsets and set-points must be finite")
    msg = JointTrajectory()
    sec, nanosec = _split_ns(max(start_s, 0.0))
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.joint_names = [JOINT_NAME]
    for offset, q in steps:
        sec, nanosec = _split_ns(offset)
        msg.points.append(JointTrajectoryPoint(positions=[float(q)],
                                               time_from_start=Duration(sec=sec, nanosec=nanosec)))
    return msg


def constant_message(q_ref: float) -> JointTrajectory:
    """A set-point ``q_ref`` [rad] in force for every sample."""
    return schedule_message(0.0, [(0.0, q_ref)])


def decode_schedule(msg: JointTrajectory) -> tuple[float, list[float], list[float]]:
    """``(start [s], offsets [s], set-points [rad])`` of a message.

    Raises
    ------
    MessageRejected
        If the joint is not ``hub``, the message has no points, or a point has not exactly one
        position.
    """
    if list(msg.joint_names) != [JOINT_NAME]:
        raise MessageRejected(
            "wrong_joint", f"joint_names {list(msg.joint_names)}, expected ['{JOINT_NAME}']")
    if not msg.points:
        raise MessageRejected("empty", "no points")
    offsets, values = [], []
    for i, point in enumerate(msg.points):
        if len(point.positions) != 1:
            raise MessageRejected(
                "bad_point", f"points[{i}] has {len(point.positions)} positions, expected 1")
        offsets.append(point.time_from_start.sec + point.time_from_start.nanosec * 1e-9)
        values.append(float(point.positions[0]))
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, offsets, values
