"""What both plants share between a torque command and the actuator: one safety path.

``sim_node`` and ``hw_bridge_node`` each run a loop over their own device (the simulated rig, or
a UDP / NI-DAQmx driver), but every command passes the same :class:`PlantSafety`, so a command
means the same thing to both:

- :class:`~flexlink_plant.stale_command.StaleCommandGate`: after a stall, commands published before
  the loop resumed are discarded, and after a watchdog trip those published before the trip
  (counted as ``rejected_stale``);
- :class:`~flexlink_plant.safety.SafetySupervisor`: NaN/Inf and values beyond
  ``command_reject_limit`` rejected and counted, values inside clamped to the actuator limit,
  the torque-rate limit, the watchdog, soft position limits, and the latched stop (e-stop and
  faults) that only a successful reset releases;
- one diagnostics meaning (:meth:`PlantSafety.level`): ERROR while a stop is latched, WARN while
  the latest command was rejected (until a valid one arrives) or the watchdog holds the torque
  at zero, OK otherwise; and one set of counters (``safety.*``).

ROS-free: the nodes pass in the clocks and the message's source stamp.
"""
from __future__ import annotations

import dataclasses

from flexlink_plant.loop_statistics import ERROR, OK, WARN
from flexlink_plant.safety import CommandVerdict, SafetyLimits, SafetyOutput, SafetySupervisor
from flexlink_plant.stale_command import StaleCommandGate

__all__ = ["PlantSafety"]


class PlantSafety:
    """The safety path of a plant loop (see the module docstring).

    Parameters
    ----------
    limits : SafetyLimits
        Its ``watchdog_timeout`` is also the stall timeout of the stale-command rule.
    """

    def __init__(self, limits: SafetyLimits):
        self.supervisor = SafetySupervisor(limits)
        self.gate = StaleCommandGate(limits.watchdog_timeout)

    @property
    def limits(self) -> SafetyLimits:
        return self.supervisor.limits

    def set_watchdog_timeout(self, seconds: float) -> None:
        """Change the watchdog (and stall) timeout [s] of a running plant."""
        self.supervisor.limits = dataclasses.replace(self.limits, watchdog_timeout=float(seconds))
        self.gate.stall_timeout = self.limits.watchdog_timeout

    def take_command(self, torque, published_wall_ns: int | None, steady: float) -> CommandVerdict:
        """A command arrived at steady time ``steady`` [s], published at ``published_wall_ns``."""
        if not self.gate.admit(published_wall_ns, steady):
            return CommandVerdict(False, self.gate.last_discard)
        return self.supervisor.submit_command(torque, steady)

    def tick(self, steady: float, wall_ns: int) -> None:
        """The loop runs now (call once per period, before :meth:`output`): a period begins,
        for the stale-command rule and the rate limit."""
        self.gate.tick(steady, wall_ns)
        self.supervisor.begin_period()

    def output(self, position: float, steady: float, wall_ns: int | None = None) -> SafetyOutput:
        """The torque to apply, given the hub angle [rad] at steady time ``steady`` [s] (the
        supervisor's :meth:`~flexlink_plant.safety.SafetySupervisor.output`).

        ``wall_ns`` is the wall time now [ns], in real time: if the watchdog trips in this call,
        commands published before it are stale from now on. None (lock-step, where the
        watchdog never fires) skips that.
        """
        counters = self.supervisor.counters
        trips = counters.watchdog_trips
        out = self.supervisor.output(position, steady)
        if counters.watchdog_trips != trips and wall_ns is not None:   # it tripped just now
            self.gate.watchdog_tripped(wall_ns)
        return out

    def estop(self, reason: str = "e-stop service called") -> tuple[bool, str]:
        self.supervisor.trigger_estop(reason)
        return True, "e-stop latched: zero torque until reset_estop"

    def reset(self) -> tuple[bool, str]:
        return self.supervisor.reset_estop()

    def level(self, watchdog: bool = True) -> tuple[int, str]:
        """Diagnostics level and message from the safety path alone.

        ``watchdog=False`` where the watchdog does not apply (lock-step, or before the loop
        started).
        """
        s = self.supervisor
        if s.estop_latched:
            return ERROR, f"stop latched ({s.estop_reason}): zero torque until reset_estop"
        if s.present:
            return ERROR, f"zero torque: {s.fault}"
        if s.last_rejection:
            return WARN, f"torque_command rejected: {s.last_rejection}"
        if watchdog and s.watchdog_tripped:
            return WARN, (f"watchdog: no valid torque_command for more than "
                          f"{self.limits.watchdog_timeout * 1e3:.0f} ms: zero torque")
        return OK, "running"

    def key_values(self) -> dict:
        """The counters both plants report, as ``safety.*`` diagnostics values."""
        values = {f"safety.{k}": v for k, v in self.supervisor.counters.as_dict().items()}
        values["safety.rejected_stale"] = self.gate.discarded
        values["safety.stalls"] = self.gate.stalls
        return values
