"""recorder_node: records every topic of the rig to a rosbag2 (pure-Python ``rosbags``).

Usage::

    recorder_node [BAG_DIR] [--storage sqlite3|mcap] [--ros-args ...]

or the parameters ``bag_path``, ``storage``, ``commit_period``, ``record_clock``, ``discover``.

- Records the rig topics of :data:`flexlink_common.topics.RIG_TOPICS` (relative names, so in the
  node's namespace; ``/diagnostics`` too, which a namespaced node moves into its namespace:
  :mod:`flexlink_ros.node_main`) and, when someone publishes them, the
  display topics of :data:`flexlink_common.topics.DISPLAY_TOPICS` with ``raw=True`` and writes the CDR
  bytes as received, stamped with the node's clock at reception (sim time when
  ``use_sim_time``). In a namespace, ``/tf`` and ``/tf_static`` (shared by every rig, as tf2
  wants) keep only the messages whose every frame carries the rig's prefix (``rig1/``,
  :func:`flexlink_common.topics.frame_prefix_of`): each rig's bag holds its own
  frames.
- QoS follows what the publishers offer, as rosbag2's recorder does
  (``rosbag2_transport/qos.cpp``): reliability and history depth are those of
  :mod:`flexlink_ros.qos`, durability is TRANSIENT_LOCAL for transient-local publishers (our
  nodes, :func:`flexlink_ros.qos.publisher_profile`) and VOLATILE for volatile ones (a user's
  default-QoS tool). Why two subscriptions instead of one adapted after discovery: the rig
  topics are subscribed transient-local at start-up, before any publisher exists, so each of our
  publishers hands over its history (up to its depth) the moment it is matched, and nothing
  published before the match is lost (waiting for the ROS graph to show a publisher lost up to
  2.5 s of ``joint_states`` in the hardware bring-up). A transient-local reader cannot match a
  volatile writer, so a VOLATILE subscription is added beside it: from the start for the
  low-rate topics (``reference``, ``/diagnostics``), and within ``adapt_period`` of a volatile
  or best-effort publisher appearing on any other topic. A transient-local publisher matches
  both subscriptions; its messages are written once (the two copies are paired by their bytes;
  a message that only one subscription received is always written).
- The bag's ``offered_qos_profiles`` of a topic are the QoS profiles its publishers offer (from
  the ROS graph when the topic's first message arrives; a topic with no message gets those
  known when the bag is closed).
- When the first publisher of a rig topic is matched, the node logs
  ``matched /ns/topic (N publisher(s))`` (for people). Its readiness (``~/ready``,
  :mod:`flexlink_ros.readiness`) goes out once it records and every topic of ``ready_topics``
  has a matched publisher; the bring-up waits for it before it starts the plant.
- ``lifecycle_nodes`` (set by ``flexlink-bringup``): each managed node's ``transition_event``
  is subscribed at start-up, as the rig topics are; the bring-up's lifecycle manager asks a node
  to configure only once the node itself sees this subscription, so the bag has every transition.
- ``record_clock`` adds ``/clock`` (lock-step runs). ``discover`` adds, once a second, any other
  topic in the namespace whose type the bag writer knows (Jazzy's or ours; e.g. hardware-bridge extras),
  with durability and reliability adapted to its publishers.
- Commits sqlite every ``commit_period`` seconds (bounded loss on SIGKILL, see
  :mod:`flexlink_bringup.bag_writer`) and closes the bag on SIGINT/SIGTERM and in ``finally``.
- Publishes per-topic message counts on ``/diagnostics`` (``count./ns/topic``).
"""
from __future__ import annotations

import argparse
import collections
import functools
import sys
from typing import Callable

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from flexlink_ros import qos as rig_qos
from flexlink_common import topics
from flexlink_plant.loop_statistics import OK
from flexlink_ros.diagnostics import DiagnosticsPublisher
from flexlink_ros.node_main import run
from flexlink_ros.params import DIAGNOSTICS_PERIOD, ParameterSpec, declare_parameters
from flexlink_ros.readiness import announce_ready

from .bag_writer import STORAGES, RawBagWriter

__all__ = ["RecorderNode", "main", "bag_qos", "frames_carry"]

