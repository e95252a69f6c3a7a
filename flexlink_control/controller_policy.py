"""What a controller does with each estimate, without ROS (the controller nodes and the offline
run both call it).

Rules (why, see :mod:`flexlink_ros.controller_node_base`):

- no set-point in force at the estimate's stamp: no command (``waiting_for_reference``);
- each stamp is answered at most once (a re-delivery is :attr:`Decision.DUPLICATE`), an older
  stamp is out of order (:class:`~flexlink_control.estimate_gate.EstimateGate`);
- the sample period measured from the stamps must be ``period``, else :attr:`fault` is set and
  nothing more is commanded;
- an estimate older than ``max_age_s`` on arrival is observed, not answered;
- the first estimate answered resets the controller with the torque the plant applied at it;
- an applied torque that is none of our recent commands is the plant overriding us: continue
  from it (:class:`~flexlink_control.override_detector.OverrideDetector`);
- a controller built with new settings takes over between two steps from the torque last
  commanded (:meth:`ControllerPolicy.replace_controller`);
- a non-finite torque is never commanded.
"""
from __future__ import annotations

import enum
import math
from collections import Counter, deque
from typing import NamedTuple

from .control_result import ControlResult
from .estimate_gate import Age
from .override_detector import OverrideDetector
from .reference_schedule import ReferenceSchedule
from .stamped_policy import StampedPolicy

__all__ = ["Answer", "Decision", "ControllerPolicy", "STALE_AFTER_PERIODS"]

#: Default age, in control periods, beyond which an estimate is observed, not answered.
STALE_AFTER_PERIODS = 3.0


class Answer(enum.Enum):
    """What became of an estimate."""

    COMMAND = "command"              # a torque to publish
    DUPLICATE = "duplicate"          # a stamp already answered
    NO_REFERENCE = "no_reference"    # no set-point yet: no command
    FAULT = "fault"                  # the period check failed (``policy.fault``)
    STALE = "stale"                  # observed, not answered
    NON_FINITE = "non_finite"        # the controller returned a non-finite torque: not sent


class Decision(NamedTuple):
    """The policy's answer to one estimate.

    Attributes
    ----------
    answer : Answer
    torque : float or None
        With :attr:`Answer.COMMAND`: the torque to command [N m].
    result : ControlResult or None
        The controller's step, when it stepped.
    age : Age or None
        How old the estimate was on arrival (None: not judged).
    reference_changed : bool
        A new set-point was used for the first time.
    resynced : float or None
        The applied torque the controller continued from after an override [N m].
    """

    answer: Answer
    torque: float | None = None
    result: ControlResult | None = None
    age: Age | None = None
    reference_changed: bool = False
    resynced: float | None = None


_new_tuple = tuple.__new__
_NO_REFERENCE = Decision(Answer.NO_REFERENCE)
_DUPLICATE = Decision(Answer.DUPLICATE)
_FAULT = Decision(Answer.FAULT)
#: Members read per sample from module globals: on Python 3.11 ``Answer.COMMAND`` goes through
#: the enum's Python-level member descriptor, ~0.3 us a look-up, ten times a global's.
_COMMAND, _OLD = Answer.COMMAND, Age.OLD


