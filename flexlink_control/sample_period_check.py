"""Does the plant sample at the period this node was configured for? (ROS-free)

An estimator or controller built for 1 ms that is fed a 2 ms plant runs a model of the wrong
discretisation: the loop still runs, overshoots and never settles, and nothing says why. The
period is measured from the sample stamps: the median interval of the first ``window`` new
samples, a median so that stalls and late ticks on a loaded machine cannot decide it. In real
time that is :data:`REALTIME_PERIOD_WINDOW` intervals: with 15, a loaded 2-core machine made the
median of a 1 ms plant's first intervals more than 25 % long, and a correct loop was refused.
In lock-step the stamps are exact, so the first interval decides.
"""
from __future__ import annotations

import math
import statistics

__all__ = ["SamplePeriodCheck", "REALTIME_PERIOD_WINDOW"]

#: Intervals judged in real time: more than half of them (100) must be off by more than the
#: tolerance before a loop is refused, and a plant at twice the period is still refused within
#: a fraction of a second (200 periods).
REALTIME_PERIOD_WINDOW = 200


class SamplePeriodCheck:
    """Judges the plant's sample period from stamps.

    Parameters
    ----------
    period : float
        The node's ``control_period`` [s], > 0.
    tolerance : float
        Allowed relative difference of the measured period (0.25: a real-time loop's jitter
        stays well inside it, a plant at twice or half the period is far outside).
    window : int
        Intervals measured before judging (1 for exact lock-step stamps).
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

    @property
    def done(self) -> bool:
        """True once the period has been judged (see :attr:`error`)."""
        return self.measured is not None

    def add(self, stamp: float) -> str | None:
        """Take the stamp [s] of a new sample; returns the error message once a mismatch is
        found (and on every later call), else None."""
        if not self.done:
            if self._last is not None:
                self._intervals.append(stamp - self._last)
            self._last = stamp
            if len(self._intervals) >= self.window:
                self.measured = statistics.median(self._intervals)
                if abs(self.measured - self.period) > self.tolerance * self.period:
                    self.error = (
                        f"the plant samples every {self.measured * 1e3:.4g} ms (median of "
                        f"{len(self._intervals)} intervals) but control_period is "
                        f"{self.period * 1e3:.4g} ms: set the same control_period on the plant, "
                        "estimator and controller")
        return self.error