PARAMETERS = [
    ParameterSpec("bag_path", "", "directory of the new bag (must not exist)", read_only=True),
    ParameterSpec("storage", "sqlite3", "rosbag2 storage plugin", choices=tuple(STORAGES),
                  read_only=True),
    ParameterSpec("commit_period", 1.0, "sqlite commit period [s]: bounds what a SIGKILL loses",
                  min_value=0.05, max_value=3600.0, read_only=True),
    ParameterSpec("record_clock", True, "also record /clock (lock-step runs)", read_only=True),
    ParameterSpec("discover", True, "also record other topics that appear in the namespace",
                  read_only=True),
    ParameterSpec("match_poll_period", 0.02,
                  "how often to look for the first matched publisher of each rig topic [s]",
                  min_value=0.001, max_value=10.0, read_only=True),
    ParameterSpec("ready_topics", "",
                  "comma-separated rig topics (relative names) whose first publisher must be "
                  "matched before the node announces it is ready; empty: ready once recording",
                  read_only=True),
    ParameterSpec("adapt_period", 0.25,
                  "how often to look for volatile or best-effort publishers to subscribe to [s]",
                  min_value=0.01, max_value=10.0, read_only=True),
    ParameterSpec("lifecycle_nodes", "",
                  "comma-separated managed nodes (relative names) whose transition_event is "
                  "subscribed from the start (flexlink-bringup sets it), so no transition "
                  "after the recorder's start is lost to its 1 s discovery", read_only=True),
    DIAGNOSTICS_PERIOD,
]

_QOS_OF = {topics.REFERENCE: rig_qos.REFERENCE, topics.DIAGNOSTICS: rig_qos.DIAGNOSTICS,
           topics.REFERENCE_TRAJECTORY: rig_qos.REFERENCE_TRAJECTORY,
           topics.TORQUE_COMMAND: rig_qos.COMMAND, topics.ESTIMATED_STATE: rig_qos.ESTIMATE,
           topics.ESTIMATED_STRAIN: rig_qos.ESTIMATE,
           topics.ROBOT_DESCRIPTION: rig_qos.REFERENCE_TRAJECTORY}
#: Low-rate topics that get their VOLATILE subscription from the start, so a volatile
#: publisher's first message is recorded once it is matched (the duplicate check costs little
#: at these rates; on the 1 kHz topics it would double the recorder's callbacks).
_VOLATILE_FROM_START = {topics.REFERENCE, topics.DIAGNOSTICS}
_IGNORED = {"/rosout", "/parameter_events"}
TRANSITION_EVENT_TYPE = "lifecycle_msgs/msg/TransitionEvent"
_ZERO = QosTime(0, 0)
_HISTORY = {HistoryPolicy.KEEP_LAST: QosHistory.KEEP_LAST,
            HistoryPolicy.KEEP_ALL: QosHistory.KEEP_ALL,
            HistoryPolicy.SYSTEM_DEFAULT: QosHistory.SYSTEM_DEFAULT}
_RELIABILITY = {ReliabilityPolicy.RELIABLE: QosReliability.RELIABLE,
                ReliabilityPolicy.BEST_EFFORT: QosReliability.BEST_EFFORT,
                ReliabilityPolicy.SYSTEM_DEFAULT: QosReliability.SYSTEM_DEFAULT}
_DURABILITY = {DurabilityPolicy.TRANSIENT_LOCAL: QosDurability.TRANSIENT_LOCAL,
               DurabilityPolicy.VOLATILE: QosDurability.VOLATILE,
               DurabilityPolicy.SYSTEM_DEFAULT: QosDurability.SYSTEM_DEFAULT}
#: Keys remembered per topic to recognise the second copy of a message that reached both
#: subscriptions: the copies arrive within a few messages of each other, the depth bounds it.
_DUPLICATE_WINDOW = 4 * rig_qos.SAMPLE_DEPTH


