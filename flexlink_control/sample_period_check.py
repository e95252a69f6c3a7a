"""Does the plant sample at the period this node was configured for? (ROS-free)

An estimator or controller built for 1 ms that is fed a 2 ms plant runs a model of the wrong
discretisation: the loop still runs, overshoots and never settles, and nothing says why. So
the node compares the plant's sample stamps with its ``control_period``.

A loaded machine must not look like a misconfigured one. What the stamps show:

- a plant stamped on its own schedule (the UDP device's clock, lock-step's simulated time)
  keeps its grid whatever happens to the host: a stall or a lost sample leaves a gap of whole
  periods, and a sample delivered late keeps its stamp;
- a host-paced plant stamped by the host's clock (the real-time simulator, NI-DAQmx) that is
  starved of CPU spreads its intervals: measured on a 2-core machine at load ~10 while the MPC
  started, a 1 ms simulator's first 200 intervals ran 0.2-19 ms, median 1.8 ms (the median
  alone refused it: "set the same control_period", exit 2).

Neither is a different period. A plant at a different period is *regular* at it. So a window
of intervals is judged in three ways (:meth:`SamplePeriodCheck.add`):

- its median within ``tolerance`` of the period: the period is confirmed;
- else, if at least :data:`REGULAR_SHARE` of the intervals lie within ``tolerance`` of their
  median and fewer than :data:`ONE_PERIOD_SHARE` are one configured period long, the plant
  samples at that other period: refused. (A grid with gaps, or a starved loop, has plenty of
  one-period intervals, or no common interval at all: the starved run above had 25-30 % of its
  intervals within 25 % of the median, and 10-23 % one period long.)
- else the window shows overload, not a period: it is counted (``overloaded_windows``) and the
  next window is judged.

In real time a window is :data:`REALTIME_PERIOD_WINDOW` intervals; in lock-step the stamps are
exact, so the first interval decides.

What it cannot tell apart: a host-clock plant starved in a steady rhythm (a CPU quota such as a
container's ``cpu.max`` that lets it run one step every 1.6 ms) is regular at that longer period
and is refused as if it were configured so.
"""
from __future__ import annotations

import math
import statistics

__all__ = ["SamplePeriodCheck", "REALTIME_PERIOD_WINDOW", "REGULAR_SHARE", "ONE_PERIOD_SHARE"]

#: Intervals per judged window in real time: a plant at twice the period is still refused
#: within a fraction of a second (200 periods), and a slow start-up does not decide alone.
REALTIME_PERIOD_WINDOW = 200
#: Share of a window's intervals within the tolerance of their median for the plant to count as
#: regular at that period. A 1 kHz simulator has 91-97 % of its intervals within 25 % of 1 ms on a
#: quiet machine, 79-90 % beside four CPU-bound processes (the rest: catch-up after a late tick,
#: stalls), a starved one (above) 25-30 % within 25 % of its median.
REGULAR_SHARE = 0.75
#: A plant at another period has (almost) no intervals of one configured period; a grid with
#: gaps (lost samples, a plant that drops every other tick now and then) has many.
ONE_PERIOD_SHARE = 0.10


class SamplePeriodCheck:
    """Judges the plant's sample period from stamps (see the module docstring).

    Parameters
    ----------
    period : float
        The node's ``control_period`` [s], > 0.
    tolerance : float
        Allowed relative difference of an interval from a period (0.25: a real-time loop's
        jitter stays well inside it, a plant at twice or half the period is far outside).
    window : int
        Intervals per judged window (1 for exact lock-step stamps).

    Attributes
    ----------
    measured : float or None
        The period the plant was judged to sample at [s] (the median interval of the deciding
        window); None while undecided.
    error : str or None
        Why the plant was refused, once it was.
    overloaded_windows : int
        Windows that showed neither the period nor another one (a starved loop).
    """

    def __init__(self, period: float, tolerance: float = 0.25,
                 window: int = REALTIME_PERIOD_WINDOW):
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be a finite number > 0 s, got {period!r}")
        if not 0 < tolerance < 1 or window < 1:
            raise ValueError(f"need 0 < tolerance < 1 and window >= 1, got {tolerance!r}, {window!r}")
        self.period = float(period)
        self.tolerance = float(tolerance)
        self.window = int(window)
        self._last: float | None = None
        self._intervals: list[float] = []
        self.measured: float | None = None
        self.error: str | None = None
        self.overloaded_windows = 0

    @property
    def done(self) -> bool:
        """True once the period has been judged (see :attr:`error`)."""
        return self.measured is not None

    def add(self, stamp: float) -> str | None:
        """Take the stamp [s] of a new sample; returns the error message once a different
        period is found (and on every later call), else None."""
        if not self.done:
            if self._last is not None:
                self._intervals.append(stamp - self._last)
            self._last = stamp
            if len(self._intervals) >= self.window:
                self._judge(self._intervals)
                self._intervals = []
        return self.error

    def _near(self, intervals: list[float], value: float) -> float:
        """Share of ``intervals`` within the tolerance of ``value``."""
        return sum(abs(d - value) <= self.tolerance * value for d in intervals) / len(intervals)

    def _judge(self, intervals: list[float]) -> None:
        median = statistics.median(intervals)
        if abs(median - self.period) <= self.tolerance * self.period:
            self.measured = median
        elif (median > 0 and self._near(intervals, median) >= REGULAR_SHARE
              and self._near(intervals, self.period) < ONE_PERIOD_SHARE):
            self.measured = median
            self.error = (
                f"the plant samples every {median * 1e3:.4g} ms (median of {len(intervals)} "
                f"intervals, {self._near(intervals, median):.0%} of them within "
                f"{self.tolerance:.0%} of it) but control_period is {self.period * 1e3:.4g} ms: "
                "set the same control_period on the plant, estimator and controller")
        else:
            self.overloaded_windows += 1
