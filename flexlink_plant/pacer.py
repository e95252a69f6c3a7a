"""``Pacer``: a fixed-rate schedule for a dedicated loop thread (absolute deadlines, steady clock).

Why a thread and not an rclpy timer: the loop's tick then does not wait behind the executor's other
work (commands, diagnostics), keeps its phase within a period, and wakes with a timer slack of 1 ns
instead of Linux's default 50 us. What it bought, measured in the closed loop (``bench_loop.py``
at 1 kHz, EventsExecutor, the rclpy-timer version of ``sim_node`` and this one run alternately,
2026-12-13): loop rate 998.3 / 998.4 Hz instead of 994.5 / 993.9 Hz, overruns 15.8 / 28.1 %
instead of 17.7 / 34.9 %, sim CPU 41-44 % instead of 43-46 %. A modest gain; the rate the chain
answers at is the limit, not the tick (docs/performance.md). An idle 1 kHz tick
(``bench_executors.py``) is about as steady either way (period p99 1.18 / 1.19 ms).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys
import time

__all__ = ["Pacer", "lower_timer_slack", "shorten_gil_switch_interval", "LOOP_SWITCH_INTERVAL_S"]

_PR_SET_TIMERSLACK = 29


def lower_timer_slack(nanoseconds: int = 1) -> bool:
    """Set the calling thread's timer slack (Linux; a no-op elsewhere). True if it was set.

    The kernel may delay a sleeping thread's wake-up by up to its timer slack (default 50 us) to
    batch wake-ups; a 1 kHz loop would lose 5 % of its period to that.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, int(nanoseconds), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


#: GIL switch interval [s] for a process that runs a loop thread (Python's default is 5 ms).
LOOP_SWITCH_INTERVAL_S = 2e-4


def shorten_gil_switch_interval(seconds: float = LOOP_SWITCH_INTERVAL_S) -> float:
    """Lower the process's GIL switch interval to ``seconds`` (never raise it); returns it.

    A loop thread waking for its deadline needs the GIL. While another thread runs Python (the
    executor computing a diagnostics status, say), it gets the GIL only when that thread blocks
    or, at the latest, after the switch interval. With the default 5 ms, ``sim_node``'s
    once-a-second status made its tick 1-3 ms late, a missed deadline at the same phase every
    second (docs/performance.md). Forced switches cost only while two threads contend.
    """
    if not seconds > 0:
        raise ValueError(f"seconds must be > 0, got {seconds!r}")
    sys.setswitchinterval(min(sys.getswitchinterval(), float(seconds)))
    return sys.getswitchinterval()


class Pacer:
    """Sleeps until deadlines ``start + k * period``; restarts the schedule when far behind.

    Parameters
    ----------
    period : float
        Loop period [s], > 0.
    max_lag_periods : float
        When a deadline is already this many periods in the past, the schedule restarts from now
        (counted in ``restarts``) instead of running the missed iterations back to back. What
        the restarts cost the schedule is in ``lost_periods``.
    clock, sleep : callable, optional
        ``time.monotonic`` and ``time.sleep`` unless given (tests pass a simulated clock).

    Examples
    --------
    >>> pacer = Pacer(0.001)
    >>> lateness = pacer.wait()     # call at the top of each iteration
    """

    def __init__(self, period: float, max_lag_periods: float = 1.0, clock=time.monotonic,
                 sleep=time.sleep):
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period!r}")
        if not max_lag_periods > 0:
            raise ValueError(f"max_lag_periods must be > 0, got {max_lag_periods!r}")
        self.period = float(period)
        self._max_lag = float(max_lag_periods) * self.period
        self._clock, self._sleep = clock, sleep
        self._next: float | None = None
        self.restarts = 0
        self._lost_time = 0.0

    @property
    def lost_periods(self) -> float:
        """Periods of the nominal schedule that got no iteration (the lateness at each restart,
        summed, in periods; fractional, since a restart also shifts the phase).

        Over a window, iterations + lost periods = window / period, up to one period at each end:
        a loop's overrun count must include these, or a stall hides in a lower loop rate.
        """
        return self._lost_time / self.period

    def resync(self) -> None:
        """Start the schedule, and its counts, anew at the next :meth:`wait`.

        For a loop whose periods start to count only now: e.g. the plant's, whose time runs
        from the moment the loop is connected. Before that, start-up pauses (node_main's 30 ms
        garbage collection, discovery) would be counted as lost periods of a loop not yet running.
        """
        self._next = None
        self.restarts = 0
        self._lost_time = 0.0

    def wait(self) -> float:
        """Sleep until the next deadline; return how late [s] this iteration starts (>= 0)."""
        now = self._clock()
        if self._next is None:
            self._next = now
            return 0.0
        self._next += self.period
        delay = self._next - now
        if delay > 0:
            self._sleep(delay)
            return max(0.0, self._clock() - self._next)
        if -delay > self._max_lag:
            self.restarts += 1
            # The new schedule runs `-delay` behind the old one for good: that many periods of
            # the nominal rate never get an iteration.
            self._lost_time += -delay
            self._next = now
        return -delay
