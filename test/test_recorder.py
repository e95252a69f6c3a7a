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

from ros_process import NodeProcess, RosProbe

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

N = 300          # messages per sample topic; < qos depth so nothing can be overwritten unacked
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _publish_and_wait(probe, expected_total):
    """Publish N joint states / strains / torques + 1 reference; wait until the recorder has them."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_ros import diagnostics_keys as keys
    from flexlink_ros import qos, topics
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
    # The recorder reports its count on diagnostics about once a second; wait until all arrived
    # (it also counts its own diagnostics, hence >=).
    assert probe.spin_until(lambda: tap.count(keys.RecorderNode.TOTAL) >= expected_total,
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
        assert rec.wait_for_output("recording"), rec.output
        with RosProbe() as probe:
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

    from flexlink_ros import qos, topics
    bag = tmp_path / "bag"
    with NodeProcess(["recorder_node", str(bag), "--ros-args", "-r", "__ns:=/rig7"]) as rec:
        assert rec.wait_for_output("recording"), rec.output
        with RosProbe(namespace="/rig7") as probe, RosProbe("other") as other:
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

    from flexlink_ros import qos, topics
    bag = tmp_path / "bag"
    with RosProbe() as probe:
        pub = probe.node.create_publisher(Float64, topics.STRAIN, qos.publisher_profile(qos.SAMPLES))
        for i in range(500):
            pub.publish(Float64(data=float(i)))
        with NodeProcess(["recorder_node", str(bag)]) as rec:
            assert rec.wait_for_output("matched /strain ("), rec.output
            for i in range(500, 600):
                pub.publish(Float64(data=float(i)))
            probe.spin_for(1.5)   # > commit and delivery time of 100 messages on loopback
            assert rec.stop() == 0, rec.output
    _counts, data = _read(bag)
    np.testing.assert_array_equal([m.data for m in data["/strain"]], np.arange(600.0))


def test_volatile_publisher_is_reported_not_silently_dropped(tmp_path):
    """A publisher that breaks the contract (VOLATILE) cannot match: the recorder says so."""
    from std_msgs.msg import Float64

    from flexlink_ros import qos, topics
    with NodeProcess(["recorder_node", str(tmp_path / "bag")]) as rec:
        assert rec.wait_for_output("recording"), rec.output
        with RosProbe() as probe:
            probe.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)  # volatile
            assert rec.wait_for_output("offer VOLATILE durability", timeout=15), rec.output
        assert rec.stop() == 0, rec.output
    assert "are NOT recorded" in rec.output
