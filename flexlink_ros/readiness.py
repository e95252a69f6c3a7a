"""Readiness: each node says once, on a latched topic, that it is ready.

The contract (docs/ros.md):

- topic ``~/ready`` (the node's private name, e.g. ``/rig1/estimator_node/ready``), type
  ``diagnostic_msgs/msg/DiagnosticStatus``, QoS reliable, transient-local, depth 1: a subscriber
  that comes later still gets it, as with ``robot_description``;
- published exactly once per process, when the node can do its job (its inputs matched, its
  loop able to start); what "ready" means per node is in docs/nodes.md;
- the status: ``level`` OK, ``name`` the node's fully qualified name, ``message`` ``"ready"``,
  ``values`` the key ``pid`` (the publishing process, so a supervisor can tell its child's status
  from one left by an earlier process of the same name) plus what the node adds.

A process that is not a node (the UDP device emulator, the device edge) says it is ready by
writing a small JSON file (:mod:`flexlink_common.ready_file`).

The human log lines ("... ready") stay for people; nothing waits on them. ``rclpy`` is imported
only by the functions that need it.
"""
from __future__ import annotations

import os
import threading
from typing import Mapping

from flexlink_common.ready_file import PID_KEY

__all__ = ["READY_TOPIC", "READY_TYPE", "PROCESS_TOPIC", "ready_qos", "ready_topic_of",
           "announce_ready", "announce_process", "status_values", "ReadinessListener"]

READY_TOPIC = "~/ready"
#: Latched like ``~/ready``, but published by every managed node as it is made (before any
#: transition): which process carries the name, so a lifecycle client can tell the node it
#: started from another of the same name before it asks for a transition.
PROCESS_TOPIC = "~/process"
READY_TYPE = "diagnostic_msgs/msg/DiagnosticStatus"

_PUBLISHER_ATTRIBUTE = "_flexlink_ready_publisher"


def ready_qos():
    """Reliable, transient-local, keep last 1: the one status reaches late subscribers."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def ready_topic_of(node_name: str, namespace: str | None = None, topic: str = "ready") -> str:
    """The absolute readiness topic of node ``node_name`` in ``namespace`` (None or "": root);
    ``topic="process"``: its :data:`PROCESS_TOPIC`.

    >>> ready_topic_of("estimator_node", "rig1")
    '/rig1/estimator_node/ready'
    """
    ns = "/" + namespace.strip("/") if namespace and namespace.strip("/") else ""
    return f"{ns}/{node_name}/{topic}"


def announce_process(node, **details) -> None:
    """Publish, latched on :data:`PROCESS_TOPIC`, that process ``os.getpid()`` carries
    ``node`` (message ``"process"``, values ``pid`` and ``details``); the node keeps the
    publisher, and a later call replaces the status."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    publisher = getattr(node, "_flexlink_process_publisher", None)
    if publisher is None:
        publisher = node.create_publisher(DiagnosticStatus, PROCESS_TOPIC, ready_qos())
        node._flexlink_process_publisher = publisher
    values = {PID_KEY: os.getpid(), **details}
    publisher.publish(DiagnosticStatus(
        level=DiagnosticStatus.OK, name=node.get_fully_qualified_name(), message="process",
        values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()]))


def announce_ready(node, **details) -> bool:
    """Publish ``node``'s readiness on ``~/ready``, the first time only.

    Parameters
    ----------
    node : rclpy.node.Node
        The node; it keeps the publisher, so the latched status lives as long as the node.
    **details
        Extra key-values of the status (written with ``str``).

    Returns
    -------
    bool
        True if this call published it, False if the node had announced already.
    """
    if getattr(node, _PUBLISHER_ATTRIBUTE, None) is not None:
        return False
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    publisher = node.create_publisher(DiagnosticStatus, READY_TOPIC, ready_qos())
    setattr(node, _PUBLISHER_ATTRIBUTE, publisher)
    values = {PID_KEY: os.getpid(), **details}
    publisher.publish(DiagnosticStatus(
        level=DiagnosticStatus.OK, name=node.get_fully_qualified_name(), message="ready",
        values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()]))
    return True


