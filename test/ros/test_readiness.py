"""Readiness (flexlink_ros.readiness): once, latched, from the process that is ready.

The ROS tests run real rclpy nodes over the middleware: an announcing node in its own context
and process-like isolation (its own rclpy context), subscribers in another; the node processes
themselves are checked in test_bringup.py (a whole run) and test_recorder.py (ready_topics).
Waits are on the message arriving, never on time.
"""
from __future__ import annotations

import os
import threading

import pytest

from flexlink_common.ready_file import read_ready_file, wait_for_ready_file, write_ready_file
from flexlink_ros.readiness import ready_topic_of

START_TIMEOUT_S = 60.0   # bounds a failing test only


def test_ready_topic_is_the_node_private_name_in_its_namespace():
    assert ready_topic_of("estimator_node") == "/estimator_node/ready"
    assert ready_topic_of("estimator_node", "rig1") == "/rig1/estimator_node/ready"
    assert ready_topic_of("sim_node", "/lab/rig_2/") == "/lab/rig_2/sim_node/ready"


def test_ready_file_is_whole_or_absent_and_names_its_writer(tmp_path):
    path = tmp_path / "device.ready"
    assert read_ready_file(path) is None
    write_ready_file(path, host="127.0.0.1", port=47001)
    assert read_ready_file(path) == {"pid": os.getpid(), "host": "127.0.0.1", "port": 47001}
    # A file left by another process does not count for this one.
    assert read_ready_file(path, pid=os.getpid()) is not None
    assert read_ready_file(path, pid=os.getpid() + 1) is None
    # Written by rename: no temporary file is left beside it.
    assert [p.name for p in tmp_path.iterdir()] == ["device.ready"]


def test_wait_for_ready_file_returns_when_written_or_when_the_writer_died(tmp_path):
    path = tmp_path / "late.ready"
    written = threading.Event()

    def writer():
        written.wait()
        write_ready_file(path, port=1)
    thread = threading.Thread(target=writer)
    thread.start()
    written.set()
    assert wait_for_ready_file(path, START_TIMEOUT_S)["port"] == 1
    thread.join()
    # A writer that is gone: no wait for the timeout (3600 s would hang the test).
    assert wait_for_ready_file(tmp_path / "never", 3600, alive=lambda: False) is None


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_a_node_announces_once_and_a_late_subscriber_still_gets_it():
    import rclpy
    from rclpy.node import Node
    from support.ros_process import RosProbe

    from flexlink_ros.readiness import ReadinessListener, announce_ready, ready_qos

    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("announcer", namespace="/rig_r", context=context)
    try:
        with RosProbe("early") as early:
            got_early = early.readiness("announcer", "rig_r")   # subscribed before it is out
            assert announce_ready(node, observer="KalmanObserver") is True
            assert announce_ready(node, observer="again") is False   # once per node
            assert early.spin_until(lambda: len(got_early) >= 1, START_TIMEOUT_S)
            # A subscriber that comes after the announcement gets it (transient-local) ...
            with RosProbe("late") as late:
                got_late = late.readiness("announcer", "rig_r")
                assert late.spin_until(lambda: len(got_late) >= 1, START_TIMEOUT_S)
            # ... and so does the supervisor's listener, keyed by the announcing process.
            with ReadinessListener("rig_r") as listener:
                listener.watch("announcer")
                assert early.spin_until(lambda: listener.status("announcer", os.getpid())
                                        is not None, START_TIMEOUT_S)
                assert listener.status("announcer", os.getpid() + 1) is None
                values = listener.status("announcer")
            # One status, the first call's; the early reader (one reliable writer, in order)
            # holds nothing after it.
            assert got_early == got_late == [values]
            assert values == {"pid": str(os.getpid()), "observer": "KalmanObserver"}
            # The contract's name, type and QoS, as ROS tools see the publisher (discovery
            # does not carry the history depth: that is ready_qos's, checked below).
            info, = early.node.get_publishers_info_by_topic("/rig_r/announcer/ready")
            assert info.topic_type == "diagnostic_msgs/msg/DiagnosticStatus"
            assert (info.qos_profile.durability.name, info.qos_profile.reliability.name) == \
                ("TRANSIENT_LOCAL", "RELIABLE")
            assert (ready_qos().history.name, ready_qos().depth) == ("KEEP_LAST", 1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
