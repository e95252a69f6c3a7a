"""foxglove_node: the rig's topics, its URDF and its transforms, live in the Foxglove app.

A Foxglove WebSocket server (the ``foxglove-sdk`` package, the optional ``foxglove`` extra) on
``host``:``port`` (default ``127.0.0.1:8765``, the app's default; port 0: any free port, read it
from the ``~/ready`` status). One channel per topic of
:data:`flexlink_bringup.live_view.LIVE_TOPICS`, named as the topic resolves in the node's
namespace (``/rig1/joint_states``; ``/tf``, ``/tf_static`` shared), with schema encoding
``ros2msg`` (the message definition) and message encoding ``cdr``: the node forwards the CDR
bytes DDS delivered, never decoding or re-encoding them (what foxglove_bridge does; the app
decodes them from the schema). What a client gets:

- the sample-rate streams (``joint_states``, ``estimated_state``, ...): the newest message at
  each tick, ``publish_rate`` times a second of wall clock (a viewer draws at tens of Hz; a
  bag has every sample), each message DDS delivered at most once (a sample the lock-step sim
  publishes again with its stamp is a message of its own);
- ``reference``, ``/diagnostics``, ``/tf``: every message;
- ``robot_description``, ``/tf_static``, ``reference_trajectory`` (latched in ROS): the last one
  again when a client subscribes later, as a transient-local subscriber would get it;
- in a namespace, from the shared ``/tf`` and ``/tf_static`` only the transforms whose frames
  carry the rig's prefix (``rig1/``), as the recorder keeps them: each rig's view shows its own
  frames;
- each message's time is the node's clock (sim time in lock-step, where the node runs with
  ``use_sim_time``, else the wall clock), the clock of the messages' own stamps, and the server
  sends that time each tick (the ``time`` capability), so the app's current time follows the rig.

Off the loop: its own process, nothing in the loop reads it, and its subscriptions are never
spun (as visualizer_node's): each tick takes what arrived, so its work follows the tick rate,
not the 1 kHz samples. A channel has its ROS subscription only while a client is subscribed to
it (the latched ones always, to hold their last message), so a server nobody watches adds no
reader to the 1 kHz topics. A port that is taken, a host that is not this machine's, or a missing
``foxglove-sdk`` stop the node at start-up with exit code 2 and the reason.
"""
from __future__ import annotations

import functools
import importlib
import threading

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from flexlink_common import topics
from flexlink_plant.loop_statistics import OK
from flexlink_ros.diagnostics import DiagnosticsPublisher
from flexlink_ros.node_main import run
from flexlink_ros.params import DIAGNOSTICS_PERIOD, ParameterSpec, declare_parameters
from flexlink_ros.readiness import announce_ready

from .live_view import (DEFAULT_HOST, DEFAULT_PORT, LIVE_TOPICS, MESSAGE_ENCODING, SCHEMA_ENCODING,
                        foxglove_missing, messages_to_send, port_problem, ros2msg_schema)
from .recorder_node import frames_carry

__all__ = ["FoxgloveNode", "PARAMETERS", "main"]

PARAMETERS = [
    ParameterSpec("port", DEFAULT_PORT, "TCP port of the Foxglove WebSocket server (0: any free "
                  "port, announced in ~/ready)", min_value=0, max_value=65535, read_only=True),
    ParameterSpec("host", DEFAULT_HOST, "address the server listens on (127.0.0.1: this machine "
                  "only; 0.0.0.0: every interface, with no authentication)", read_only=True),
    ParameterSpec("publish_rate", 50.0, "ticks per second [Hz] (wall clock): each forwards the "
                  "newest message of every sample-rate topic and all of the sparse ones",
                  min_value=1.0, max_value=1000.0, read_only=True),
    DIAGNOSTICS_PERIOD,
]

#: Subscription depth: one for the streams (the newest is what is forwarded), room for a
#: tick's worth of the sparse topics (/tf at the display rate of several rigs, one status per
#: node per second), and the latched ones of every publisher (one per rig on /tf_static).
_DEPTH_NEWEST, _DEPTH_EVERY, _DEPTH_LATCHED = 1, 100, 10


def _message_class(msgtype: str):
    """The rclpy message class of ``"pkg/msg/Name"``."""
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _subscription_qos(topic) -> QoSProfile:
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if topic.latched else DurabilityPolicy.VOLATILE)
    depth = (_DEPTH_LATCHED if topic.latched else
             _DEPTH_EVERY if topic.every_message else _DEPTH_NEWEST)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


class _Forward:
    """One topic's channel, its subscription while it has one, and what went through them."""

    def __init__(self, topic, channel, inbox, keep=None):
        self.topic = topic
        self.channel = channel
        self._inbox = inbox
        self.subscription = None
        self.keep = keep              # None, or a filter of the CDR bytes (the rig's frames)
        self.last = None              # the latched topics' last message, for late subscribers
        self.forwarded = 0
        self.not_this_rig = 0         # messages ``keep`` refused (another rig's transforms)

    def subscribe(self, wanted: bool) -> None:
        """Have a ROS subscription exactly while ``wanted``."""
        if wanted and self.subscription is None:
            self.subscription = self._inbox.create_subscription(
                _message_class(self.topic.msgtype), self.topic.name, lambda _m: None,
                _subscription_qos(self.topic), raw=True)
        elif not wanted and self.subscription is not None:
            self._inbox.destroy_subscription(self.subscription)
            self.subscription = None

    def take_all(self) -> list[bytes]:
        """What arrived since the last tick (at most the subscription's depth), oldest first."""
        sub = self.subscription
        if sub is None:
            return []
        taken = []
        with sub.handle:
            while (item := sub.handle.take_message(sub.msg_type, True)) is not None:
                taken.append(item[0])
        if self.keep is not None:
            kept = [cdr for cdr in taken if self.keep(cdr)]
            self.not_this_rig += len(taken) - len(kept)
            taken = kept
        return taken


