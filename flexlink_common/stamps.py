"""Header stamps: nanoseconds <-> ``(sec, nanosec)`` <-> seconds, one way for every reader."""
from __future__ import annotations

__all__ = ["split_stamp_ns", "stamp_seconds", "stamp_ns_seconds"]


def split_stamp_ns(stamp_ns: int) -> tuple[int, int]:
    """A stamp [ns] as a header's ``(sec, nanosec)``."""
    return stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000


def stamp_seconds(sec: int, nanosec: int) -> float:
    """A header stamp in seconds, as every subscriber reads it (and the offline run, so both
    look set-points up at the same float)."""
    return sec + 1e-9 * nanosec


def stamp_ns_seconds(stamp_ns: int) -> float:
    """A stamp [ns] in seconds as a subscriber reads its header: ``stamp_seconds(*split_stamp_ns(
    stamp_ns))`` in one call (the offline run converts every sample)."""
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return sec + 1e-9 * nanosec
