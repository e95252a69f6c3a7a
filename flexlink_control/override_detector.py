"""Has the plant overridden our commands? (ROS-free)

The torque a plant reports as applied at a sample is one of the controller's recent commands:
the previous one in lock-step, an older one when a real-time plant applies commands late. An
applied torque that matches none of them, for ``persistence`` samples in a row, or that is
exactly zero at once, is the plant's watchdog, limits or e-stop. The controller must then
continue from the applied torque: adding its next increment to a torque that was never applied
is a jump when the plant hands control back.
"""
from __future__ import annotations

from collections import deque

__all__ = ["OverrideDetector"]


class OverrideDetector:
    """Compares applied torques with recent commands.

    Parameters
    ----------
    tolerance_nm : float
        An applied torque farther than this from each recent command is not ours [N m]. The
        bridge sends float32 over UDP: 1e-5 N m is far above its rounding at 10 N m (~5e-7) and
        far below any real override.
    recent : int
        How many of our last commands count as ours. A real-time plant on a loaded machine can
        apply a command several periods after its sample; 50 periods is the plants' 50 ms
        watchdog at 1 kHz, so a real override (which lasts longer) is still seen.
    persistence : int
        Consecutive unmatched samples before a nonzero mismatch counts as an override. A
        real-time plant limits the torque rate and applies an intermediate torque for a period
        or two on its way to our command; a watchdog, e-stop or limit lasts far longer.
    """

    def __init__(self, tolerance_nm: float = 1e-5, recent: int = 50, persistence: int = 5):
        if not tolerance_nm > 0 or recent < 2 or persistence < 1:
            raise ValueError(f"OverrideDetector: need tolerance_nm > 0, recent >= 2, "
                             f"persistence >= 1; got {tolerance_nm!r}, {recent!r}, {persistence!r}")
        self.tolerance_nm = float(tolerance_nm)
        self.persistence = int(persistence)
        self._commands: deque[float] = deque(maxlen=int(recent))
        self._unmatched = 0
        self.overrides = 0

    def commanded(self, torque: float) -> None:
        """Record a command we sent [N m]."""
        self._commands.append(float(torque))

    def check(self, applied: float) -> float | None:
        """The torque to continue from if ``applied`` [N m] shows an override, else None."""
        commands = self._commands
        if len(commands) < 2:
            return None
        # Newest first: the match is nearly always the newest command (tried before the loop:
        # this runs every sample) or the one before it.
        tolerance = self.tolerance_nm
        if abs(applied - commands[-1]) <= tolerance:
            self._unmatched = 0
            return None
        for c in reversed(commands):
            if abs(applied - c) <= tolerance:
                self._unmatched = 0
                return None
        self._unmatched += 1
        # Zero is what every override applies (watchdog, e-stop, disabled drive): taken at once.
        if applied == 0.0 or self._unmatched >= self.persistence:
            self._unmatched = 0
            self.overrides += 1
            return float(applied)
        return None
