"""``DeadlineBudget``: how many of a real-time loop's periods went without a fresh command.

A real-time plant runs whether or not the controller keeps up. Each nominal period ends either
*answered* (a command answering its sample arrived within the period) or *missed* (no answer in
time, or the period never ran at all: the plant's own thread was stalled and the wall clock moved
on by several periods). The account is kept per nominal period, so ``missed <= periods`` and the
missed share is a percentage of the periods by construction, never above 100 %.

The budget (``flexlink-bringup`` sets it for every real-time run, docs/reliability.md):

- ``max_missed_share``: the share of missed periods, judged once ``min_periods`` periods have
  run (a single miss at period 3 is not 33 % of anything yet);
- ``max_gap_s``: the longest time between two fresh commands once the first arrived. Beyond the
  plant's watchdog (50 ms) the plant holds zero torque, so a gap this long is a loss of control.

A run beyond either is not a valid run: the plant stops at zero torque (``PlantLoop``), reports
ERROR on diagnostics and exits with :data:`DEADLINE_EXIT`, and the bring-up marks the run invalid.
ROS-free, no clock of its own (the caller passes its steady time). The plants' ROS parameters
for it are in :mod:`flexlink_ros.deadline_parameters`.
"""
from __future__ import annotations

import math


__all__ = ["DeadlineBudget", "DEADLINE_EXIT", "DEFAULT_MAX_MISSED_SHARE", "DEFAULT_MAX_GAP_S"]

#: Exit code of a plant that stopped the run because the loop did not keep up.
DEADLINE_EXIT = 3
#: The bring-up's defaults: 10 % of the periods missed, or 0.25 s (5 watchdog timeouts) without
#: a fresh command.
DEFAULT_MAX_MISSED_SHARE = 0.10
DEFAULT_MAX_GAP_S = 0.25


class DeadlineBudget:
    """Per-period account of answered and missed periods, and the budget they are judged by.

    Parameters
    ----------
    period : float
        Nominal period [s], > 0.
    max_missed_share : float
        In [0, 1]; 1.0 never trips on the share.
    max_gap_s : float
        Longest allowed time without a fresh command [s]; 0 (or inf) never trips on the gap.
    min_periods : int
        Periods that must have run before the share is judged (default: one second's worth).

    Examples
    --------
    >>> b = DeadlineBudget(0.001, max_missed_share=0.5, max_gap_s=0.0, min_periods=4)
    >>> for k in range(4):
    ...     b.period_ended(0.001 * (k + 1), answered=k % 2 == 0)
    >>> b.periods, b.missed, b.missed_pct, b.exceeded
    (4, 2, 50.0, None)
    >>> b.period_ended(0.010, answered=True)    # 6 periods elapsed, 5 of them never ran
    >>> b.periods, b.missed, b.exceeded is not None
    (10, 7, True)
    """

    def __init__(self, period: float, max_missed_share: float = DEFAULT_MAX_MISSED_SHARE,
                 max_gap_s: float = DEFAULT_MAX_GAP_S, min_periods: int | None = None):
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be a positive number of seconds, got {period!r}")
        if not 0.0 <= max_missed_share <= 1.0:
            raise ValueError(f"max_missed_share must be in [0, 1], got {max_missed_share!r}")
        if not max_gap_s >= 0.0:
            raise ValueError(f"max_gap_s must be >= 0 s (0: off), got {max_gap_s!r}")
        self.period = float(period)
        self.max_missed_share = float(max_missed_share)
        self.max_gap_s = float(max_gap_s) if max_gap_s and math.isfinite(max_gap_s) else 0.0
        self.min_periods = (max(1, round(1.0 / self.period)) if min_periods is None
                            else int(min_periods))
        self.periods = 0
        self.missed = 0
        self.longest_gap_s = 0.0
        self._last_end: float | None = None
        self._last_command: float | None = None
        self.exceeded: str | None = None

    @property
    def enabled(self) -> bool:
        return self.max_missed_share < 1.0 or self.max_gap_s > 0.0

    @property
    def missed_pct(self) -> float:
        """Missed periods, percent of the periods (0 before the first)."""
        return 100.0 * self.missed / self.periods if self.periods else 0.0

    def command_arrived(self, now: float) -> None:
        """A fresh command arrived at steady time ``now`` [s]."""
        if self._last_command is not None:
            self.longest_gap_s = max(self.longest_gap_s, now - self._last_command)
        self._last_command = now

    def period_ended(self, now: float, answered: bool) -> None:
        """The period ending at steady time ``now`` [s] was answered or not.

        Nominal periods that elapsed since the previous end without running (a stall of the
        loop itself) count as periods and as missed.
        """
        elapsed = 1
        if self._last_end is not None:
            elapsed = max(1, round((now - self._last_end) / self.period))
        self._last_end = now
        self.periods += elapsed
        self.missed += (elapsed - 1) + (0 if answered else 1)
        if self._last_command is not None:
            self.longest_gap_s = max(self.longest_gap_s, now - self._last_command)
        self._judge()

    def _judge(self) -> None:
        if self.exceeded is not None:
            return
        if (self.max_missed_share < 1.0 and self.periods >= self.min_periods
                and self.missed > self.max_missed_share * self.periods):
            self.exceeded = (f"the loop did not keep up: {self.missed} of {self.periods} periods "
                             f"({self.missed_pct:.1f} %) without a command in time, budget "
                             f"{100 * self.max_missed_share:g} %")
        elif self.max_gap_s > 0.0 and self.longest_gap_s > self.max_gap_s:
            self.exceeded = (f"the loop did not keep up: {self.longest_gap_s:.3f} s without a "
                             f"fresh command, budget {self.max_gap_s:g} s")

    def key_values(self) -> dict[str, str]:
        """``deadline.*`` diagnostics values."""
        return {"deadline.periods": str(self.periods), "deadline.missed": str(self.missed),
                "deadline.missed_pct": f"{self.missed_pct:.3f}",
                "deadline.longest_gap_s": f"{self.longest_gap_s:.6g}",
                "deadline.exceeded": self.exceeded or ""}