class _Subscribers:
    """The server's subscribe / unsubscribe callbacks (on its own thread): the clients
    subscribed per channel, and the channels subscribed to since the last tick (which sends a
    latched one's kept message again)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._count: dict[int, int] = {}
        self._subscribed: set[int] = set()

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self._count[channel.id] = self._count.get(channel.id, 0) + 1
            self._subscribed.add(channel.id)

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            self._count[channel.id] = self._count.get(channel.id, 0) - 1

    @property
    def count(self) -> int:
        with self._lock:
            return sum(self._count.values())

    def take(self) -> tuple[dict[int, int], set[int]]:
        """(clients per channel, channels subscribed to since the last call)."""
        with self._lock:
            subscribed, self._subscribed = self._subscribed, set()
            return dict(self._count), subscribed


class FoxgloveNode(Node):
    """A Foxglove WebSocket server fed with the rig's topics (see the module docstring)."""

    def __init__(self, **node_kwargs):
        super().__init__("foxglove_node", **node_kwargs)
        p = declare_parameters(self, PARAMETERS)
        self.exit_code = None
        self._server = None
        problem = foxglove_missing() or port_problem(p["host"], p["port"])
        if problem:
            raise OSError(problem)
        import foxglove
        from foxglove.websocket import Capability

        self._fox_context = foxglove.Context()
        # The subscriptions live on a second node that no executor spins (visualizer_node's
        # pattern): no callback per message; each tick takes what arrived, raw.
        self._inbox = Node(f"{self.get_name()}_inbox", namespace=self.get_namespace(),
                           context=self.context, start_parameter_services=False)
        prefix = topics.frame_prefix_of(self.get_namespace())
        self._forwards = []
        for topic in LIVE_TOPICS:
            channel = foxglove.Channel(
                self.resolve_topic_name(topic.name), message_encoding=MESSAGE_ENCODING,
                schema=foxglove.Schema(name=topic.msgtype, encoding=SCHEMA_ENCODING,
                                       data=ros2msg_schema(topic.msgtype).encode()),
                context=self._fox_context)
            keep = (functools.partial(frames_carry, prefix)
                    if prefix and topic.name in (topics.TF, topics.TF_STATIC) else None)
            fw = _Forward(topic, channel, self._inbox, keep)
            # The latched topics are subscribed from the start (sparse: cheap), to hold their
            # last message for any client; the others only while a client watches them, so a
            # server nobody watches costs the rig's publishers no extra reader.
            fw.subscribe(topic.latched)
            self._forwards.append(fw)
        self._subscribers = _Subscribers()
        try:
            self._server = foxglove.start_server(
                name=f"flexlink {self.get_namespace()}", host=p["host"], port=p["port"],
                capabilities=[Capability.Time], server_listener=self._subscribers,
                context=self._fox_context)
        except RuntimeError as exc:      # the SDK's error (a race for the port since the probe)
            raise OSError(f"cannot start the Foxglove server on {p['host']}:{p['port']}: "
                          f"{exc}") from None
        self.port = self._server.port
        self.url = f"ws://{p['host']}:{self.port}"
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(1.0 / p["publish_rate"], self._tick, clock=wall)
        self._diagnostics = DiagnosticsPublisher(self, self._status,
                                                 p[DIAGNOSTICS_PERIOD.name],
                                                 hardware_id=f"foxglove server {self.url}")
        self.get_logger().info(f"Foxglove server on {self.url} ({len(self._forwards)} channels); "
                               "in the Foxglove app: Open connection, Foxglove WebSocket, "
                               f"{self.url}")
        announce_ready(self, port=self.port, url=self.url)

    def _tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        clients, subscribed = self._subscribers.take()
        for fw in self._forwards:
            fw.subscribe(fw.topic.latched or clients.get(fw.channel.id(), 0) > 0)
            taken, fw.last = messages_to_send(fw.topic, fw.take_all(), fw.last,
                                              fw.channel.id() in subscribed)
            if taken and fw.channel.has_sinks():
                for cdr in taken:
                    fw.channel.log(cdr, log_time=now_ns)
                fw.forwarded += len(taken)
        self._server.broadcast_time(now_ns)

    def _status(self):
        values = {f"forwarded.{fw.channel.topic()}": fw.forwarded for fw in self._forwards}
        values.update({f"not_this_rig.{fw.channel.topic()}": fw.not_this_rig
                       for fw in self._forwards if fw.keep is not None})
        values.update(port=self.port, subscriptions=self._subscribers.count)
        return OK, f"serving {self.url}", values

    def on_shutdown(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None

    def destroy_node(self):
        if getattr(self, "_inbox", None) is not None:
            self._inbox.destroy_node()
        super().destroy_node()


def main(args=None) -> int:
    return run(FoxgloveNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
