"""No stale command after a stall: the rule that ages a command by when it was *published*.

A ``std_msgs/Float64`` has no stamp, so a plant that ages a command by its arrival takes a message
that waited in a queue while the loop was stopped (a SIGSTOP, a swap storm, a debugger) for a fresh
one, and applies a dead controller's last torque. The middleware does stamp every message with its
source time (rclpy hands it to a two-argument subscription callback as
``MessageInfo['source_timestamp']``, ns of the publisher's system clock), so the rule is:

    After the loop was held off longer than ``stall_timeout`` (the watchdog timeout), every
    command published before the loop resumed is discarded, whatever the executor's queue holds.
    The torque stays zero until a command published after the resume arrives.

While the loop is held off (no tick for longer than the timeout) nothing is admitted, so a command
taken from the queue before the loop thread runs again is discarded too; the resume instant is
the loop's first tick after the gap.

Two clocks: the gap is measured on the steady clock (a wall-clock step is not a stall); the
resume instant is taken on the wall clock, the clock of the source stamps. The commander must
therefore share the plant's wall clock: the same host, or hosts synchronised (NTP/PTP) much better
than one control period. A command with no source stamp is refused after a stall (it cannot show
it is new).

ROS-free; unit-tested on fake clocks.
"""
from __future__ import annotations

import math

__all__ = ["StaleCommandGate"]


class StaleCommandGate:
    """Discard commands published before the loop resumed from a stall.

    Parameters
    ----------
    stall_timeout : float
        A gap between loop ticks longer than this [s] is a stall (use the watchdog timeout: a
        shorter hold-off cannot make a command stale that the watchdog would still accept).
    """

    def __init__(self, stall_timeout: float):
        if not (isinstance(stall_timeout, (int, float)) and math.isfinite(stall_timeout)
                and stall_timeout > 0):
            raise ValueError(f"stall_timeout must be a finite number of seconds > 0, "
                             f"got {stall_timeout!r}")
        self.stall_timeout = float(stall_timeout)
        self._last_tick: float | None = None
        self._resumed_wall_ns: int | None = None
        self.stalls = 0
        self.discarded = 0

    @property
    def resumed_wall_ns(self) -> int | None:
        """Wall time [ns] the loop last resumed from a stall (None: never stalled)."""
        return self._resumed_wall_ns

    def _held_off(self, steady: float) -> bool:
        return self._last_tick is not None and steady - self._last_tick > self.stall_timeout

    def tick(self, steady: float, wall_ns: int) -> None:
        """The loop ran at steady time ``steady`` [s], wall time ``wall_ns`` [ns]."""
        if self._held_off(steady):
            self._resumed_wall_ns = int(wall_ns)
            self.stalls += 1
        self._last_tick = float(steady)

    def admit(self, published_wall_ns: int | None, steady: float) -> bool:
        """Whether a command published at ``published_wall_ns`` (None or 0: unknown) may be used.

        ``steady`` is the steady time now [s]. While the loop has not ticked for longer than the
        timeout it is held off, and nothing is admitted: the resume instant, and with it what
        counts as new, is only known at the loop's next tick.
        """
        last = self._last_tick     # _held_off inlined: this runs for every command
        if (last is not None and steady - last > self.stall_timeout) or (
                self._resumed_wall_ns is not None
                and (not published_wall_ns or int(published_wall_ns) < self._resumed_wall_ns)):
            self.discarded += 1
            return False
        return True