class ControllerPolicy(StampedPolicy):
    """A controller behind the controller nodes' rules (see the module docstring).

    Parameters
    ----------
    controller : Controller
        A :class:`flexlink_control.protocols.Controller`.
    period : float
        Expected sample period [s].
    max_age_s : float
        An estimate older than this on arrival is observed, not answered [s].
    window : int
        Sample intervals judged by the period check (1 for exact lock-step stamps).
    equilibrium_torque : callable, optional
        ``equilibrium_torque(q) -> float``: the start torque when an estimate carries no applied
        torque.
    """

    def __init__(self, controller, period: float, max_age_s: float, window: int,
                 equilibrium_torque=None):
        super().__init__(max_age_s, period, window)
        self.controller = controller
        self.reference = ReferenceSchedule()
        self.overrides = OverrideDetector()
        self._equilibrium_torque = equilibrium_torque
        self.initialised = False
        self.last_torque: float | None = None
        self.applied_q_ref: float | None = None
        # (sample stamp, q_ref) each time a new set-point was first used: shows exactly which
        # sample a set-point change took effect at, bounded so diagnostics stay small.
        self.reference_changes: deque[tuple[float, float]] = deque(maxlen=20)
        self.steps = 0
        self.stale = 0
        self.waiting_for_reference = 0
        self.status_counts: Counter[str] = Counter()

    def replace_controller(self, controller) -> None:
        """Hand over to ``controller`` (built with new settings) before the next step: it starts
        from the torque last commanded and what the old one hands on (``carry_over``)."""
        if self.last_torque is not None:
            controller.reset(self.last_torque, **self.controller.carry_over())
        self.controller = controller

    def answer(self, stamp: float, x_hat, applied_torque: float | None,
               arrival: float | None = None) -> Decision:
        """Decide on the estimate ``x_hat`` of the sample stamped ``stamp`` [s].

        ``applied_torque``: the torque the plant applied at that sample (None: not sent).
        ``arrival``: the arrival time [s] on the stamps' clock, None when unknown (lock-step).
        Raises :class:`~flexlink_control.stamped_policy.OutOfOrder` (a ValueError) for an
        out-of-order stamp (the caller counts it).
        """
        if self.fault is not None:
            return _FAULT
        gate = self.gate
        last = gate.last_stamp
        # As in EstimatorPolicy.take: the base's checks' common outcome tested inline.
        if last is not None and stamp <= last and not self._is_new(stamp):
            return _DUPLICATE
        q_ref = self.reference.at(stamp)
        if q_ref is None:
            self.waiting_for_reference += 1
            return _NO_REFERENCE
        if self.period_check.measured is None and self._period_refused(stamp):
            return _FAULT
        controller = self.controller
        age = None if arrival is None else gate.age(stamp, arrival)
        if age is _OLD:
            self.stale += 1
            if self.initialised:
                controller.observe(x_hat, q_ref)
            # else: not even a start from it (a restarted node may be handed the estimator's
            # history, seconds old): the controller starts on the first fresh estimate.
            gate.take(stamp)
            return Decision(Answer.STALE, age=age)
        reference_changed = q_ref != self.applied_q_ref
        if reference_changed:
            self.applied_q_ref = q_ref
            self.reference_changes.append((stamp, q_ref))
        resynced = None
        if not self.initialised:
            controller.reset(self._start_torque(x_hat, applied_torque))
            self.initialised = True
        elif applied_torque is not None:
            resynced = self.overrides.check(applied_torque)
            if resynced is not None:
                controller.resync_torque(resynced)
        result = controller.step(x_hat, q_ref)
        torque = float(result.torque)
        self.steps += 1
        self.status_counts[result.status] += 1
        if not math.isfinite(torque):
            # The controllers promise a finite, limited torque; if that were ever broken, send
            # nothing (the plant's watchdog zeroes the torque) rather than pass it on.
            return Decision(Answer.NON_FINITE, None, result, age, reference_changed, resynced)
        gate.last_stamp = float(stamp)     # gate.take(stamp), inline
        self.last_torque = torque
        self.overrides.commanded(torque)
        # tuple.__new__: Decision(...) without the named tuple's Python-level __new__ (per sample)
        return _new_tuple(Decision, (_COMMAND, torque, result, age, reference_changed,
                                     resynced))

    def _start_torque(self, x_hat, applied_torque: float | None) -> float:
        """The torque the plant applies (a controller started mid-run moves on from it within
        its rate bound); without it, the equilibrium torque at the estimated angle."""
        if applied_torque is not None:
            return float(applied_torque)
        if self._equilibrium_torque is None:
            raise ValueError("the estimate carries no applied torque and no equilibrium_torque "
                             "was given to start from")
        return float(self._equilibrium_torque(x_hat))
