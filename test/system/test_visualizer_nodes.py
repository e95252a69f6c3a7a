"""visualizer_node and description_node as real processes over the middleware.

The test process publishes known states (gravity equilibrium; first mode excited) on
``estimated_state`` and ``true_state`` and a hub angle on ``joint_states``; it checks the markers'
tip against the ERLS kinematics written here, and the hub's ``/tf`` rotation against the
joint_states position; a subscriber that joins late gets ``/tf_static``. A bring-up run with
``--visualize`` records markers, ``robot_description``, ``/tf`` and ``/tf_static`` into a bag
that is read back with rosbags.
"""
from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from support.link_states import first_mode_state
from support.ros_process import NodeProcess, RosProbe

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]


def _model():
    from flexlink_model import FlexibleLinkModel, LinkParameters
    return FlexibleLinkModel(LinkParameters())


def _expected_tip_base(model, x):
    """ERLS tip R(q) [L + u_ax, u_tr] in the plane; 'below' puts plane x at base -z, y at +x."""
    u, q = x[:model.n_elastic], x[model.n_elastic]
    px = math.cos(q) * (model.params.length + u[-3]) - math.sin(q) * u[-2]
    py = math.sin(q) * (model.params.length + u[-3]) + math.cos(q) * u[-2]
    return np.array([py, 0.0, -px])


def _rpy_quaternion(roll, pitch, yaw):
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll), the URDF rpy convention, written out."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def _quaternion_product(a, b):
    """Hamilton product a b of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _urdf_joint(joint: str):
    """The default rig's URDF joint element (the URDF that description_node publishes)."""
    from flexlink_bringup.robot_description import make_urdf
    from flexlink_model import LinkParameters
    return ET.fromstring(make_urdf(LinkParameters())).find(f"joint[@name='{joint}']")