def _time(duration) -> QosTime:
    ns = int(duration.nanoseconds)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def bag_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile (a publisher's offered one) in rosbags' form for the bag metadata."""
    from rclpy.qos import LivelinessPolicy
    liveliness = {LivelinessPolicy.AUTOMATIC: QosLiveliness.AUTOMATIC,
                  LivelinessPolicy.MANUAL_BY_TOPIC: QosLiveliness.MANUAL_BY_TOPIC,
                  LivelinessPolicy.SYSTEM_DEFAULT: QosLiveliness.SYSTEM_DEFAULT}
    return Qos(_HISTORY.get(profile.history, QosHistory.UNKNOWN), int(profile.depth),
               _RELIABILITY.get(profile.reliability, QosReliability.UNKNOWN),
               _DURABILITY.get(profile.durability, QosDurability.UNKNOWN),
               _time(profile.deadline), _time(profile.lifespan),
               liveliness.get(profile.liveliness, QosLiveliness.UNKNOWN),
               _time(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def frames_carry(prefix: str, cdr: bytes) -> bool:
    """True if every frame of the TFMessage ``cdr`` starts with ``prefix`` (a few per message,
    at the display rate: decoding them costs nothing next to the 1 kHz topics)."""
    from rclpy.serialization import deserialize_message
    from tf2_msgs.msg import TFMessage
    msg = deserialize_message(cdr, TFMessage)
    return bool(msg.transforms) and all(
        t.header.frame_id.startswith(prefix) and t.child_frame_id.startswith(prefix)
        for t in msg.transforms)


class _Topic:
    """One recorded topic: its subscriptions (by durability) and the duplicate check."""

    def __init__(self, name: str, msgtype: str, profile: QoSProfile):
        self.name = name
        self.msgtype = msgtype
        self.profile = profile             # reliability and depth of its subscriptions
        self.subscriptions = {}            # DurabilityPolicy -> Subscription
        self.offered = {}                  # publisher endpoint gid -> rosbags Qos
        self.keep: Callable[[bytes], bool] | None = None   # a filter on the raw message
        self._pending = {}                 # durability -> Counter of bytes written from it
        self._order = collections.deque()  # (durability, bytes), oldest first, for expiry

    def is_duplicate(self, durability, cdr: bytes) -> bool:
        """True if this message is the second copy of one the other subscription wrote.

        Why bytes: rclpy's message info (publisher sequence number) does not reach callbacks
        under the EventsExecutor this node runs on. Copies are paired one to one, so equal
        messages (a repeated 0.0 torque) keep their count.
        """
        if len(self.subscriptions) < 2:
            return False
        other = next(d for d in self.subscriptions if d != durability)
        pending = self._pending.setdefault(other, collections.Counter())
        if pending[cdr] > 0:
            pending[cdr] -= 1
            return True
        self._pending.setdefault(durability, collections.Counter())[cdr] += 1
        self._order.append((durability, cdr))
        if len(self._order) > _DUPLICATE_WINDOW:
            old_durability, old = self._order.popleft()
            counter = self._pending[old_durability]
            if counter[old] > 0:
                counter[old] -= 1
            if not counter[old]:
                del counter[old]
        return False


class RecorderNode(Node):
    """Writes every rig topic to a rosbag2 as raw CDR."""

    def __init__(self, **node_kwargs):
        super().__init__("recorder_node", **node_kwargs)
        values = declare_parameters(self, PARAMETERS)
        self._ready_topics = self._resolve_ready_topics(values["ready_topics"])
        if not values["bag_path"]:
            raise ValueError("parameter 'bag_path' is empty: give the bag directory "
                             "(recorder_node BAG_DIR or -p bag_path:=DIR)")
        self.bag = RawBagWriter(values["bag_path"], values["storage"])
        self.exit_code = None
        self._topics: dict[str, _Topic] = {}
        self._unmatched = set()     # rig topics whose first publisher is not matched yet
        for name, msgtype in topics.RIG_TOPICS.items():
            topic = self._add_topic(self.resolve_topic_name(name), msgtype,
                                    _QOS_OF.get(name, rig_qos.SAMPLES))
            self._subscribe(topic, DurabilityPolicy.TRANSIENT_LOCAL)
            if name in _VOLATILE_FROM_START:
                self._subscribe(topic, DurabilityPolicy.VOLATILE)
            self._unmatched.add(topic.name)
        # Display topics: recorded when someone publishes them; the start-up waits for none.
        frame_prefix = topics.frame_prefix_of(self.get_namespace())
        for name, msgtype in topics.DISPLAY_TOPICS.items():
            topic = self._add_topic(self.resolve_topic_name(name), msgtype,
                                    _QOS_OF.get(name, rig_qos.SAMPLES))
            if frame_prefix and name in (topics.TF, topics.TF_STATIC):
                topic.keep = functools.partial(frames_carry, frame_prefix)
            self._subscribe(topic, DurabilityPolicy.TRANSIENT_LOCAL)
        # Volatile, as rcl_lifecycle publishes them (reliable, keep last 10): what a node
        # published before this subscription matched is gone, hence from the start.
        for node_name in filter(None, (n.strip() for n in values["lifecycle_nodes"].split(","))):
            topic = self._add_topic(self.resolve_topic_name(f"{node_name}/transition_event"),
                                    TRANSITION_EVENT_TYPE, QoSProfile(depth=10))
            self._subscribe(topic, DurabilityPolicy.VOLATILE)
        if values["record_clock"]:
            topic = self._add_topic(self.resolve_topic_name(topics.CLOCK),
                                    "rosgraph_msgs/msg/Clock", rig_qos.CLOCK)
            self._subscribe(topic, DurabilityPolicy.TRANSIENT_LOCAL)
            self._unmatched.add(topic.name)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._match_timer = self.create_timer(values["match_poll_period"], self._check_matches,
                                              clock=wall)
        self._adapt_timer = self.create_timer(values["adapt_period"], self._adapt_to_publishers,
                                              clock=wall)
        self._commit_timer = self.create_timer(values["commit_period"], self.bag.commit, clock=wall)
        if values["discover"]:
            self._discover_timer = self.create_timer(1.0, self._discover, clock=wall)
        self._diagnostics = DiagnosticsPublisher(self, self._status, values[DIAGNOSTICS_PERIOD.name],
                                                 hardware_id="rosbag2 recorder")
        self.get_logger().info(f"recording {len(self._topics)} topics to "
                               f"{self.bag.path} ({self.bag.storage})")
        self._announce_if_ready()

    def _resolve_ready_topics(self, text: str) -> set:
        names = [t.strip() for t in text.split(",") if t.strip()]
        unknown = [t for t in names if t not in topics.RIG_TOPICS]
        if unknown:
            raise ValueError(f"parameter 'ready_topics': {', '.join(unknown)} not rig topics; "
                             f"allowed: {', '.join(topics.RIG_TOPICS)}")
        return {self.resolve_topic_name(t) for t in names}

    def _announce_if_ready(self) -> None:
        if not self._ready_topics & self._unmatched:
            announce_ready(self, bag=self.bag.path)

    def _add_topic(self, name: str, msgtype: str, profile: QoSProfile) -> _Topic:
        topic = _Topic(name, msgtype, profile)
        self._topics[name] = topic
        return topic

    def _subscribe(self, topic: _Topic, durability: DurabilityPolicy,
                   reliability: ReliabilityPolicy | None = None) -> None:
        """Add ``topic``'s subscription of this durability (see the module doc)."""
        module, _, name = topic.msgtype.partition("/msg/")
        msg_class = getattr(__import__(f"{module}.msg", fromlist=[name]), name)
        profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=topic.profile.depth,
                             reliability=reliability or topic.profile.reliability,
                             durability=durability)

        def on_message(cdr):
            if topic.keep is not None and not topic.keep(cdr):
                return                         # another rig's transforms
            if topic.is_duplicate(durability, cdr):
                return
            if not self.bag.has_topic(topic.name):
                self._note_publishers(topic)
                self.bag.add_topic(topic.name, topic.msgtype, self._offered(topic))
            self.bag.write(topic.name, self.get_clock().now().nanoseconds, cdr)

        topic.subscriptions[durability] = self.create_subscription(
            msg_class, topic.name, on_message, profile, raw=True)

    def _offered(self, topic: _Topic) -> list:
        if topic.offered:
            return list(topic.offered.values())
        # No publisher in the graph yet (the graph can lag the data): what we subscribed with.
        sub = next(iter(topic.subscriptions.values()))
        return [bag_qos(sub.qos_profile)]

    def _note_publishers(self, topic: _Topic) -> list:
        """Remember the QoS each publisher of ``topic`` offers; return the publishers' infos."""
        infos = self.get_publishers_info_by_topic(topic.name)
        for info in infos:
            topic.offered.setdefault(bytes(info.endpoint_gid), bag_qos(info.qos_profile))
        return infos

    def _check_matches(self) -> None:
        """Log each rig topic's first matched publisher; announce readiness once ``ready_topics`` are."""
        for name in sorted(self._unmatched):
            matched = max(s.get_publisher_count()
                          for s in self._topics[name].subscriptions.values())
            if matched:
                self._unmatched.discard(name)
                self.get_logger().info(f"matched {name} ({matched} publisher(s))")
        self._announce_if_ready()
        if not self._unmatched:
            self._match_timer.cancel()

    def _adapt_to_publishers(self) -> None:
        """Subscribe VOLATILE where a volatile or best-effort publisher appeared."""
        for topic in list(self._topics.values()):
            infos = self._note_publishers(topic)
            volatile = [i for i in infos if i.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL]
            best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                              for i in infos)
            reliable = topic.profile.reliability == ReliabilityPolicy.RELIABLE
            if best_effort and reliable:
                # A reliable reader never matches a best-effort writer: downgrade this topic's
                # volatile subscription (rosbag2 does the same), which matches every writer.
                old = topic.subscriptions.pop(DurabilityPolicy.VOLATILE, None)
                if old is not None:
                    self.destroy_subscription(old)
                topic.profile = QoSProfile(depth=topic.profile.depth,
                                           reliability=ReliabilityPolicy.BEST_EFFORT)
                self._subscribe(topic, DurabilityPolicy.VOLATILE, ReliabilityPolicy.BEST_EFFORT)
                self.get_logger().info(f"{topic.name}: a publisher offers BEST_EFFORT, "
                                       "subscribing best-effort as well")
            elif volatile and DurabilityPolicy.VOLATILE not in topic.subscriptions:
                self._subscribe(topic, DurabilityPolicy.VOLATILE)
                self.get_logger().info(
                    f"{topic.name}: publisher(s) {', '.join(i.node_name for i in volatile)} "
                    "offer VOLATILE durability, subscribing volatile as well")

    def _discover(self) -> None:
        namespace = self.get_namespace().rstrip("/") + "/"
        for name, types in self.get_topic_names_and_types():
            if (name in self._topics or name in _IGNORED
                    or not name.startswith(namespace) or len(types) != 1):
                continue
            if not self.bag.knows_type(types[0]):
                continue
            infos = self.get_publishers_info_by_topic(name)
            if not infos:
                continue
            # As rosbag2: transient-local only if every publisher is, reliable only if every
            # publisher is (a reliable reader never matches a best-effort writer).
            durability = (DurabilityPolicy.TRANSIENT_LOCAL
                          if all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                 for i in infos) else DurabilityPolicy.VOLATILE)
            reliability = (ReliabilityPolicy.BEST_EFFORT
                           if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                                  for i in infos) else ReliabilityPolicy.RELIABLE)
            self.get_logger().info(f"discovered {name} ({types[0]}), recording it")
            topic = self._add_topic(name, types[0], QoSProfile(depth=rig_qos.SAMPLE_DEPTH,
                                                               reliability=reliability))
            self._note_publishers(topic)
            self._subscribe(topic, durability)

    def _status(self):
        values = {f"count.{t}": n for t, n in self.bag.counts.items()}
        values["total"] = sum(self.bag.counts.values())
        values["bag"] = str(self.bag.path)
        return OK, "recording", values

    def on_shutdown(self) -> None:
        """Close the bag (writes metadata.yaml); called by node_main on SIGINT/SIGTERM."""
        bag = getattr(self, "bag", None)   # absent if the constructor failed
        if bag is not None and not bag.closed:
            for topic in getattr(self, "_topics", {}).values():
                if not bag.has_topic(topic.name):   # no message: listed, with what was offered
                    bag.add_topic(topic.name, topic.msgtype, self._offered(topic))
            bag.close()
            counts = ", ".join(f"{t}: {n}" for t, n in self.bag.counts.items())
            # print, not the logger: the logger may be gone when the process is stopping.
            print(f"[recorder_node] closed {self.bag.path}: {counts}", flush=True)

    def destroy_node(self):
        try:
            self.on_shutdown()   # the bag is closed even if on_shutdown was not reached
        finally:
            super().destroy_node()


