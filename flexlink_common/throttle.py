"""``Throttle``: decide in Python, before anything is formatted, whether a repeated log goes out.

rclpy's own ``throttle_duration_sec`` is decided in C *after* rclpy has inspected the caller's
frame: a suppressed call still costs ~220 us (measured: 1000 throttled ``warning`` calls in
224 ms; a ``debug`` call below the level costs 0.8 us). Our nodes log throttled messages on
every sample while a fault lasts (a tripped watchdog, late estimates, missed deadlines), so a
1 kHz loop paid up to a fifth of a core for messages nobody saw, exactly when it was already
behind. Every throttled message of the nodes goes through this instead.
"""
from __future__ import annotations

import time

__all__ = ["Throttle"]


class Throttle:
    """``ready(key, period_s)`` is True at most once per ``period_s`` per key (steady clock)."""

    def __init__(self):
        self._next: dict[str, float] = {}

    def ready(self, key: str, period_s: float) -> bool:
        """True if a message under ``key`` may go out now (and then not for ``period_s``)."""
        now = time.monotonic()
        if now < self._next.get(key, 0.0):
            return False
        self._next[key] = now + period_s
        return True
