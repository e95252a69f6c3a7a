"""The ways a benchmark process can run its rclpy callbacks, behind one small interface.

``spin(node, kind, until)`` runs the callbacks of ``node`` with

``single``
    ``rclpy.executors.SingleThreadedExecutor`` (the rclpy default),
``events``
    ``rclpy.experimental.EventsExecutor`` (Jazzy's C++ event queue executor),
``waitset``
    a dedicated loop on a raw rcl wait set: wait, ``take_message``, call the subscription's
    callback, with no executor (no tasks, no generator machinery). This is what
    ``rclpy.wait_for_message`` does once, kept alive across messages. Only subscriptions are
    served (timers are not), so a node run this way paces itself with :class:`WaitSetLoop`.

``until`` is a zero-argument callable; the spin returns soon after it becomes true (checked at
least every ``poll_s``) or when the context shuts down (SIGINT).
"""
from __future__ import annotations

import time
from typing import Callable, Optional

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition
from rclpy.task import Future

__all__ = ["EXECUTOR_KINDS", "make_executor", "spin", "WaitSetLoop"]

EXECUTOR_KINDS = ("single", "events", "waitset")


def make_executor(kind: str):
    """A fresh rclpy executor of ``kind`` ('single' or 'events')."""
    if kind == "single":
        return SingleThreadedExecutor()
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    raise ValueError(f"executor kind must be one of 'single', 'events' for an rclpy executor, got {kind!r}")


class WaitSetLoop:
    """A dedicated loop over a raw rcl wait set for the subscriptions of one node.

    ``run_once(timeout_s)`` waits at most ``timeout_s`` (None: forever) and calls the callbacks of
    every subscription that has data, taking all queued messages. Returns False once the context
    was shut down (SIGINT).
    """

    def __init__(self, node: Node):
        self.node = node
        self.subs = list(node.subscriptions)
        if not self.subs:
            raise ValueError("WaitSetLoop needs a node with at least one subscription")
        ctx = node.context
        self._sigint_gc = SignalHandlerGuardCondition(context=ctx)
        self._ws = _rclpy.WaitSet(len(self.subs), 1, 0, 0, 0, 0, ctx.handle)
        self._by_ptr = {s.handle.pointer: s for s in self.subs}

    def run_once(self, timeout_s: Optional[float]) -> bool:
        ws = self._ws
        ws.clear_entities()
        for s in self.subs:
            ws.add_subscription(s.handle)
        ws.add_guard_condition(self._sigint_gc.handle)
        ws.wait(-1 if timeout_s is None else max(int(timeout_s * 1e9), 0))
        if ws.get_ready_entities("guard_condition"):
            return False
        for ptr in ws.get_ready_entities("subscription"):
            s = self._by_ptr[ptr]
            while True:
                got = s.handle.take_message(s.msg_type, s.raw)
                if got is None:
                    break
                s.callback(got[0])
        return rclpy.ok(context=self.node.context)


def spin(node: Node, kind: str, until: Callable[[], bool], poll_s: float = 0.05,
         on_idle: Optional[Callable[[], None]] = None) -> None:
    """Run ``node``'s callbacks with executor ``kind`` until ``until()`` is true or SIGINT.

    Freezes the start-up objects and applies ``FLEXLINK_RT_PRIORITY`` / ``FLEXLINK_CPUS`` as
    the nodes' ``node_main`` does, so a bench's own processes (relays, ping/pong) run like the
    nodes.
    """
    from flexlink_ros.gc_pauses import freeze_startup_objects
    from flexlink_plant.realtime import apply_realtime, request_from_environment

    if kind not in EXECUTOR_KINDS:
        raise ValueError(f"executor kind must be one of {EXECUTOR_KINDS}, got {kind!r}")
    freeze_startup_objects()
    outcome = apply_realtime(request_from_environment())
    if not outcome.ok:
        raise RuntimeError("; ".join(outcome.errors))
    try:
        if kind == "waitset":
            loop = WaitSetLoop(node)
            while not until():
                if not loop.run_once(poll_s):
                    break
            return
        ex = make_executor(kind)
        # A short timer wakes the executor to check ``until``. Order and timeout matter: with the
        # timer added after add_node and a timeout-less spin_until_future_complete, the Jazzy
        # 7.1.6 EventsExecutor busy-spun, never ran the subscription and ignored SIGTERM (seen
        # here); timer first, then add_node, then spins with a timeout works.
        done = Future()

        def check() -> None:
            if until() and not done.done():
                done.set_result(True)

        check_timer = node.create_timer(poll_s, check)
        ex.add_node(node)
        try:
            while not done.done() and rclpy.ok(context=node.context):
                ex.spin_until_future_complete(done, timeout_sec=1.0)
        finally:
            ex.shutdown()
            node.destroy_timer(check_timer)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def sleep_until(t_deadline: float) -> None:
    """Sleep until ``time.perf_counter() >= t_deadline`` (absolute), via ``time.sleep``."""
    dt = t_deadline - time.perf_counter()
    if dt > 0:
        time.sleep(dt)
