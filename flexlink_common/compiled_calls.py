"""A numba kernel's compiled function for fixed argument types, called without its dispatcher.

Why: a call of a numba dispatcher resolves its arguments' types every time (for the 12-18
arguments of the closed loop's kernels, 0.2-0.9 us per call, each called every command). When
the caller's arguments cannot change type between calls (its own arrays, allocated once, and
floats it converted itself), it can call the compiled function for those types directly
(``Dispatcher.get_overload``, what numba hands a caller that holds a compiled function), or
the ahead-of-time function built for those types (`flexlink_common.kernels`), which needs no
numba at all.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

__all__ = ["compiled_for"]


def compiled_for(dispatcher: Any, args: Sequence[Any]) -> Callable:
    """The compiled function of ``dispatcher`` for the numba types of ``args``, or
    ``dispatcher`` itself when it has none for them (not compiled for them yet) or this numba
    has no ``get_overload``: a call then simply goes through the dispatcher.

    For a `flexlink_common.kernels.Kernel`, the ahead-of-time function built for those types
    comes first (numba is then not imported); numba's compiled function otherwise.

    The compiled function converts its arguments without checking their types: call it only
    with arguments of the types of ``args`` (for an array: its dtype, dimensions, layout and
    read-only flag).
    """
    ahead_of_time = getattr(dispatcher, "ahead_of_time", None)
    if ahead_of_time is not None:
        entry = ahead_of_time(args)
        if entry is not None:
            return entry
    try:
        import numba
        entry = dispatcher.get_overload(tuple(numba.typeof(a) for a in args))
    except (AttributeError, KeyError, TypeError, ValueError):
        return dispatcher
    return entry if callable(entry) else dispatcher
