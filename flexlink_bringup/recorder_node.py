"""recorder_node: records every topic of the rig to a rosbag2 (pure-Python ``rosbags``).

Usage::

    recorder_node [BAG_DIR] [--storage sqlite3|mcap] [--ros-args ...]

or the parameters ``bag_path``, ``storage``, ``commit_period``, ``record_clock``, ``discover``.

- Subscribes to the rig topics of :data:`flexlink_ros.topics.RIG_TOPICS` and the display topics
  of :data:`flexlink_ros.topics.DISPLAY_TOPICS` (relative names, so in
  the node's namespace) with ``raw=True`` and writes the CDR bytes as received, stamped with the
  node's clock at reception (sim time when ``use_sim_time``).
- QoS per topic is the one in :mod:`flexlink_ros.qos` (reliable) with TRANSIENT_LOCAL durability,
  which the topic contract asks of every rig publisher (:func:`flexlink_ros.qos.publisher_profile`;
  ``ros2 topic pub`` offers it by default too). The rig topics are subscribed at start-up, before
  any publisher exists: the middleware then matches each publisher as soon as its participant is
  discovered, and a transient-local publisher hands over its history (up to its depth) on
  matching, so what was published before matching is recorded too. (Waiting until the ROS graph
  shows a publisher, as this node first did, lost up to 2.5 s of ``joint_states`` in the
  hardware bring-up: the graph learned of the bridge seconds after its data already flowed.)
  When the first publisher of a topic is matched, the node logs
  ``matched /ns/topic (N publisher(s))``; the bring-up waits for those lines before it starts the
  plant. A VOLATILE publisher cannot match a transient-local reader: it is reported (a warning
  once per topic) and not recorded. That includes ``diagnostics``: our nodes publish it
  transient-local (depth 10), so a late match still records a plant's last statuses (seen: a
  simulator that diverged 2.3 s after its start, before the recorder had matched it, was
  missing from the bag when this topic was subscribed VOLATILE); a third-party volatile
  diagnostics publisher is reported and not recorded.
- ``record_clock`` adds ``/clock`` (lock-step runs). ``discover`` adds, once a second, any other
  topic in the namespace whose type the Jazzy typestore knows (e.g. hardware-bridge extras).
- Commits sqlite every ``commit_period`` seconds (bounded loss on SIGKILL, see
  :mod:`flexlink_bringup.bag_writer`) and closes the bag on SIGINT/SIGTERM and in ``finally``.
- Publishes per-topic message counts on ``diagnostics`` (``count./ns/topic``).
"""
from __future__ import annotations

import argparse
import sys

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from flexlink_ros import qos as rig_qos
from flexlink_ros import topics
from flexlink_ros.diagnostics import OK, DiagnosticsPublisher
from flexlink_ros.node_main import run
from flexlink_ros.params import ParameterSpec, declare_parameters

from .bag_writer import STORAGES, RawBagWriter

__all__ = ["RecorderNode", "main"]

PARAMETERS = [
    ParameterSpec("bag_path", "", "directory of the new bag (must not exist)"),
    ParameterSpec("storage", "sqlite3", "rosbag2 storage plugin", choices=tuple(STORAGES)),
    ParameterSpec("commit_period", 1.0, "sqlite commit period [s]: bounds what a SIGKILL loses",
                  min_value=0.05, max_value=3600.0),
    ParameterSpec("record_clock", True, "also record /clock (lock-step runs)"),
    ParameterSpec("discover", True, "also record other topics that appear in the namespace"),
    ParameterSpec("match_poll_period", 0.02,
                  "how often to look for the first matched publisher of each rig topic [s]",
                  min_value=0.001, max_value=10.0, read_only=True),
]

_QOS_OF = {topics.REFERENCE: rig_qos.REFERENCE, topics.DIAGNOSTICS: rig_qos.DIAGNOSTICS,
           topics.TORQUE_COMMAND: rig_qos.COMMAND, topics.ESTIMATED_STATE: rig_qos.ESTIMATE,
           topics.ESTIMATED_STRAIN: rig_qos.ESTIMATE,
           topics.ROBOT_DESCRIPTION: rig_qos.REFERENCE}
_IGNORED = {"/rosout", "/parameter_events"}
_ZERO = QosTime(0, 0)


def _bag_qos(profile: QoSProfile) -> Qos:
    """The subscription's QoS in rosbags' form (stored so a player can offer the same)."""
    return Qos(QosHistory.KEEP_LAST, profile.depth,
               QosReliability.RELIABLE if profile.reliability == ReliabilityPolicy.RELIABLE
               else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL
               if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL else QosDurability.VOLATILE,
               _ZERO, _ZERO, QosLiveliness.AUTOMATIC, _ZERO, False)