def test_markers_and_hub_tf_from_known_states():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from tf2_msgs.msg import TFMessage
    from visualization_msgs.msg import MarkerArray

    from flexlink_ros import qos
    from flexlink_ros.state_msg import LinkState, encode_state, state_names

    model = _model()
    estimate = model.equilibrium(math.radians(12.0)).x            # rest in gravity equilibrium
    true = first_mode_state(model, math.radians(-7.0), 0.04)      # first mode excited
    names = state_names(model.n_elastic, ["torque_offset"])
    q_joint = 0.1234567
    markers, transforms = {}, []
    with NodeProcess(["visualizer_node", "--ros-args", "-p", "display_rate:=20.0"]) as viz, \
            RosProbe("viz_probe") as probe:
        assert viz.wait_for_output("visualizer ready"), viz.output
        node = probe.node
        est_pub = node.create_publisher(LinkState, "estimated_state",
                                        qos.publisher_profile(qos.ESTIMATE))
        true_pub = node.create_publisher(LinkState, "true_state",
                                         qos.publisher_profile(qos.DIAGNOSTICS))
        js_pub = node.create_publisher(JointState, "joint_states", qos.publisher_profile(qos.SAMPLES))

        def on_markers(msg):
            for m in msg.markers:
                markers[m.ns] = m

        node.create_subscription(MarkerArray, "link_markers", on_markers, 10)
        # tf2's listener profile: reliable, volatile
        node.create_subscription(TFMessage, "/tf", transforms.append, 100)
        for pub in (est_pub, true_pub, js_pub):
            assert probe.wait_for_subscribers(pub), viz.output

        def publish():
            est_pub.publish(encode_state(1.5, np.append(estimate, 0.3), names))
            true_pub.publish(encode_state(1.5, true, names[:-1]))
            js = JointState(name=["hub"], position=[q_joint], velocity=[0.0], effort=[0.0])
            js.header.stamp.sec, js.header.stamp.nanosec = 1, 250_000_000
            js_pub.publish(js)

        # Latest-only display: publish until a tick has drawn each (the node may tick between
        # two publications); each repetition is the same state.
        def drawn():
            if not ({"estimate", "true"} <= set(markers) and transforms):
                publish()
                return False
            return True
        assert probe.spin_until(drawn, 60), viz.output

        static = []
        with RosProbe("viz_late_probe") as late:     # joins after the one publication
            profile = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            late.node.create_subscription(TFMessage, "/tf_static", static.append, profile)
            assert late.spin_until(lambda: static, 60), viz.output

    for ns, x in (("estimate", estimate), ("true", true)):
        m = markers[ns]
        assert m.header.frame_id == "base" and m.type == m.LINE_STRIP
        assert m.header.stamp.sec == 1 and m.header.stamp.nanosec == 500_000_000
        pts = np.array([[p.x, p.y, p.z] for p in m.points])
        assert len(pts) == 4 * 7 + 1                                 # 8 points per element
        assert np.allclose(pts[0], 0.0, atol=1e-15)                  # clamped at the hub
        # 1e-9 m: see test_visualization.py (float64 end to end, rounding ~1e-15 m)
        assert np.max(np.abs(pts[-1] - _expected_tip_base(model, x))) < 1e-9
    assert all(len(m.transforms) == 1 for m in transforms)
    tf = transforms[-1].transforms[0]
    hub = _urdf_joint("hub")
    assert tf.header.frame_id == hub.find("parent").get("link") == "base"
    assert tf.child_frame_id == hub.find("child").get("link") == "link"
    assert (tf.header.stamp.sec, tf.header.stamp.nanosec) == (1, 250_000_000)
    t = tf.transform.translation
    assert (t.x, t.y, t.z) == (0.0, 0.0, 0.0)
    r = tf.transform.rotation
    # robot_state_publisher: the joint origin's rotation, then q about the joint axis (z here).
    assert [float(v) for v in hub.find("axis").get("xyz").split()] == [0.0, 0.0, 1.0]
    origin = _rpy_quaternion(*(float(v) for v in hub.find("origin").get("rpy").split()))
    expected = _quaternion_product(origin, [0.0, 0.0, math.sin(q_joint / 2), math.cos(q_joint / 2)])
    got = np.array([r.x, r.y, r.z, r.w])
    # q and -q are one rotation; 1e-12: a few float64 roundings of unit-size terms
    assert min(np.max(np.abs(got - expected)), np.max(np.abs(got + expected))) < 1e-12
    # The link frame's x axis (the link's direction) from the quaternion, written out here:
    # for 'below' it is (sin q, 0, -cos q) in the base frame.
    x_axis = np.array([1 - 2 * (r.y ** 2 + r.z ** 2), 2 * (r.x * r.y + r.w * r.z),
                       2 * (r.x * r.z - r.w * r.y)])
    angle = math.atan2(x_axis[0], -x_axis[2])
    assert abs(angle - q_joint) < 1e-12 and abs(x_axis[1]) < 1e-12

    # /tf_static: the URDF's one fixed joint, link -> gauge at the gauge's place on the surface.
    from flexlink_model import LinkParameters
    params = LinkParameters()
    assert len(static[0].transforms) == 1
    gauge = static[0].transforms[0]
    assert (gauge.header.frame_id, gauge.child_frame_id) == ("link", "gauge")
    g = gauge.transform
    assert (g.translation.x, g.translation.y, g.translation.z) == (
        params.sensor_position, params.thickness / 2, 0.0)
    assert (g.rotation.x, g.rotation.y, g.rotation.z, g.rotation.w) == (0.0, 0.0, 0.0, 1.0)


def test_description_node_latches_a_urdf_a_late_subscriber_gets():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    got = []
    with NodeProcess(["description_node", "--ros-args", "-p", "angle_limit:=0.5"]) as desc:
        assert desc.wait_for_output("robot_description published"), desc.output
        with RosProbe("description_probe") as probe:     # joins after the one publication
            profile = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            probe.node.create_subscription(String, "robot_description", got.append, profile)
            assert probe.spin_until(lambda: got, 60), desc.output
    root = ET.fromstring(got[0].data)
    limit = root.find("joint[@name='hub']/limit")
    assert float(limit.get("upper")) == 0.5 and float(limit.get("lower")) == -0.5
    assert float(limit.get("effort")) == 10.0     # torque_limit of the default link file


