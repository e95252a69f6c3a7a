"""Checks for incoming messages, and a counter of rejections per reason.

A node calls a check on every message it receives. A check returns the plain values the node
needs, or raises :class:`MessageRejected` with a short machine-friendly ``reason`` (the counter
key) and a human detail. :class:`RejectionCounter` wraps that pattern: it counts, logs a
throttled warning, and returns ``None`` so the caller simply returns without acting::

    sample = self.rejections.accept(validation.hub_joint_state, msg)
    if sample is None:
        return                      # rejected: counted and logged, never acted on

No check ever raises anything but MessageRejected for bad data, so a node keeps running.
"""
from __future__ import annotations

import math
from collections import Counter
from typing import Any, Callable, NamedTuple

import numpy as np

from flexlink_common.throttle import Throttle
from flexlink_common.topics import JOINT_NAME

__all__ = ["MessageRejected", "RejectionCounter", "HubSample", "finite_float",
           "hub_joint_state", "float_array"]


class MessageRejected(ValueError):
    """An incoming message is not acceptable.

    Attributes
    ----------
    reason : str
        Short counter key, e.g. ``"non_finite"``, ``"wrong_size"``, ``"missing_joint"``.
    """

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class HubSample(NamedTuple):
    """The hub joint's values from a JointState message."""

    stamp: float       # header stamp [s]
    position: float    # [rad]
    velocity: float    # [rad/s] (nan if the message has no velocity)
    effort: float      # torque actually applied [N m]


def finite_float(msg) -> float:
    """``std_msgs/Float64`` -> its ``data`` as a finite float."""
    value = float(msg.data)
    if not math.isfinite(value):
        raise MessageRejected("non_finite", f"data = {value!r}, expected a finite number")
    return value


def hub_joint_state(msg, joint_name: str = JOINT_NAME) -> HubSample:
    """``sensor_msgs/JointState`` -> :class:`HubSample` for ``joint_name``.

    Position and effort are required and must be finite (the estimator uses both); velocity is
    optional (nan if absent) but must be finite if present.
    """
    names = list(msg.name)
    if joint_name not in names:
        raise MessageRejected("missing_joint",
                              f"joint names {names!r} do not contain {joint_name!r}")
    i = names.index(joint_name)
    if len(msg.position) != len(names) or len(msg.effort) != len(names):
        raise MessageRejected(
            "wrong_size", f"{len(names)} joint names but {len(msg.position)} positions and "
            f"{len(msg.effort)} efforts (both must match the names)")
    if len(msg.velocity) not in (0, len(names)):
        raise MessageRejected("wrong_size", f"{len(names)} joint names but "
                              f"{len(msg.velocity)} velocities (must be 0 or match)")
    position, effort = float(msg.position[i]), float(msg.effort[i])
    velocity = float(msg.velocity[i]) if len(msg.velocity) else math.nan
    if not (math.isfinite(position) and math.isfinite(effort)):
        raise MessageRejected("non_finite", f"{joint_name}: position = {position!r}, "
                              f"effort = {effort!r}, both must be finite")
    if len(msg.velocity) and not math.isfinite(velocity):
        raise MessageRejected("non_finite", f"{joint_name}: velocity = {velocity!r} is not finite")
    stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
    return HubSample(stamp, position, velocity, effort)


def float_array(msg, expected_size: int) -> np.ndarray:
    """``std_msgs/Float64MultiArray`` -> ``(expected_size,)`` finite float array."""
    data = np.asarray(msg.data, dtype=float)
    if data.shape != (expected_size,):
        raise MessageRejected("wrong_size",
                              f"{data.size} values, expected {expected_size}")
    if not np.all(np.isfinite(data)):
        bad = np.flatnonzero(~np.isfinite(data)).tolist()
        raise MessageRejected("non_finite", f"entries {bad[:5]} are not finite")
    return data


class RejectionCounter:
    """Counts rejected messages per reason and logs a throttled warning.

    Parameters
    ----------
    logger : rclpy logger, optional
        ``node.get_logger()``; warnings are throttled to one per ``throttle_s`` seconds.
    throttle_s : float
    """

    def __init__(self, logger=None, throttle_s: float = 1.0):
        self.counts: Counter[str] = Counter()
        self._logger = logger
        self._throttle_s = throttle_s
        self._throttle = Throttle()

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def reject(self, what: str, error: MessageRejected) -> None:
        """Count ``error`` and warn (throttled)."""
        self.counts[error.reason] += 1
        if self._logger is not None and self._throttle.ready("rejected", self._throttle_s):
            self._logger.warning(
                f"rejected {what} message ({error}); total rejected {self.total}")

    def accept(self, check: Callable[..., Any], msg, *args, what: str | None = None):
        """Run ``check(msg, *args)``; return its value, or ``None`` if it rejected the message."""
        try:
            return check(msg, *args)
        except MessageRejected as error:
            self.reject(what or getattr(check, "__name__", "a"), error)
            return None

    def as_key_values(self) -> dict[str, str]:
        """For diagnostics: ``{"rejected": total, "rejected.<reason>": n, ...}``."""
        out = {"rejected": str(self.total)}
        out.update({f"rejected.{k}": str(v) for k, v in sorted(self.counts.items())})
        return out
