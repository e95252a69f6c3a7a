"""The bookkeeping the estimator's and the controller's policies share for each stamped input
(:mod:`flexlink_control.estimator_policy`, :mod:`flexlink_control.controller_policy`): the
stamp's order against the last one acted on, and the sample period measured from the stamps,
which, once refused, faults the policy for good."""
from __future__ import annotations

from .estimate_gate import EstimateGate
from .sample_period_check import SamplePeriodCheck

__all__ = ["OutOfOrder", "StampedPolicy"]


class OutOfOrder(ValueError):
    """A stamp older than the last one taken."""


class StampedPolicy:
    """Base of the two policies.

    Parameters
    ----------
    max_age_s : float
        An input older than this on arrival is old (:class:`EstimateGate`) [s].
    period : float
        Expected sample period [s].
    window : int
        Sample intervals judged by the period check (1 for exact lock-step stamps).

    Attributes
    ----------
    gate : EstimateGate
        ``gate.last_stamp``: the stamp last acted on (the subclass calls ``gate.take``).
    period_check : SamplePeriodCheck
    fault : str or None
        Why the policy stopped (the sample period refused); None while running.
    duplicates : int
        Re-delivered stamps.
    """

    def __init__(self, max_age_s: float, period: float, window: int):
        self.gate = EstimateGate(max_age_s)
        self.period_check = SamplePeriodCheck(period, window=window)
        self.fault: str | None = None
        self.duplicates = 0

    def _is_new(self, stamp: float) -> bool:
        """True for a stamp after the last one taken; False for a re-delivered one (counted).
        Raises :class:`OutOfOrder` for an older one."""
        last = self.gate.last_stamp
        if last is None or stamp > last:
            return True
        if stamp == last:
            self.duplicates += 1
            return False
        raise OutOfOrder(f"stamp {stamp:.6f} s is older than the last one taken, {last:.6f} s")

    def _period_refused(self, stamp: float) -> bool:
        """Give the period check a new stamp; True once it refused the period (:attr:`fault`)."""
        check = self.period_check
        # Once judged its verdict stands (and it takes no more stamps): no call per sample.
        if check.measured is None:
            self.fault = check.add(stamp)
        return self.fault is not None
