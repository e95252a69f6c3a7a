"""The bridge's safety logic: what torque may reach the drive, given what was commanded.

Kept free of ROS so every rule can be unit-tested with a fake clock. The node calls
:meth:`SafetySupervisor.submit_command` for every incoming ``torque_command`` and
:meth:`SafetySupervisor.output` once per control period; only the value returned by ``output`` is
ever written to the driver.

Rules, in the order they are applied each period
------------------------------------------------
1. **Fault / e-stop**: a driver fault (:meth:`set_fault`) or a latched emergency stop gives zero
   torque at once (no rate limit: removing torque is always allowed).  The e-stop stays latched
   until :meth:`reset_estop`; after a reset a *new* command is needed before torque flows again.
2. **Watchdog**: no valid command for longer than ``watchdog_timeout`` gives zero torque at once;
   when valid commands return the torque ramps up again under the rate limit.
3. **Torque limit**: the command is clamped to ``[-torque_limit, torque_limit]``.
4. **Soft position limits**: beyond ``position_max`` torque pushing further out (positive) is
   refused (set to 0 at once), likewise negative torque below ``position_min``. Torque pulling
   back in is allowed, and gravity pulls the link back anyway.
5. **Torque-rate limit**: the change from the previous output is bounded by
   ``torque_rate_limit * dt``, with dt the time since the previous output capped at ``period``
   (the node may write twice in one period: once when the answering command arrives, once on the
   tick; the bound holds between any two writes).

Commands that are NaN/Inf, or whose magnitude exceeds ``command_reject_limit`` (an implausible
value, not a controller that saturates), are rejected, counted, and do not feed the watchdog.
Commands between ``torque_limit`` and ``command_reject_limit`` are clamped (rule 3), so a QP
solution a hair outside its bound is not thrown away.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["SafetyLimits", "SafetySupervisor", "SafetyOutput", "CommandVerdict"]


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
        for name in ("torque_limit", "torque_rate_limit", "command_reject_limit",
                     "watchdog_timeout", "period"):
            positive(name)
        if self.command_reject_limit < self.torque_limit:
            raise ValueError(
                f"command_reject_limit ({self.command_reject_limit}) must be >= torque_limit "
                f"({self.torque_limit}): commands between the two are clamped, beyond rejected")
        for name in ("position_min", "position_max"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        if not self.position_min < self.position_max:
            raise ValueError(
                f"position_min ({self.position_min}) must be below position_max ({self.position_max})")


@dataclass(frozen=True)
class CommandVerdict:
    """Whether a submitted command was accepted, and why not."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class SafetyOutput:
    """The torque to send this period and which rules shaped it."""

    torque: float
    estop: bool = False
    fault: bool = False
    watchdog_tripped: bool = False
    torque_clamped: bool = False
    position_limited: bool = False
    rate_limited: bool = False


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
        self._watchdog_tripped = True  # nothing commanded yet: zero torque
        self._estop = False
        self._estop_reason = ""
        self._fault = ""

    # -- inputs -------------------------------------------------------------------------------
    def submit_command(self, torque, now: float) -> CommandVerdict:
        """Offer a requested torque [N m] received at steady time ``now`` [s]."""
        try:
            value = float(torque)
        except (TypeError, ValueError):
            self.counters.rejected_nonfinite += 1
            return CommandVerdict(False, f"torque command {torque!r} is not a number")
        if not math.isfinite(value):
            self.counters.rejected_nonfinite += 1
            return CommandVerdict(False, f"torque command {value!r} is not finite (NaN/Inf)")
        if abs(value) > self.limits.command_reject_limit:
            self.counters.rejected_out_of_range += 1
            return CommandVerdict(
                False, f"torque command {value:g} N m is outside the accepted range "
                       f"[-{self.limits.command_reject_limit:g}, {self.limits.command_reject_limit:g}] N m")
        self._command = value
        self._command_time = float(now)
        self.counters.commands_accepted += 1
        return CommandVerdict(True)

    def trigger_estop(self, reason: str = "e-stop requested") -> None:
        """Latch the emergency stop: zero torque until :meth:`reset_estop`."""
        if not self._estop:
            self.counters.estop_triggers += 1
        self._estop = True
        self._estop_reason = reason
        self._last_output = 0.0

    def reset_estop(self) -> tuple[bool, str]:
        """Release the e-stop. Torque flows again only after a new command arrives."""
        if not self._estop:
            return True, "e-stop was not latched"
        self._estop = False
        self._estop_reason = ""
        self._command = None
        self._command_time = None
        return True, "e-stop released; waiting for a new torque command"

    def set_fault(self, message: str) -> None:
        """Driver (or other) fault: zero torque while it lasts. ``""`` clears it."""
        self._fault = message
        if message:
            self._last_output = 0.0

    @property
    def estop_latched(self) -> bool:
        return self._estop

    @property
    def estop_reason(self) -> str:
        return self._estop_reason

    @property
    def fault(self) -> str:
        return self._fault

    @property
    def watchdog_tripped(self) -> bool:
        return self._watchdog_tripped

    @property
    def last_output(self) -> float:
        return self._last_output

    def command_age(self, now: float) -> float:
        """Seconds since the last accepted command (inf if none)."""
        return math.inf if self._command_time is None else float(now) - self._command_time

    # -- output -------------------------------------------------------------------------------
    def output(self, position: float, now: float) -> SafetyOutput:
        """Torque [N m] to send this period, given the hub angle [rad] and the steady time [s]."""
        lim = self.limits
        now = float(now)
        dt = lim.period if self._last_output_time is None else min(max(now - self._last_output_time, 0.0), lim.period)
        self._last_output_time = now
        if self._estop or self._fault:
            self._last_output = 0.0
            return SafetyOutput(0.0, estop=self._estop, fault=bool(self._fault),
                                watchdog_tripped=self._watchdog_tripped)
        stale = self._command is None or self.command_age(now) > lim.watchdog_timeout
        if stale:
            if not self._watchdog_tripped and self._command is not None:
                self.counters.watchdog_trips += 1
            self._watchdog_tripped = True
            self._last_output = 0.0
            return SafetyOutput(0.0, watchdog_tripped=True)
        self._watchdog_tripped = False

        target = self._command
        clamped = abs(target) > lim.torque_limit
        if clamped:
            target = math.copysign(lim.torque_limit, target)
            self.counters.torque_clamped += 1
        position_limited = False
        if not math.isfinite(position):
            # No trustworthy angle: the position limits cannot be checked, so no torque.
            target, position_limited = 0.0, True
        elif (position > lim.position_max and target > 0.0) or (position < lim.position_min and target < 0.0):
            target, position_limited = 0.0, True
        if position_limited:
            # Refusing torque is a safety action: immediate, not rate-limited.
            self.counters.position_limited += 1
            self._last_output = 0.0
            return SafetyOutput(0.0, torque_clamped=clamped, position_limited=True)
        max_step = lim.torque_rate_limit * dt
        step = target - self._last_output
        rate_limited = abs(step) > max_step + 1e-12  # tolerance: float round-off of the bound
        if rate_limited:
            target = self._last_output + math.copysign(max_step, step)
            self.counters.rate_limited += 1
        self._last_output = target
        return SafetyOutput(target, torque_clamped=clamped, position_limited=position_limited,
                            rate_limited=rate_limited)
