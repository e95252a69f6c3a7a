"""No stale command: the rule that ages a command by when it was *published*, after a gap.

A ``std_msgs/Float64`` has no stamp, so a plant that ages a command by its arrival takes a message
that waited in a queue for a fresh one. The middleware does stamp every message with its source
time (rclpy hands it to a two-argument subscription callback as
``MessageInfo['source_timestamp']``, ns of the publisher's system clock), so the rule is:

    Once the torque was zeroed for want of a command, every command published before that moment
    is discarded, whatever the executor's queue holds. The torque stays zero until a command
    published after it arrives.

Two moments zero the torque for want of a command, and each sets that barrier:

- **a stall**: the loop was held off longer than ``stall_timeout`` (a SIGSTOP, a swap storm, a
  debugger); the barrier is the loop's first tick after the gap. While the loop is held off (no
  tick for longer than the timeout) nothing is admitted, so a command taken from the queue
  before the loop thread runs again is discarded too;
- **a watchdog trip** (:meth:`StaleCommandGate.watchdog_tripped`): the loop ran but no command
  arrived for longer than the watchdog, e.g. a dead controller, or a starved executor holding
  its last commands in the queue. Without the barrier the executor, once it runs, hands the loop
  a command published before the silence, and the torque steps back up toward a dead
  controller's last value for another watchdog period.

Two clocks: the gap is measured on the steady clock (a wall-clock step is not a stall); the
barrier is taken on the wall clock, the clock of the source stamps. The rule therefore assumes the
commander shares the plant's wall clock: the same host, or hosts synchronised (NTP/PTP) much
better than the watchdog. A commander whose clock is *behind* by d only delays the recovery after
a barrier by d (its first commands look older than they are); one *ahead* by d can have a command
admitted that was published up to d before the barrier. A command with no source stamp is refused
after a barrier (it cannot show it is new).

ROS-free; unit-tested on fake clocks.
"""
from __future__ import annotations

import math

__all__ = ["StaleCommandGate", "HELD_OFF", "BEFORE_RESUME", "BEFORE_TRIP"]

#: Why a command was discarded (:attr:`StaleCommandGate.last_discard`).
HELD_OFF = "the loop is held off (no tick for longer than the watchdog)"
BEFORE_RESUME = "published before the loop resumed from a stall"
BEFORE_TRIP = "published before the watchdog zeroed the torque"


class StaleCommandGate:
    """Discard commands published before the torque was last zeroed for want of a command.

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
        self._barrier_ns: int | None = None
        self._barrier_reason = ""
        self.stalls = 0
        self.discarded = 0
        self.last_discard = ""

    @property
    def stale_before_ns(self) -> int | None:
        """Wall time [ns] of the latest barrier: commands published before it are discarded
        (None: there was none)."""
        return self._barrier_ns

    def _set_barrier(self, wall_ns: int, reason: str) -> None:
        wall_ns = int(wall_ns)
        if self._barrier_ns is None or wall_ns >= self._barrier_ns:   # never moves back
            self._barrier_ns, self._barrier_reason = wall_ns, reason

    def tick(self, steady: float, wall_ns: int) -> None:
        """The loop ran at steady time ``steady`` [s], wall time ``wall_ns`` [ns]."""
        if self._last_tick is not None and steady - self._last_tick > self.stall_timeout:
            self._set_barrier(wall_ns, BEFORE_RESUME)
            self.stalls += 1
        self._last_tick = float(steady)

    def watchdog_tripped(self, wall_ns: int) -> None:
        """The watchdog zeroed the torque at wall time ``wall_ns`` [ns] (call once per trip)."""
        self._set_barrier(wall_ns, BEFORE_TRIP)

    def admit(self, published_wall_ns: int | None, steady: float) -> bool:
        """Whether a command published at ``published_wall_ns`` (None or 0: unknown) may be used.

        ``steady`` is the steady time now [s]. While the loop has not ticked for longer than the
        timeout it is held off, and nothing is admitted: the resume instant, and with it what
        counts as new, is only known at the loop's next tick. :attr:`last_discard` says why a
        command was not admitted.
        """
        last = self._last_tick     # this runs for every command
        if last is not None and steady - last > self.stall_timeout:
            reason = HELD_OFF
        elif self._barrier_ns is not None and (not published_wall_ns
                                               or int(published_wall_ns) < self._barrier_ns):
            reason = self._barrier_reason
        else:
            return True
        self.discarded += 1
        self.last_discard = reason
        return False
