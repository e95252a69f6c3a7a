"""The set-point in force at a sample's stamp (ROS-free).

Two sources, the newest one given wins:

- a constant set-point (``reference``, std_msgs/Float64): in force from the next sample on;
- a schedule (``reference_trajectory``, trajectory_msgs/JointTrajectory): piecewise-constant
  set-points, each in force from ``start + time_from_start`` on, looked up by the sample's
  stamp. The scenario player publishes its scenario this way, so in lock-step a set-point
  change takes effect at the same sample in every run, whatever order the messages arrive in.
  Before a schedule's first time the set-point in force when it was given holds (the last one
  looked up): a point at ``header.stamp + 1 s`` takes effect 1 s later, not at once. Only a
  schedule given when no set-point was in force has its first set-point in force before its
  time: it is the start set-point (a scenario's first step, at its t = 0), and waiting for it
  would leave the loop without a command (in lock-step: sim time standing at 0).
"""
from __future__ import annotations

import math
from typing import Sequence

__all__ = ["ReferenceSchedule", "LOOKUP_TOLERANCE_S"]

#: A step at time ts is in force for a stamp t when t + tolerance >= ts (float round-off of
#: sample times; the scenario player and the offline experiment use the same 1 ns).
LOOKUP_TOLERANCE_S = 1e-9


class ReferenceSchedule:
    """The latest set-point or schedule given."""

    def __init__(self):
        self._constant: float | None = None
        self._times: list[float] = []
        self._values: list[float] = []
        self._before: float | None = None    # in force before the schedule's first time
        self._index = -1    # the schedule entry the last look-up found (-1: before the first)

    @property
    def empty(self) -> bool:
        return self._constant is None and not self._times

    def set_constant(self, value: float) -> None:
        """A set-point [rad] in force from now on (replaces any schedule)."""
        if not math.isfinite(value):
            raise ValueError(f"set-point must be finite, got {value!r}")
        self._constant = float(value)
        self._times, self._values = [], []
        self._before = None
        self._index = -1

    def set_schedule(self, start: float, offsets: Sequence[float], values: Sequence[float]) -> None:
        """Set-points ``values`` [rad] from ``start + offsets`` [s] on (replaces what was given).

        Raises
        ------
        ValueError
            If the lengths differ, the list is empty, a value is not finite, or the offsets do
            not increase.
        """
        if len(offsets) != len(values) or not offsets:
            raise ValueError(f"schedule: need as many times as values, at least one; got "
                             f"{len(offsets)} times and {len(values)} values")
        if not all(math.isfinite(v) for v in (*offsets, *values, start)):
            raise ValueError("schedule: times and values must be finite")
        if any(b <= a for a, b in zip(offsets, offsets[1:])):
            raise ValueError(f"schedule: times must increase, got {list(offsets)}")
        before = self._in_force()
        self._constant = None
        self._times = [float(start) + float(o) for o in offsets]
        self._values = [float(v) for v in values]
        self._before = before
        self._index = -1

    def _in_force(self) -> float | None:
        """The set-point in force now: the constant, else the schedule's entry the last
        look-up found, else what is in force before its first time."""
        if self._constant is not None:
            return self._constant
        if not self._times:
            return None
        if self._index >= 0:
            return self._values[self._index]
        return self._before if self._before is not None else self._values[0]

    def at(self, stamp: float) -> float | None:
        """The set-point in force at ``stamp`` [s], or None if none was given. Before a
        schedule's first time the set-point in force when the schedule was given holds (its
        first set-point if none was)."""
        if self._constant is not None:
            return self._constant
        if not self._times:
            return None
        # The last entry whose time has come, searched on from the entry the previous look-up
        # found, since the controller asks once per sample, in order.
        reached = stamp + LOOKUP_TOLERANCE_S
        times, i = self._times, self._index
        if i >= 0 and reached < times[i]:
            i = -1                   # earlier than the previous look-up: search from the start
        last = len(times) - 1
        while i < last and reached >= times[i + 1]:
            i += 1
        self._index = i
        if i >= 0:
            return self._values[i]
        return self._before if self._before is not None else self._values[0]