def _argv_to_ros_args(argv: list[str]) -> list[str]:
    """Turn ``[BAG_DIR] [--storage S]`` in front of ``--ros-args`` into parameter overrides."""
    # No argparse help: node_main answers -h/--help with the usage and every parameter.
    parser = argparse.ArgumentParser(prog="recorder_node", description=__doc__.split("\n")[0],
                                     add_help=False)
    parser.add_argument("bag_path", nargs="?", help="directory of the new bag")
    parser.add_argument("--storage", choices=tuple(STORAGES))
    ns, _help = parser.parse_known_args(remove_ros_args(argv)[1:])
    unexpected = [a for a in _help if a not in ("-h", "--help")]
    if unexpected:
        parser.error(f"unrecognized arguments: {' '.join(unexpected)}")
    extra = []
    if ns.bag_path:
        extra += ["-p", f"bag_path:={ns.bag_path}"]
    if ns.storage:
        extra += ["-p", f"storage:={ns.storage}"]
    return list(argv) + (["--ros-args", *extra] if extra else [])


def main(args=None) -> int:
    argv = list(sys.argv if args is None else args)
    if {"-h", "--help"} & set(remove_ros_args(argv)[1:]):
        # node_main's help lists the parameters; the two shorthands for them come first.
        print("usage: recorder_node [BAG_DIR] [--storage sqlite3|mcap] [--ros-args ...]\n"
              "  BAG_DIR and --storage set the parameters bag_path and storage\n", flush=True)
    # The events executor: the recorder only takes messages in and is not in the control loop;
    # with it the recorder needs ~5x less CPU (bench_recorder: 15 % instead of 79 % at
    # 5000 msg/s), CPU the 1 kHz loop on a 2-core machine does not have to spare.
    return run(RecorderNode, _argv_to_ros_args(argv))


if __name__ == "__main__":
    sys.exit(main())
