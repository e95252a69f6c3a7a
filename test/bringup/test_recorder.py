"""recorder_node: a real node process records what a real publisher sends; the bag reads back.

Exact counts are expected: publisher and recorder use the reliable profiles of flexlink_ros.qos
with a history depth (1000) above the burst size, so DDS must deliver every message.
"""
import math
import signal

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from support.ros_process import NodeProcess, RosProbe

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

N = 300          # messages per sample topic; < qos depth so nothing can be overwritten unacked
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _publish_and_wait(probe, expected_total):
    """Publish N joint states / strains / torques + 1 reference; wait until the recorder has them."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_ros import diagnostics_keys as keys
    from flexlink_ros import qos
    from flexlink_common import topics
    from flexlink_ros.diagnostics_tap import DiagnosticsTap
    node = probe.node
    # The contract's publisher QoS (transient-local), as every rig node uses.
    js_pub = node.create_publisher(JointState, topics.JOINT_STATES, qos.publisher_profile(qos.SAMPLES))
    strain_pub = node.create_publisher(Float64, topics.STRAIN, qos.publisher_profile(qos.SAMPLES))
    torque_pub = node.create_publisher(Float64, topics.TORQUE_COMMAND,
                                       qos.publisher_profile(qos.COMMAND))
    ref_pub = node.create_publisher(Float64, topics.REFERENCE, qos.REFERENCE)
    tap = DiagnosticsTap(node, keys.RecorderNode.NAME)
    for pub in (js_pub, strain_pub, torque_pub, ref_pub):
        assert probe.wait_for_subscribers(pub), "recorder never subscribed"
    ref_pub.publish(Float64(data=0.25))
    for i in range(N):
        js = JointState(name=["hub"], position=[0.001 * i], velocity=[0.0], effort=[-0.5 * i])
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(i * 1_000_000, 1_000_000_000)
        js_pub.publish(js)
        strain_pub.publish(Float64(data=1e-6 * i))
        torque_pub.publish(Float64(data=float(i)))
    # The recorder reports its counts on diagnostics about once a second; wait until all
    # arrived (its total also counts its own diagnostics and the nodes' readiness statuses,
    # hence >=), and until it has recorded one of its own statuses: it subscribes
    # /diagnostics when its periodic discovery finds it, which on a loaded machine can come
    # after the test's messages.
    assert probe.spin_until(lambda: tap.count(keys.RecorderNode.TOTAL) >= expected_total
                            and tap.count(keys.RecorderNode.count("/diagnostics")) >= 1,
                            timeout=60), tap


def _read(bag):
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        data = {}
        for conn, _t, raw in reader.messages():
            data.setdefault(conn.topic, []).append(TYPESTORE.deserialize_cdr(raw, conn.msgtype))
    return counts, data


@pytest.mark.parametrize("storage,stop_signal", [("sqlite3", signal.SIGINT),
                                                 ("mcap", signal.SIGTERM)])
def test_every_message_recorded_and_bag_complete_after_signal(tmp_path, storage, stop_signal):
    bag = tmp_path / "bag"
    with NodeProcess(["recorder_node", str(bag), "--storage", storage]) as rec:
        with RosProbe() as probe:
            assert probe.wait_ready("recorder_node", rec.pid), rec.output
            _publish_and_wait(probe, expected_total=3 * N + 1)
        rec.send_signal(stop_signal)
        assert rec.wait() == 0, rec.output
    assert "closed" in rec.output
    counts, data = _read(bag)
    assert counts["/joint_states"] == N
    assert counts["/strain"] == N
    assert counts["/torque_command"] == N
    assert counts["/reference"] == 1
    assert counts["/diagnostics"] >= 1
    assert set(counts) >= {"/estimated_state", "/estimated_strain", "/clock"}
    # Values come back bit-exact and in publishing order (raw CDR written as received).
    np.testing.assert_array_equal([m.data for m in data["/torque_command"]], np.arange(N))
    np.testing.assert_array_equal([m.position[0] for m in data["/joint_states"]],
                                  0.001 * np.arange(N))
    assert data["/joint_states"][5].name == ["hub"]
    assert math.isclose(data["/reference"][0].data, 0.25)


def test_existing_bag_and_bad_storage_rejected(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    with NodeProcess(["recorder_node", str(bag)]) as rec:
        assert rec.wait() == 2
    assert "exists already" in rec.output
    with NodeProcess(["recorder_node", str(tmp_path / "b2"), "--storage", "zip"]) as rec:
        assert rec.wait() != 0
    assert "invalid choice" in rec.output


def test_records_in_namespace(tmp_path):
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics
    bag = tmp_path / "bag"
    with NodeProcess(["recorder_node", str(bag), "--ros-args", "-r", "__ns:=/rig7"]) as rec:
        with RosProbe(namespace="/rig7") as probe, RosProbe("other") as other:
            assert probe.wait_ready("recorder_node", rec.pid, namespace="rig7"), rec.output
            profile = qos.publisher_profile(qos.SAMPLES)
            pub = probe.node.create_publisher(Float64, topics.STRAIN, profile)
            stray = other.node.create_publisher(Float64, topics.STRAIN, profile)  # /strain
            assert probe.wait_for_subscribers(pub)
            for i in range(10):
                pub.publish(Float64(data=float(i)))
                stray.publish(Float64(data=-1.0))
            probe.spin_for(1.0)
            other.spin_for(0.5)
        assert rec.stop() == 0, rec.output
    counts, data = _read(bag)
    assert counts["/rig7/strain"] == 10
    assert "/strain" not in counts   # the other rig's topic is not in our namespace


def test_samples_published_before_the_recorder_matched_are_recorded(tmp_path):
    """A plant that streams before the recorder is matched loses nothing within its history.

    The publisher sends 500 samples (< its 1000-sample transient-local history) *before* the
    recorder process even starts, then 100 more; the bag must hold all 600 in order. This is
    the hardware bring-up's case: the bridge streams as soon as it runs, and discovery of it can
    take seconds.
    """
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics
    bag = tmp_path / "bag"
    with RosProbe() as probe:
        pub = probe.node.create_publisher(Float64, topics.STRAIN, qos.publisher_profile(qos.SAMPLES))
        for i in range(500):
            pub.publish(Float64(data=float(i)))
        # Ready only once it has matched our strain publisher (ready_topics).
        with NodeProcess(["recorder_node", str(bag), "--ros-args", "-p",
                          "ready_topics:=strain"]) as rec:
            assert probe.wait_ready("recorder_node", rec.pid), rec.output
            assert pub.get_subscription_count() >= 1
            for i in range(500, 600):
                pub.publish(Float64(data=float(i)))
            probe.spin_for(1.5)   # > commit and delivery time of 100 messages on loopback
            assert rec.stop() == 0, rec.output
    _counts, data = _read(bag)
    np.testing.assert_array_equal([m.data for m in data["/strain"]], np.arange(600.0))


def test_default_qos_and_transient_local_publishers_both_recorded(tmp_path):
    """As rosbag2: a user's default-QoS (volatile, reliable, depth 10) publisher is recorded
    beside a transient-local one, on the same topic and alone on another, each message once,
    and the bag lists the QoS each publisher offers."""
    from rclpy.qos import QoSProfile
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability, QosReliability
    from std_msgs.msg import Float64

    from flexlink_ros import diagnostics_keys as keys
    from flexlink_ros import qos
    from flexlink_common import topics
    from flexlink_ros.diagnostics_tap import DiagnosticsTap
    bag = tmp_path / "bag"
    n = 50
    # Statuses (with the recorder's per-topic counts) every 0.1 s: the test waits on them.
    with NodeProcess(["recorder_node", str(bag), "--ros-args",
                      "-p", "diagnostic_updater.period:=0.1"]) as rec:
        with RosProbe() as probe:
            tap = DiagnosticsTap(probe.node, keys.RecorderNode.NAME)
            assert probe.wait_ready("recorder_node", rec.pid), rec.output
            default_qos = QoSProfile(depth=10)          # what `ros2 topic pub` and most tools use
            user = probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, default_qos)
            ours = probe.node.create_publisher(Float64, topics.TORQUE_COMMAND,
                                               qos.publisher_profile(qos.COMMAND))
            user_only = probe.node.create_publisher(Float64, topics.STRAIN, default_qos)
            for pub in (user, ours, user_only):
                assert probe.wait_for_subscribers(pub), rec.output
            assert rec.wait_for_output("offer VOLATILE durability, subscribing volatile"), \
                rec.output
            for batch in range(0, n, 10):
                for i in range(batch, batch + 10):
                    # Equal values from both publishers too: each must be recorded once each.
                    user.publish(Float64(data=float(i % 5)))
                    ours.publish(Float64(data=1000.0 + i if i % 2 else float(i % 5)))
                    user_only.publish(Float64(data=-float(i)))
                # A default-QoS writer keeps only 10 messages: wait until the recorder has
                # recorded this batch before the next, so none is overwritten before it was
                # delivered. Recorded copies are counted once each (the bag's check below says
                # whether they are the right ones); a lost message never lets this pass.
                sent = batch + 10
                assert probe.spin_until(
                    lambda: tap.count(keys.RecorderNode.count("/torque_command")) >= 2 * sent
                    and tap.count(keys.RecorderNode.count("/strain")) >= sent, timeout=30), tap
        assert rec.stop() == 0, rec.output
    with AnyReader([bag]) as reader:
        conns = {c.topic: c for c in reader.connections}
        data = {}
        wanted = [c for c in reader.connections if c.topic in ("/torque_command", "/strain")]
        for conn, _t, raw in reader.messages(connections=wanted):
            data.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype).data)
    expected_torque = sorted([float(i % 5) for i in range(n)]
                             + [1000.0 + i if i % 2 else float(i % 5) for i in range(n)])
    assert sorted(data["/torque_command"]) == expected_torque
    assert data["/strain"] == [-float(i) for i in range(n)]
    offered = sorted((q.durability.name, q.reliability.name)
                     for q in conns["/torque_command"].ext.offered_qos_profiles)
    assert offered == sorted([(QosDurability.VOLATILE.name, QosReliability.RELIABLE.name),
                              (QosDurability.TRANSIENT_LOCAL.name, QosReliability.RELIABLE.name)])
    assert [(q.durability, q.reliability) for q in conns["/strain"].ext.offered_qos_profiles] \
        == [(QosDurability.VOLATILE, QosReliability.RELIABLE)]


def test_copies_reaching_both_subscriptions_are_written_once_and_equal_messages_kept():
    """The pairing the recorder uses when a topic has a transient-local and a volatile
    subscription: each copy arriving on the other subscription is dropped, a message that only
    one subscription got is always written, and equal messages keep their count."""
    from rclpy.qos import DurabilityPolicy

    from flexlink_bringup.recorder_node import _Topic
    from flexlink_ros import qos
    TL, V = DurabilityPolicy.TRANSIENT_LOCAL, DurabilityPolicy.VOLATILE
    topic = _Topic("/torque_command", "std_msgs/msg/Float64", qos.COMMAND)
    topic.subscriptions = {TL: object()}
    assert not topic.is_duplicate(TL, b"a")        # one subscription: nothing is a duplicate
    assert not topic.is_duplicate(TL, b"a")
    topic.subscriptions[V] = object()
    # Arrivals: a transient-local publisher's x (both), y (both, volatile copy first), twice the
    # equal z (both), and a volatile publisher's own z (volatile only), interleaved.
    arrivals = [(TL, b"x"), (V, b"y"), (V, b"x"), (TL, b"z"), (V, b"z"), (TL, b"y"),
                (V, b"z"), (TL, b"z"), (V, b"z")]
    written = [cdr for durability, cdr in arrivals if not topic.is_duplicate(durability, cdr)]
    # x, y once each; z: two from the transient-local publisher + one from the volatile one.
    assert sorted(written) == [b"x", b"y", b"z", b"z", b"z"]
