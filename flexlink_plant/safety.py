"""The plant's safety logic: what torque may reach the actuator, given what was commanded.

Shared by both plants (``sim_node`` and ``hw_bridge_node``), so a command means the same thing
to each. Kept free of ROS so every rule can be unit-tested with a fake clock. The node calls
:meth:`SafetySupervisor.submit_command` for every incoming ``torque_command`` and
:meth:`SafetySupervisor.output` once per control period; only the value returned by ``output`` is
ever written to the driver.

Rules, in the order they are applied each period
------------------------------------------------
1. **Latched stop**: an e-stop (:meth:`trigger_estop`), a fault condition (:meth:`set_condition`:
   a drive fault, the device silent longer than its timeout, an internal error) or a soft
   position limit violation (rule 4) gives zero torque at once (no rate limit: removing torque
   is always allowed) with the drive disabled (:attr:`SafetySupervisor.drive_enabled`), and
   *latches*: torque stays zero after the condition clears, until :meth:`reset_estop` succeeds.
   The reset is refused, with a message naming it, while any condition is still present; after
   a reset a *new* command is needed before torque flows again.
2. **Watchdog**: no valid command for longer than ``watchdog_timeout`` gives zero torque at once;
   when valid commands return the torque ramps up again under the rate limit.
3. **Torque limit**: the command is clamped to ``[-torque_limit, torque_limit]``.
4. **Soft position limits**: a hub angle outside ``[position_min, position_max]`` (or not finite:
   the limits cannot be checked) is a violation: it latches the stop of rule 1. With the drive
   disabled gravity brings a hanging link back inside, and the reset is then accepted.
5. **Torque-rate limit**: in a loop that marks its periods (:meth:`begin_period`, called at
   each tick), every output stays within ``torque_rate_limit * period`` of the torque in force
   when the period began: the loop writes twice in a period (on the tick, and when the
   answering command arrives) and the torque the device holds over the next period is the
   last write, so the bound is one of the applied torque from one period to the next, however
   the writes fall in time. Without marked periods (lock-step, unit use) the change from the
   previous output is bounded by ``torque_rate_limit * dt``, dt the time since the previous
   output capped at ``period``.

Commands that are NaN/Inf, or whose magnitude exceeds ``command_reject_limit`` (an implausible
value, not a controller that saturates), are rejected, counted, and do not feed the watchdog;
:attr:`SafetySupervisor.last_rejection` says why until the next valid command (the plants report
WARN meanwhile).
Commands between ``torque_limit`` and ``command_reject_limit`` are clamped (rule 3), so a QP
solution a hair outside its bound is not thrown away.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

__all__ = ["SafetyLimits", "SafetySupervisor", "SafetyOutput", "CommandVerdict", "SOFT_LIMIT"]

#: Name of the soft position limit condition (the others are named by the caller).
SOFT_LIMIT = "soft_limit"


@dataclass(frozen=True)
class SafetyLimits:
    """Limits enforced by :class:`SafetySupervisor` (SI units: N m, N m/s, rad, s)."""

    torque_limit: float = 10.0
    torque_rate_limit: float = 1000.0
    command_reject_limit: float = 100.0
    position_min: float = -math.radians(25.0)
    position_max: float = math.radians(25.0)
    watchdog_timeout: float = 0.05
    period: float = 1e-3

    def __post_init__(self):
        def positive(name):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("torque_limit", "command_reject_limit", "watchdog_timeout", "period"):
            positive(name)
        # +inf: no rate limit (lock-step, where exactly one command arrives per sample)
        if not (isinstance(self.torque_rate_limit, (int, float)) and self.torque_rate_limit > 0.0
                and not math.isnan(self.torque_rate_limit)):
            raise ValueError(f"torque_rate_limit must be a number > 0 (inf for none), got "
                             f"{self.torque_rate_limit!r}")
        if self.command_reject_limit < self.torque_limit:
            raise ValueError(
                f"command_reject_limit ({self.command_reject_limit}) must be >= torque_limit "
                f"({self.torque_limit}): commands between the two are clamped, beyond rejected")
        for name in ("position_min", "position_max"):   # +-inf: no limit on that side
            if math.isnan(getattr(self, name)):
                raise ValueError(f"{name} must be a number (+-inf for none), got nan")
        if not self.position_min < self.position_max:
            raise ValueError(
                f"position_min ({self.position_min}) must be below position_max ({self.position_max})")


@dataclass(frozen=True)
class CommandVerdict:
    """Whether a submitted command was accepted, and why not."""

    accepted: bool
    reason: str = ""


#: The verdict of every accepted command (one object: it is built for each command otherwise).
ACCEPTED = CommandVerdict(True)


class SafetyOutput(NamedTuple):
    """The torque to send this period and which rules shaped it."""

    torque: float
    estop: bool = False
    fault: bool = False
    watchdog_tripped: bool = False
    torque_clamped: bool = False
    position_limited: bool = False
    rate_limited: bool = False


#: ``SafetyOutput(...)`` without the named tuple's Python-level ``__new__``: the output is built
#: every sample (all seven fields given).
_new_output = tuple.__new__


@dataclass
class SafetyCounters:
    """Event counters reported on ``diagnostics``."""

    commands_accepted: int = 0
    rejected_nonfinite: int = 0
    rejected_out_of_range: int = 0
    watchdog_trips: int = 0
    torque_clamped: int = 0
    position_limited: int = 0
    rate_limited: int = 0
    estop_triggers: int = 0
    latches: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class SafetySupervisor:
    """Apply :class:`SafetyLimits` to commands. Time is passed in (steady clock seconds)."""

    def __init__(self, limits: SafetyLimits):
        self.limits = limits
        self.counters = SafetyCounters()
        self._command: float | None = None
        self._command_time: float | None = None
        self._last_output = 0.0
        self._last_output_time: float | None = None
        self._period_start_output: float | None = None   # see begin_period
        self._watchdog_tripped = True  # nothing commanded yet: zero torque
        self._present: dict[str, str] = {}   # conditions present now: name -> message
        self._latched: dict[str, str] = {}   # what latched the stop since the last reset
        self._last_rejection = ""

    # -- inputs -------------------------------------------------------------------------------
    def submit_command(self, torque, now: float) -> CommandVerdict:
        """Offer a requested torque [N m] received at steady time ``now`` [s]."""
        try:
            value = float(torque)
        except (TypeError, ValueError):
            return self._reject("nonfinite", f"torque command {torque!r} is not a number")
        if not math.isfinite(value):
            return self._reject("nonfinite", f"torque command {value!r} is not finite (NaN/Inf)")
        if abs(value) > self.limits.command_reject_limit:
            return self._reject(
                "out_of_range", f"torque command {value:g} N m is outside the accepted range "
                f"[-{self.limits.command_reject_limit:g}, {self.limits.command_reject_limit:g}] N m")
        self._command = value
        self._command_time = float(now)
        self._last_rejection = ""
        self.counters.commands_accepted += 1
        return ACCEPTED

    def _reject(self, kind: str, reason: str) -> CommandVerdict:
        if kind == "nonfinite":
            self.counters.rejected_nonfinite += 1
        else:
            self.counters.rejected_out_of_range += 1
        self._last_rejection = reason
        return CommandVerdict(False, reason)

    def trigger_estop(self, reason: str = "e-stop requested") -> None:
        """Latch the emergency stop: zero torque, drive disabled, until :meth:`reset_estop`."""
        if "estop" not in self._latched:
            self.counters.estop_triggers += 1
        self._latch("estop", reason)

    def set_condition(self, name: str, message: str, latch: bool = True) -> None:
        """A fault condition ``name`` is present (``message`` says what) or gone (``""``).

        Its appearance latches the stop; its disappearance alone releases nothing. ``latch=False``
        (before the drive was ever enabled, e.g. a device not answering yet at start-up) only
        blocks torque and the reset while it lasts.
        """
        if message:
            self._present[name] = message
            if latch:
                self._latch(name, message)
        else:
            self._present.pop(name, None)

    def set_fault(self, message: str) -> None:
        """Shorthand for :meth:`set_condition` ``("fault", message)``."""
        self.set_condition("fault", message)

    def _latch(self, name: str, message: str) -> None:
        if not self._latched:
            self.counters.latches += 1
        self._latched[name] = message
        self._zero_output()

    def begin_period(self) -> None:
        """A control period begins: until the next call, outputs stay within
        ``torque_rate_limit * period`` of the torque in force now (rule 5)."""
        self._period_start_output = self._last_output

    def _zero_output(self) -> None:
        """Torque to zero at once (removing torque is never rate limited); the ramp back up
        starts from zero."""
        self._last_output = 0.0
        if self._period_start_output is not None:
            self._period_start_output = 0.0

    def reset_estop(self) -> tuple[bool, str]:
        """Release the latched stop, unless a condition is still present (then it says which).

        Torque flows again only after a new command arrives.
        """
        if self._present:
            still = "; ".join(f"{name}: {msg}" for name, msg in sorted(self._present.items()))
            return False, f"reset refused, still present: {still}"
        if not self._latched:
            return True, "nothing was latched"
        released = ", ".join(sorted(self._latched))
        self._latched.clear()
        self._command = None
        self._command_time = None
        return True, f"released ({released}); waiting for a new torque command"

    @property
    def latched(self) -> dict:
        """What latched the stop since the last reset (name -> message); empty when running."""
        return dict(self._latched)

    @property
    def present(self) -> dict:
        """Fault conditions present now (name -> message)."""
        return dict(self._present)

    @property
    def drive_enabled(self) -> bool:
        """False while the stop is latched: the drive must be disabled."""
        return not self._latched

    @property
    def estop_latched(self) -> bool:
        """True while any stop is latched (e-stop, fault or soft limit)."""
        return bool(self._latched)

    @property
    def estop_reason(self) -> str:
        return "; ".join(f"{name}: {msg}" for name, msg in sorted(self._latched.items()))

    @property
    def fault(self) -> str:
        return "; ".join(self._present.values())

    @property
    def last_rejection(self) -> str:
        """Why the latest command was rejected, until a valid one arrives ("" otherwise)."""
        return self._last_rejection

    @property
    def watchdog_tripped(self) -> bool:
        return self._watchdog_tripped

    def command_age(self, now: float) -> float:
        """Seconds since the last accepted command (inf if none)."""
        return math.inf if self._command_time is None else float(now) - self._command_time

    # -- output -------------------------------------------------------------------------------
    def output(self, position: float, now: float) -> SafetyOutput:
        """Torque [N m] to send this period, given the hub angle [rad] and the steady time [s]."""
        lim = self.limits
        now = float(now)
        last = self._last_output_time
        if last is None:
            dt = lim.period
        else:   # min(max(now - last, 0), period) without two builtin calls: it runs every sample
            dt = now - last
            dt = 0.0 if dt < 0.0 else dt
            dt = lim.period if dt > lim.period else dt
        self._last_output_time = now
        if not math.isfinite(position):
            self.set_condition(SOFT_LIMIT, "hub angle unknown (not finite)")
        elif not lim.position_min <= position <= lim.position_max:
            self.set_condition(SOFT_LIMIT, (
                f"hub angle {math.degrees(position):.2f} deg outside the soft limits "
                f"[{math.degrees(lim.position_min):.2f}, {math.degrees(lim.position_max):.2f}] deg"))
        elif SOFT_LIMIT in self._present:
            self.set_condition(SOFT_LIMIT, "")
        if self._latched or self._present:
            if SOFT_LIMIT in self._present:
                self.counters.position_limited += 1
            self._zero_output()
            return SafetyOutput(0.0, estop="estop" in self._latched,
                                fault=any(k not in ("estop", SOFT_LIMIT) for k in self._latched),
                                watchdog_tripped=self._watchdog_tripped,
                                position_limited=SOFT_LIMIT in self._latched)
        stale = self._command is None or now - self._command_time > lim.watchdog_timeout
        if stale:
            if not self._watchdog_tripped and self._command is not None:
                self.counters.watchdog_trips += 1
            self._watchdog_tripped = True
            self._zero_output()
            return SafetyOutput(0.0, watchdog_tripped=True)
        self._watchdog_tripped = False

        target = self._command
        clamped = abs(target) > lim.torque_limit
        if clamped:
            target = math.copysign(lim.torque_limit, target)
            self.counters.torque_clamped += 1
        if self._period_start_output is not None:
            reference, max_step = self._period_start_output, lim.torque_rate_limit * lim.period
        else:
            reference, max_step = self._last_output, lim.torque_rate_limit * dt
        step = target - reference
        rate_limited = (not math.isinf(lim.torque_rate_limit)
                        and abs(step) > max_step + 1e-12)  # tolerance: round-off of the bound
        if rate_limited:
            target = reference + math.copysign(max_step, step)
            self.counters.rate_limited += 1
        self._last_output = target
        return _new_output(SafetyOutput, (target, False, False, False, clamped, False, rate_limited))
