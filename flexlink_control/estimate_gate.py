"""Which incoming samples or estimates a node acts on: order, duplicates and age (ROS-free).

The estimator (``joint_states``) and the controllers (``estimated_state``) share these rules:

- A stamp equal to the last one taken is a re-delivery (the lock-step simulator re-publishing a
  sample whose command never came): the node answers it as before and does not update.
- A stamp older than the last one taken is out of order: rejected.
- The age of a stamp on arrival (node clock minus stamp) is judged against ``max_age_s``; an age
  of more than :data:`CLOCK_MISMATCH_S` in either direction means the stamps are on another
  time base (lock-step sim time while the node runs on the wall clock), and then age says
  nothing: such stamps are never called old.
"""
from __future__ import annotations

import enum
import math

__all__ = ["Order", "Age", "EstimateGate", "CLOCK_MISMATCH_S"]

#: Stamps further than this from the node's clock [s] are on another time base, not late. An
#: hour: far beyond any real backlog, far below the ~1.8e9 s between sim time and epoch time.
CLOCK_MISMATCH_S = 3600.0


class Order(enum.Enum):
    """Where a stamp falls relative to the last one taken."""

    NEW = "new"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"


class Age(enum.Enum):
    """How old a stamp is on arrival."""

    FRESH = "fresh"
    OLD = "old"
    OTHER_CLOCK = "other_clock"


class EstimateGate:
    """Orders stamps and judges their age.

    Parameters
    ----------
    max_age_s : float
        A stamp older than this on arrival is :attr:`Age.OLD` [s], > 0.
    """

    def __init__(self, max_age_s: float):
        self.max_age_s = max_age_s
        self.last_stamp: float | None = None

    @property
    def max_age_s(self) -> float:
        return self._max_age_s

    @max_age_s.setter
    def max_age_s(self, value: float) -> None:
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"max_age_s must be a finite number > 0, got {value!r}")
        self._max_age_s = float(value)

    def order(self, stamp: float) -> Order:
        """Classify ``stamp`` [s] against the last stamp taken (see :meth:`take`)."""
        if self.last_stamp is None or stamp > self.last_stamp:
            return Order.NEW
        return Order.DUPLICATE if stamp == self.last_stamp else Order.OUT_OF_ORDER

    def admit(self, rejections, check, msg, what: str):
        """Decode ``msg`` with ``check`` and order it: ``(decoded, Order.NEW or
        Order.DUPLICATE)``, or ``(None, None)`` when it was rejected (malformed, or out of
        order), counted by ``rejections`` (a :class:`flexlink_common.validation.RejectionCounter`).
        ``decoded`` must have a ``stamp`` [s]."""
        from flexlink_common.validation import MessageRejected
        decoded = rejections.accept(check, msg, what=what)
        if decoded is None:
            return None, None
        order = self.order(decoded.stamp)
        if order is Order.OUT_OF_ORDER:
            rejections.reject(what, MessageRejected(
                "out_of_order", f"stamp {decoded.stamp:.6f} s is older than the last one "
                f"taken, {self.last_stamp:.6f} s"))
            return None, None
        return decoded, order

    def age(self, stamp: float, now: float) -> Age:
        """Judge the age ``now - stamp`` [s] (both on the node's clock)."""
        age = now - stamp
        if abs(age) > CLOCK_MISMATCH_S:
            return Age.OTHER_CLOCK
        return Age.OLD if age > self.max_age_s else Age.FRESH

    def take(self, stamp: float) -> None:
        """Record ``stamp`` as the last one acted on."""
        self.last_stamp = float(stamp)