class RecorderNode(Node):
    """Writes every rig topic to a rosbag2 as raw CDR."""

    def __init__(self, **node_kwargs):
        super().__init__("recorder_node", **node_kwargs)
        values = declare_parameters(self, PARAMETERS)
        if not values["bag_path"]:
            raise ValueError("parameter 'bag_path' is empty: give the bag directory "
                             "(recorder_node BAG_DIR or -p bag_path:=DIR)")
        self.bag = RawBagWriter(values["bag_path"], values["storage"])
        self.exit_code = None
        self._subscriptions_by_topic = {}
        self._unmatched = set()     # rig topics whose first publisher is not matched yet
        self._mismatch_warned = set()
        for name, msgtype in topics.RIG_TOPICS.items():
            self._record_rig_topic(self.resolve_topic_name(name), msgtype,
                                   _QOS_OF.get(name, rig_qos.SAMPLES))
        # Display topics: recorded when someone publishes them; the start-up waits for none.
        for name, msgtype in topics.DISPLAY_TOPICS.items():
            self._record(self.resolve_topic_name(name), msgtype,
                         rig_qos.publisher_profile(_QOS_OF.get(name, rig_qos.SAMPLES)))
        if values["record_clock"]:
            self._record_rig_topic(self.resolve_topic_name(topics.CLOCK),
                                   "rosgraph_msgs/msg/Clock", rig_qos.CLOCK)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._match_timer = self.create_timer(values["match_poll_period"], self._check_matches,
                                              clock=wall)
        # A volatile publisher can appear at any time; the graph query is not free, so 1 Hz.
        self._volatile_timer = self.create_timer(1.0, self._warn_volatile_publishers, clock=wall)
        self._commit_timer = self.create_timer(values["commit_period"], self.bag.commit, clock=wall)
        if values["discover"]:
            self._discover_timer = self.create_timer(1.0, self._discover, clock=wall)
        self._diagnostics = DiagnosticsPublisher(self, self._status)
        self.get_logger().info(f"recording {len(self._subscriptions_by_topic)} topics to "
                               f"{self.bag.path} ({self.bag.storage})")

    def _record_rig_topic(self, topic: str, msgtype: str, profile: QoSProfile) -> None:
        """Subscribe a topic of the contract now (see the module doc for the durability)."""
        self._record(topic, msgtype, rig_qos.publisher_profile(profile))
        self._unmatched.add(topic)

    def _check_matches(self) -> None:
        """Log each rig topic's first matched publisher (the bring-up waits for these lines)."""
        for topic in sorted(self._unmatched):
            matched = self._subscriptions_by_topic[topic].get_publisher_count()
            if matched:
                self._unmatched.discard(topic)
                self.get_logger().info(f"matched {topic} ({matched} publisher(s))")
        if not self._unmatched:
            self._match_timer.cancel()

    def _warn_volatile_publishers(self) -> None:
        """Warn once per topic about publishers that cannot match (VOLATILE)."""
        for topic, sub in self._subscriptions_by_topic.items():
            if topic in self._mismatch_warned or \
                    sub.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL:
                continue
            volatile = [i.node_name for i in self.get_publishers_info_by_topic(topic)
                        if i.qos_profile.durability == DurabilityPolicy.VOLATILE]
            if volatile:
                self._mismatch_warned.add(topic)
                self.get_logger().warning(
                    f"{topic}: publisher(s) {', '.join(volatile)} offer VOLATILE durability and "
                    "cannot match the recorder's TRANSIENT_LOCAL subscription: they are NOT "
                    "recorded. Publish with flexlink_ros.qos.publisher_profile")

    def _record(self, topic: str, msgtype: str, profile: QoSProfile) -> None:
        self.bag.add_topic(topic, msgtype, [_bag_qos(profile)])
        self._subscribe(topic, msgtype, profile)

    def _subscribe(self, topic: str, msgtype: str, profile: QoSProfile) -> None:
        module, _, name = msgtype.partition("/msg/")
        msg_class = getattr(__import__(f"{module}.msg", fromlist=[name]), name)

        def on_message(cdr: bytes, _topic=topic):
            self.bag.write(_topic, self.get_clock().now().nanoseconds, cdr)

        self._subscriptions_by_topic[topic] = self.create_subscription(
            msg_class, topic, on_message, profile, raw=True)

    def _discover(self) -> None:
        namespace = self.get_namespace().rstrip("/") + "/"
        for topic, types in self.get_topic_names_and_types():
            if (topic in self._subscriptions_by_topic or topic in _IGNORED
                    or not topic.startswith(namespace) or len(types) != 1):
                continue
            if not self.bag.knows_type(types[0]):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            # Match the publishers: a reliable reader never matches a best-effort writer.
            best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                              for i in infos)
            profile = QoSProfile(
                depth=rig_qos.SAMPLE_DEPTH,
                reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                else ReliabilityPolicy.RELIABLE)
            self.get_logger().info(f"discovered {topic} ({types[0]}), recording it")
            self._record(topic, types[0], profile)

    def _status(self):
        values = {f"count.{t}": n for t, n in self.bag.counts.items()}
        values["total"] = sum(self.bag.counts.values())
        values["bag"] = str(self.bag.path)
        return OK, "recording", values

    def on_shutdown(self) -> None:
        """Close the bag (writes metadata.yaml); called by node_main on SIGINT/SIGTERM."""
        bag = getattr(self, "bag", None)   # absent if the constructor failed
        if bag is not None and not bag.closed:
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
    parser = argparse.ArgumentParser(prog="recorder_node", description=__doc__.split("\n")[0])
    parser.add_argument("bag_path", nargs="?", help="directory of the new bag")
    parser.add_argument("--storage", choices=tuple(STORAGES))
    ns = parser.parse_args(remove_ros_args(argv)[1:])
    extra = []
    if ns.bag_path:
        extra += ["-p", f"bag_path:={ns.bag_path}"]
    if ns.storage:
        extra += ["-p", f"storage:={ns.storage}"]
    return list(argv) + (["--ros-args", *extra] if extra else [])


def main(args=None) -> int:
    argv = list(sys.argv if args is None else args)
    # The events executor: the recorder only takes messages in and is not in the control loop;
    # with it the recorder needs ~5x less CPU (bench_recorder: 15 % instead of 79 % at
    # 5000 msg/s), CPU the 1 kHz loop on a 2-core machine does not have to spare.
    return run(RecorderNode, _argv_to_ros_args(argv))


if __name__ == "__main__":
    sys.exit(main())
