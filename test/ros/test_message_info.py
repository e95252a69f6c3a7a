"""The MessageInfo adapter under both executors, over the real middleware (in-process node)."""
import time

import pytest

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("kind", ["events", "single"])
def test_callback_gets_the_source_timestamp_under_both_executors(kind):
    """The source stamp is the publisher's wall clock at publishing: between the wall clock
    before the first publish() and after the callback ran."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Float64

    from flexlink_ros.message_info import with_message_info

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node(f"message_info_{kind}", context=context)
        got = []
        node.create_subscription(Float64, "message_info_test",
                                 with_message_info(lambda m, i: got.append((m, i, time.time_ns()))), 10)
        pub = node.create_publisher(Float64, "message_info_test", 10)
        ex = (EventsExecutor if kind == "events" else SingleThreadedExecutor)(context=context)
        ex.add_node(node)
        deadline = time.monotonic() + 30.0       # discovery on a loaded machine
        first = time.time_ns()
        while not got and time.monotonic() < deadline:
            pub.publish(Float64(data=1.5))
            ex.spin_once(timeout_sec=0.1)
        assert got, "no message within 30 s"
        msg, info, after = got[0]
        assert msg.data == 1.5
        assert first <= info["source_timestamp"] <= after
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
