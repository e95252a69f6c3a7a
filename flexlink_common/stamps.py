"""Header stamps: nanoseconds <-> ``(sec, nanosec)`` <-> seconds, one way for every reader."""
from __future__ import annotations

__all__ = ["split_stamp_ns", "stamp_seconds", "stamp_ns_seconds", "split_stamp_seconds"]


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


def split_stamp_seconds(stamp: float) -> tuple[int, int]:
    """A stamp [s] as a header's ``(sec, nanosec)`` that :func:`stamp_seconds` reads back as the
    same float, bit for bit (a message re-stamped from a float, e.g. the estimate of a sample,
    then pairs with the sample exactly).

    Raises
    ------
    ValueError
        ``stamp`` negative, not finite or past 2**31 s (a header's ``int32 sec``). 2**31 itself
        is allowed: it is the float of the headers closest below it, e.g. ``(2**31 - 1,
        999_999_999)`` (the float's spacing there is 477 ns).

    A float that is no header's stamp (not made by :func:`stamp_seconds`) gets the nearest
    nanosecond.
    """
    if not (stamp >= 0.0 and stamp <= 2.0 ** 31):
        raise ValueError(f"stamp must be a finite time in [0, 2**31] s, got {stamp!r}")
    # The whole seconds apart first: stamp * 1e9 is a float of ~1e17-2e18 whose spacing is
    # 16-256 ns (a wall-clock stamp, ~1.8e9 s, or a sim time past ~1e8 s), so its rounding missed
    # the stamp's nanosecond by up to 128 and the neighbours below did not reach it. stamp - sec
    # is exact (sec is a multiple of the stamp's spacing, which is at most 1 s below 2**31), and
    # the fraction's product misses by well under a nanosecond.
    sec = int(stamp)
    nearest = sec * 1_000_000_000 + round((stamp - sec) * 1e9)
    # Rounding the fraction can still miss by a nanosecond; the neighbours cover that.
    for ns in (nearest, nearest - 1, nearest + 1):
        sec, nanosec = split_stamp_ns(ns)
        if 0 <= ns < 2 ** 31 * 1_000_000_000 and stamp_seconds(sec, nanosec) == stamp:
            return sec, nanosec
    return split_stamp_ns(nearest)      # a float between two stamps: the nearest nanosecond