def status_values(msg) -> dict[str, str]:
    """The key-values of a readiness status as a dict."""
    return {kv.key: kv.value for kv in msg.values}


class ReadinessListener:
    """Subscribes the readiness topics of named nodes, in its own context and spinning thread.

    For a process that is not itself a node (the bring-up's supervisor). Every status received
    is kept; :meth:`status` answers with the one from a given process.

    Parameters
    ----------
    namespace : str, optional
        The namespace of the nodes (``flexlink-bringup --namespace``).
    """

    def __init__(self, namespace: str | None = None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.namespace = namespace
        self._context = rclpy.Context()
        rclpy.init(context=self._context)
        # One per supervisor process: two bring-ups (two rigs) must not make two nodes of one
        # name, so the name carries the pid, and the node sits in the rig's namespace.
        self._node = Node(f"flexlink_readiness_listener_{os.getpid()}", context=self._context,
                          namespace="/" + (namespace or "").strip("/"),
                          start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)
        #: The node, spun by this listener's thread: more clients may live on it (the
        #: bring-up's lifecycle clients, flexlink_bringup.lifecycle_manager).
        self.node = self._node
        self._lock = threading.Lock()
        self._received: dict[str, list[dict[str, str]]] = {}
        self._subscriptions: dict = {}
        self._processes: dict[str, dict[int, dict]] = {}    # name -> pid -> latest values
        self._thread = threading.Thread(target=self._spin, daemon=True, name="readiness")
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException
        try:
            while self._context.ok():
                self._executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass

    def watch(self, node_name: str) -> None:
        """Subscribe the readiness of ``node_name`` (once per name)."""
        from diagnostic_msgs.msg import DiagnosticStatus
        with self._lock:
            if node_name in self._subscriptions:
                return
            self._received[node_name] = []
            self._subscriptions[node_name] = self._node.create_subscription(
                DiagnosticStatus, ready_topic_of(node_name, self.namespace),
                lambda msg, name=node_name: self._on_status(name, msg), ready_qos())

    def watch_process(self, node_name: str) -> None:
        """Subscribe :data:`PROCESS_TOPIC` of ``node_name``: :meth:`process_pids` (once per name)."""
        from diagnostic_msgs.msg import DiagnosticStatus
        with self._lock:
            if node_name in self._processes:
                return
            self._processes[node_name] = {}
            self._subscriptions[("process", node_name)] = self._node.create_subscription(
                DiagnosticStatus, ready_topic_of(node_name, self.namespace, "process"),
                lambda msg, name=node_name: self._on_process(name, msg), ready_qos())

    def _on_process(self, name: str, msg) -> None:
        values = status_values(msg)
        pid = values.get(PID_KEY, "")
        with self._lock:
            if pid.isdigit():
                self._processes[name][int(pid)] = values

    def process_pids(self, node_name: str) -> list[int]:
        """The pids that announced they carry ``node_name`` (:func:`announce_process`)."""
        with self._lock:
            return list(self._processes.get(node_name, {}))

    def process_values(self, node_name: str, pid: int) -> dict[str, str]:
        """The latest :func:`announce_process` values of ``node_name`` from process ``pid``."""
        with self._lock:
            return dict(self._processes.get(node_name, {}).get(pid, {}))

    def _on_status(self, name: str, msg) -> None:
        with self._lock:
            self._received[name].append(status_values(msg))

    def status(self, node_name: str, pid: int | None = None) -> Mapping[str, str] | None:
        """The readiness values of ``node_name`` (from process ``pid`` if given), or None."""
        with self._lock:
            for values in self._received.get(node_name, ()):
                if pid is None or values.get(PID_KEY) == str(pid):
                    return dict(values)
        return None

    def received(self, node_name: str) -> list[dict[str, str]]:
        """Every readiness status of ``node_name`` received so far (oldest first)."""
        with self._lock:
            return [dict(v) for v in self._received.get(node_name, ())]

    def close(self) -> None:
        self._context.try_shutdown()
        self._thread.join(5.0)
        self._executor.shutdown(timeout_sec=1.0)
        self._node.destroy_node()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
