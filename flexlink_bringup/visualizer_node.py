"""visualizer_node: the deflected link as markers, and the rig's TF, at a display rate.

Subscribes ``estimated_state`` (and, if a simulator publishes it, ``true_state``) and
``joint_states``; every 1 / ``display_rate`` seconds of wall time it publishes what arrived
since the last tick:

- ``link_markers`` (visualization_msgs/MarkerArray, frame ``base``): a LINE_STRIP along the
  deflected link computed with the model's shape functions
  (:class:`flexlink_bringup.link_display.LinkDisplay`), namespace ``estimate`` (id 0) from the
  estimate, namespace ``true`` (id 1) from the simulator's true state. Stamp: the sample time
  of the state drawn.
- ``/tf`` (tf2_msgs/TFMessage, volatile): ``base`` -> ``link`` at the latest ``joint_states``
  position of joint ``hub``, stamped with that message's stamp, as robot_state_publisher
  computes it from the URDF (:func:`flexlink_bringup.robot_description.urdf_joints`).
- ``/tf_static`` (tf2_msgs/TFMessage, transient-local, depth 1): the URDF's fixed joints, once
  at start-up, so a viewer that joins later still gets them.

The URDF is the one description_node publishes, generated from the same link file; in a
namespace every frame carries it as a prefix (``rig1/base``, robot_state_publisher's
``frame_prefix`` convention), on the one shared ``/tf``. tf2_msgs
has no PyPI wheel: ``make venv`` builds it (interfaces/tf2_msgs, docs/visualization.md).

Off the control loop by construction: its own process, and nothing it publishes is read by the
loop. The subscriptions are never spun: each tick takes the newest message (depth 1, CDR
bytes) and decodes only that, so the node's work follows the display rate, not the sample
rate. A malformed state is counted and skipped, never drawn.
"""
from __future__ import annotations

import math

from geometry_msgs.msg import Point, TransformStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from flexlink_ros import qos
from flexlink_common import topics
from flexlink_plant.loop_statistics import OK, WARN
from flexlink_ros.diagnostics import DiagnosticsPublisher
from flexlink_ros.node_main import run
from flexlink_ros.readiness import announce_ready
from flexlink_ros.params import (DIAGNOSTICS_PERIOD, LINK_PARAMETERS_FILE, ParameterSpec,
                                 declare_parameters)
from flexlink_ros.state_msg import LinkState, StateLayoutError, decode_state, state_names

from .link_display import LinkDisplay
from .robot_description import (BASE_FRAME, HUB_JOINT, MOVING_JOINTS, Transform, make_urdf,
                                urdf_joints)

__all__ = ["VisualizerNode", "PARAMETERS", "TF_QOS", "TF_STATIC_QOS", "main"]

PARAMETERS = [
    LINK_PARAMETERS_FILE,
    ParameterSpec("display_rate", 30.0, "marker and transform publication rate [Hz] (wall clock)",
                  min_value=0.1, max_value=200.0, read_only=True),
    ParameterSpec("points_per_element", 8, "points drawn per finite element, ends included",
                  min_value=2, max_value=100, read_only=True),
    ParameterSpec("magnification", 1.0, "factor on the elastic displacements (1 = true scale)",
                  min_value=1.0e-3, max_value=1.0e4, read_only=True),
    ParameterSpec("strain_full_scale", 0.0,
                  "surface strain drawn at full colour (blue -, red +); 0 = plain colours",
                  min_value=0.0, max_value=1.0, read_only=True),
    ParameterSpec("line_width", 0.01, "line strip width [m]", min_value=1.0e-4, max_value=1.0,
                  read_only=True),
    DIAGNOSTICS_PERIOD,
]

#: Latest-only subscriptions: a display needs the newest message, never a queue.
_LATEST = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
#: What the recorder needs to get every marker (reliable) and a late viewer the last second.
DISPLAY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=30,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

#: tf2_ros's broadcaster profiles (DynamicBroadcasterQoS, StaticBroadcasterQoS), which
#: robot_state_publisher uses: tf2 listeners subscribe with these.
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
TF_STATIC_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)

_COLOURS = {"estimate": (0.1, 0.8, 0.2), "true": (1.0, 0.6, 0.0)}


