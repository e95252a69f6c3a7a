"""A subscription callback that gets the middleware's ``MessageInfo`` under either executor.

rclpy passes ``(msg, info)`` to a callback whose signature takes two arguments; ``info`` is a
dict with ``source_timestamp`` (ns of the publisher's system clock) and ``received_timestamp``.
Jazzy's ``rclpy.experimental.EventsExecutor`` (rclpy 7.1.6) decides the same way but calls the
callback with the ``(msg, info)`` tuple as *one* argument, so a plain two-argument method fails
there ("SystemError: null argument to internal routine"). :func:`with_message_info` wraps a
``fn(msg, info)`` so both calling conventions reach it as two arguments.
"""
from __future__ import annotations

import inspect
from typing import Callable

__all__ = ["with_message_info"]

_POS = inspect.Parameter.POSITIONAL_ONLY


class _WithMessageInfo:
    # What rclpy inspects to choose the (msg, info) calling convention.
    __signature__ = inspect.Signature([inspect.Parameter("msg", _POS),
                                       inspect.Parameter("info", _POS)])

    def __init__(self, fn: Callable):
        self._fn = fn

    def __call__(self, *args):
        if len(args) == 1:          # EventsExecutor: one (msg, info) tuple
            msg, info = args[0]
        else:
            msg, info = args
        return self._fn(msg, info)


def with_message_info(fn: Callable) -> Callable:
    """Wrap ``fn(msg, info)`` for ``create_subscription`` (``info``: the MessageInfo dict)."""
    return _WithMessageInfo(fn)
