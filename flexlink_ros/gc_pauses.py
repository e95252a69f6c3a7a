"""Python's cyclic garbage collector in a loop process: keep its pauses short, and count them.

A full (generation 2) collection walks every tracked object. A node process holds 80 000-96 000
of them after start-up (numpy, scipy, rclpy, the model), and one full collection took 29-34 ms:
thirty missed periods at 1 kHz. :func:`freeze_startup_objects` moves everything that exists at
that moment into the permanent generation (``gc.freeze``), so later collections only walk what
the loop itself allocated; the loop allocates little that survives (a few dozen collections of
the young generations a minute, ~0.1 ms each). Objects frozen are never collected; cycles made
during start-up are garbage the process keeps, a one-off cost.

:func:`pause_summary` gives what the collector cost since then, for the nodes' diagnostics, so
a pause that shows as a late period can be told apart from the middleware's.
"""
from __future__ import annotations

import gc
import time

__all__ = ["freeze_startup_objects", "pause_summary"]


class _PauseCounter:
    """Collections per generation and the longest pause, from ``gc.callbacks``."""

    def __init__(self):
        self.started: dict[int, float] = {}
        self.collections = [0, 0, 0]
        self.worst_s = 0.0
        self.frozen = 0              # objects moved to the permanent generation at start-up

    def __call__(self, phase: str, info: dict) -> None:
        # Called by the interpreter around every collection, in the collecting thread.
        generation = info["generation"]
        if phase == "start":
            self.started[generation] = time.perf_counter()
        elif generation in self.started:
            self.worst_s = max(self.worst_s, time.perf_counter() - self.started.pop(generation))
            self.collections[generation] += 1


_counter = _PauseCounter()


def freeze_startup_objects() -> None:
    """Collect once, freeze what is left, and start counting pauses (idempotent)."""
    gc.collect()
    gc.freeze()
    # Counted once, here: gc.get_freeze_count() walks the whole permanent generation. Called
    # for every diagnostics status, it held the GIL for 1.6-5.4 ms each time, and the composed
    # loop lost 3 % of its ticks (docs/notes/realtime-setup-is-opt-in-per-process.md, section 0).
    _counter.frozen = gc.get_freeze_count()
    if _counter not in gc.callbacks:
        gc.callbacks.append(_counter)


def pause_summary() -> dict[str, str]:
    """Collections per generation and the longest pause since :func:`freeze_startup_objects`."""
    return {"gc_collections": "/".join(map(str, _counter.collections)),
            "gc_pause_max_ms": f"{_counter.worst_s * 1e3:.3f}",
            "gc_frozen_objects": str(_counter.frozen)}