def _stamp_msg(seconds: float):
    from builtin_interfaces.msg import Time
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class VisualizerNode(Node):
    """Markers of the deflected link and the rig's TF (see the module docstring)."""

    def __init__(self, **node_kwargs):
        super().__init__("visualizer_node", **node_kwargs)
        from flexlink_model import link_parameters

        p = declare_parameters(self, PARAMETERS)
        self.exit_code = None
        self._link = link_parameters(p["link_parameters_file"])
        self._display = LinkDisplay(self._link, p["points_per_element"], p["magnification"],
                                    p["strain_full_scale"])
        self._names = tuple(state_names(self._display.n_elastic))
        self._line_width = p["line_width"]
        self._drawn = {"estimate": 0, "true": 0, "joint": 0}
        self._rejected = 0
        self._last_problem = ""

        self._markers_pub = self.create_publisher(MarkerArray, topics.LINK_MARKERS,
                                                  qos.publisher_profile(DISPLAY_QOS))
        self.frame_prefix = topics.frame_prefix_of(self.get_namespace())
        joints = urdf_joints(make_urdf(self._link, frame_prefix=self.frame_prefix))
        self._hub = joints[HUB_JOINT]
        if self._hub.kind not in MOVING_JOINTS:
            raise ValueError(f"URDF joint {HUB_JOINT!r} is {self._hub.kind}, not one of "
                             f"{', '.join(MOVING_JOINTS)}")
        self._tf_pub = self.create_publisher(TFMessage, topics.TF, TF_QOS)
        self._tf_static_pub = self.create_publisher(TFMessage, topics.TF_STATIC, TF_STATIC_QOS)
        self._tf_static_pub.publish(TFMessage(transforms=[
            _transform_msg(self.get_clock().now().to_msg(), j.transform())
            for j in joints.values() if j.kind == "fixed"]))
        # The subscriptions live on a second node that no executor spins: no callback runs per
        # message (at 1 kHz that was ~13 % of a core); each tick takes the newest one, raw.
        self._inbox = Node(f"{self.get_name()}_inbox", namespace=self.get_namespace(),
                           context=self.context, start_parameter_services=False)
        self._subs = {
            key: self._inbox.create_subscription(msg_type, topic, lambda _m: None, _LATEST,
                                                 raw=True)
            for key, msg_type, topic in (("estimate", LinkState, topics.ESTIMATED_STATE),
                                         ("true", LinkState, topics.TRUE_STATE),
                                         ("joint", JointState, topics.JOINT_STATES))}
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(1.0 / p["display_rate"], self._tick, clock=wall)
        self._diagnostics = DiagnosticsPublisher(self, self._status, p[DIAGNOSTICS_PERIOD.name])
        self.get_logger().info(
            f"visualizer ready: {p['display_rate']:g} Hz, {self._display.shape.n_points} points, "
            f"magnification {p['magnification']:g}")
        announce_ready(self)

    # ------------------------------------------------------------------ drawing
    def _take(self, key: str):
        """The newest message of ``key`` not drawn yet (CDR bytes), or None."""
        sub = self._subs[key]
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, True)
        return None if taken is None else taken[0]

    def destroy_node(self):
        self._inbox.destroy_node()
        super().destroy_node()

    def _tick(self) -> None:
        markers = []
        for key, marker_id in (("estimate", 0), ("true", 1)):
            data = self._take(key)
            if data is None:
                continue
            try:
                est = decode_state(deserialize_message(data, LinkState))
                x = est.state(self._display.n_state)
                if est.names[:len(self._names)] != self._names:
                    raise StateLayoutError(f"labels {','.join(est.names[:4])}... are not "
                                           f"{','.join(self._names[:4])}...")
                markers.append(self._marker(key, marker_id, est.stamp, x))
            except (StateLayoutError, ValueError) as exc:
                self._reject(f"{key}: {exc}")
        if markers:
            self._markers_pub.publish(MarkerArray(markers=markers))
        data = self._take("joint")
        if data is not None:
            msg = deserialize_message(data, JointState)
            try:
                i = list(msg.name).index(topics.JOINT_NAME)
                q = float(msg.position[i])
                if not math.isfinite(q):
                    raise ValueError(f"non-finite hub position {q}")
            except (ValueError, IndexError) as exc:
                self._reject(f"joint_states: {exc}")
            else:
                self._tf_pub.publish(TFMessage(transforms=[
                    _transform_msg(msg.header.stamp, self._hub.transform(q))]))
                self._drawn["joint"] += 1

    def _reject(self, problem: str) -> None:
        self._rejected += 1
        self._last_problem = problem
        if self._rejected == 1 or self._rejected % 100 == 0:
            self.get_logger().warning(f"not drawn ({self._rejected} so far): {problem}")

    def _marker(self, ns: str, marker_id: int, stamp: float, x) -> Marker:
        m = Marker()
        m.header.frame_id = self.frame_prefix + BASE_FRAME
        m.header.stamp = _stamp_msg(stamp)
        m.ns, m.id = ns, marker_id
        m.type, m.action = Marker.LINE_STRIP, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = self._line_width
        # Plain Python floats (tolist): rosidl's setters check each numpy scalar, 6x slower.
        m.points = [Point(x=a, y=b, z=c) for a, b, c in self._display.points(x).T.tolist()]
        r, g, b = _COLOURS[ns]
        m.color = ColorRGBA(r=r, g=g, b=b, a=1.0)
        if self._display.strain_full_scale > 0.0:
            m.colors = [ColorRGBA(r=r, g=g, b=b, a=1.0)
                        for r, g, b in self._display.colors(x).tolist()]
        self._drawn[ns] += 1
        return m

    def _status(self):
        values = {f"drawn.{k}": n for k, n in self._drawn.items()}
        values["rejected"] = self._rejected
        if self._rejected:
            return WARN, f"{self._rejected} states not drawn: {self._last_problem}", values
        return OK, "drawing", values


def _transform_msg(stamp, tf: Transform) -> TransformStamped:
    msg = TransformStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = tf.parent
    msg.child_frame_id = tf.child
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = (
        float(v) for v in tf.translation)
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in tf.rotation)
    return msg


def main(args=None) -> int:
    return run(VisualizerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