def test_bad_display_parameters_are_refused():
    with NodeProcess(["visualizer_node", "--ros-args", "-p", "display_rate:=0.0"]) as viz:
        assert viz.wait(60) == 2
    assert "display_rate" in viz.output


@pytest.mark.timeout(300)
def test_bringup_with_visualize_records_markers_description_and_tf(tmp_path):
    from rosbags.rosbag2 import Reader

    from flexlink_bringup.bag_types import typestore

    scenario = tmp_path / "short.yaml"
    scenario.write_text("steps:\n  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.1, q_ref_deg: 3.0}\n"
                        "duration_s: 1.0\n")
    # --composed (every node on one executor in one process, over the middleware): what is
    # judged is what the bag holds, the same; half the CPU of a process per node.
    with NodeProcess(["flexlink-bringup", "--composed", "--controller", "lq", "--lockstep",
                      "--visualize",
                      "--scenario", str(scenario), "--record", str(tmp_path / "runs"),
                      "--storage", "mcap", "--no-report", "--timeout", "240"]) as run:
        assert run.wait(260) == 0, run.output[-4000:]
    bag = re.search(r"\[bringup\] bag: (\S+)", run.output).group(1)
    ts = typestore()
    model = _model()
    by_topic: dict = {}
    with Reader(bag) as reader:
        for conn, _t, raw in reader.messages():
            by_topic.setdefault(conn.topic, []).append(ts.deserialize_cdr(raw, conn.msgtype))
    urdf = by_topic["/robot_description"]
    assert len(urdf) == 1 and ET.fromstring(urdf[0].data).find("joint[@name='hub']") is not None
    arrays = by_topic["/link_markers"]
    drawn = {m.ns for a in arrays for m in a.markers}
    assert drawn == {"estimate", "true"}, drawn
    # Each recorded marker's tip is the ERLS tip of a recorded estimate with the same stamp.
    estimates = {round(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, 9): m.state[:26]
                 for m in by_topic["/estimated_state"]}
    checked = 0
    for a in arrays:
        for m in a.markers:
            stamp = round(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, 9)
            if m.ns == "estimate" and stamp in estimates:
                tip = np.array([m.points[-1].x, m.points[-1].y, m.points[-1].z])
                assert np.max(np.abs(tip - _expected_tip_base(model, estimates[stamp]))) < 1e-9
                checked += 1
    assert checked >= 1 and by_topic["/true_state"]
    # /tf: the hub transform of a recorded joint_states sample, with its stamp (as above).
    positions = {(m.header.stamp.sec, m.header.stamp.nanosec): m.position[0]
                 for m in by_topic["/joint_states"]}
    hub = _urdf_joint("hub")
    origin = _rpy_quaternion(*(float(v) for v in hub.find("origin").get("rpy").split()))
    matched = 0
    for msg in by_topic["/tf"]:
        (tf,) = msg.transforms
        assert (tf.header.frame_id, tf.child_frame_id) == ("base", "link")
        key = (tf.header.stamp.sec, tf.header.stamp.nanosec)
        if key in positions:
            q = positions[key]
            expected = _quaternion_product(origin, [0.0, 0.0, math.sin(q / 2), math.cos(q / 2)])
            r = tf.transform.rotation
            got = np.array([r.x, r.y, r.z, r.w])
            assert min(np.max(np.abs(got - expected)), np.max(np.abs(got + expected))) < 1e-12
            matched += 1
    assert matched >= 1
    (static,) = by_topic["/tf_static"]
    assert [(t.header.frame_id, t.child_frame_id) for t in static.transforms] == [("link", "gauge")]
