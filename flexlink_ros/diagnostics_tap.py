"""A listener on ``/diagnostics`` that keeps the latest status of one node (tests, benches, tools).

Every node publishes one ``DiagnosticStatus`` about once a second, named by its fully qualified
node name. :class:`DiagnosticsTap` subscribes on a node you own and keeps, for the node it taps,
the latest key/values, level and message (and optionally every status), behind a lock so the
executor may spin on another thread. Keys: :mod:`flexlink_ros.diagnostics_keys`.

rclpy is imported when a tap is created, so importing this module costs nothing.

Examples
--------
>>> tap = DiagnosticsTap(probe_node, "sim_node")            # doctest: +SKIP
>>> spin_until(lambda: tap.count(SimNode.COMMANDS) >= 10)   # doctest: +SKIP
"""
from __future__ import annotations

import math
import threading
import time
from typing import Callable

from .diagnostics_keys import status_matches

__all__ = ["DiagnosticsTap", "level_of", "diagnostics_topic_of"]


def diagnostics_topic_of(node, node_name: str) -> str:
    """Where ``node_name`` publishes its statuses: a node in a namespace on the namespace's
    ``diagnostics`` (flexlink_ros.node_main), a root node on ``/diagnostics``. A qualified name
    (``/rig1/sim_node``) says its namespace; a bare one is taken to share ``node``'s."""
    from flexlink_common import topics
    if node_name.startswith("/"):
        namespace = node_name.rsplit("/", 1)[0]
    else:
        namespace = node.get_namespace().rstrip("/")
    return f"{namespace}{topics.DIAGNOSTICS}" if namespace else topics.DIAGNOSTICS


def level_of(status) -> int:
    """A ``DiagnosticStatus.level`` as an int (rclpy gives it as a one-byte ``bytes``)."""
    level = status.level
    return int.from_bytes(level, "little") if isinstance(level, (bytes, bytearray)) else int(level)


class DiagnosticsTap:
    """The latest ``diagnostics`` status of one node, as seen by ``node``.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that subscribes (its executor must spin for the tap to update).
    node_name : str
        The tapped node: a bare name (``"sim_node"``) is that node in ``node``'s namespace, a
        qualified one (``"/rig1/sim_node"``) in its own (each namespace has its diagnostics
        topic: :func:`diagnostics_topic_of`).
    history : bool
        Also keep every status received, in order, as ``(t, level, message, values)`` with
        ``t`` the ``time.monotonic()`` of its arrival.
    on_status : callable, optional
        Called on the executor thread with ``(level, message, values)`` after each status.
    """

    def __init__(self, node, node_name: str, history: bool = False,
                 on_status: Callable[[int, str, dict], None] | None = None):
        from diagnostic_msgs.msg import DiagnosticArray

        from flexlink_ros import qos
        from flexlink_common import topics

        if not node_name or not isinstance(node_name, str):
            raise ValueError(f"node_name must be a non-empty node name, got {node_name!r}")
        self.node_name = node_name
        self._lock = threading.Lock()
        self._values: dict[str, str] = {}
        self._level: int | None = None
        self._message = ""
        self._received = 0
        self._history: list[tuple[float, int, str, dict]] | None = [] if history else None
        self._on_status = on_status
        self.subscription = node.create_subscription(
            DiagnosticArray, diagnostics_topic_of(node, node_name), self._on_array, qos.DIAGNOSTICS)

    def _on_array(self, msg) -> None:
        for status in msg.status:
            if not status_matches(status.name, self.node_name):
                continue
            values = {kv.key: kv.value for kv in status.values}
            level = level_of(status)
            with self._lock:
                self._values, self._level, self._message = values, level, status.message
                self._received += 1
                if self._history is not None:
                    self._history.append((time.monotonic(), level, status.message, values))
            if self._on_status is not None:
                self._on_status(level, status.message, values)

    # ------------------------------------------------------------------ reading
    @property
    def received(self) -> int:
        """How many statuses of the tapped node arrived."""
        with self._lock:
            return self._received

    @property
    def values(self) -> dict[str, str]:
        """A copy of the latest key/values (empty before the first status)."""
        with self._lock:
            return dict(self._values)

    @property
    def level(self) -> int | None:
        """The latest level (``flexlink_plant.loop_statistics.OK`` / ``WARN`` / ``ERROR``), or None."""
        with self._lock:
            return self._level

    @property
    def message(self) -> str:
        with self._lock:
            return self._message

    @property
    def history(self) -> list[tuple[float, int, str, dict]]:
        """Every status so far as ``(t, level, message, values)`` (needs ``history=True``)."""
        if self._history is None:
            raise RuntimeError("this tap keeps no history: create it with history=True")
        with self._lock:
            return list(self._history)

    def __getitem__(self, key: str) -> str:
        with self._lock:
            if key not in self._values:
                raise KeyError(f"{self.node_name} has not published {key!r} "
                               f"(latest keys: {sorted(self._values)})")
            return self._values[key]

    def __contains__(self, key: str) -> bool:
        with self._lock:
            return key in self._values

    def __repr__(self) -> str:
        with self._lock:
            return (f"DiagnosticsTap({self.node_name!r}, received={self._received}, "
                    f"level={self._level}, message={self._message!r}, values={self._values})")

    def get(self, key: str, default: str | None = None) -> str | None:
        """The latest value of ``key`` as published (a string), or ``default``."""
        with self._lock:
            return self._values.get(key, default)

    def number(self, key: str) -> float:
        """The latest value of ``key`` as a float; NaN while absent."""
        value = self.get(key)
        return math.nan if value is None else float(value)

    def count(self, key: str) -> int:
        """The latest value of a counter ``key`` as an int; 0 while absent (nothing counted)."""
        value = self.get(key)
        return 0 if value is None else int(float(value))
