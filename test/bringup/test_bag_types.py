"""Our own message type in bags: ``flexlink_msgs/msg/LinkState`` (``estimated_state``).

- Its type hash, as rosbags computes it from the installed definition, equals the one rosidl
  generated when ``make venv`` built the package (``share/flexlink_msgs/msg/LinkState.json``):
  the hash a bag's metadata carries is the standard one, which ``ros2 bag`` and the mcap tools
  check against the type the reader has.
- A bag the recorder's writer made (sqlite3 and mcap) is read by a user with only rosbags:
  ``AnyReader([bag])`` with no typestore of ours builds the type from the definition stored in
  the bag.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.serialization import serialize_message

from flexlink_bringup import bag_types
from flexlink_bringup.bag_writer import RawBagWriter
from flexlink_ros import state_msg

LINK_STATE = "flexlink_msgs/msg/LinkState"


def _rosidl_hash(msgtype: str) -> str:
    package, _, name = msgtype.split("/")
    generated = json.loads((Path(sys.prefix) / "share" / package / "msg" / f"{name}.json").read_text())
    return next(h["hash_string"] for h in generated["type_hashes"] if h["type_name"] == msgtype)


def test_link_state_hash_is_the_one_rosidl_generated():
    assert bag_types.typestore().hash_rihs01(LINK_STATE) == _rosidl_hash(LINK_STATE)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_a_bag_of_estimates_is_read_with_rosbags_alone(tmp_path, storage):
    from rosbags.highlevel import AnyReader

    names = state_msg.state_names(12, ("torque_offset",))
    x = np.linspace(-1.0, 1.0, len(names))
    sent = state_msg.encode_state(12.345678901, x, names, applied_torque=0.25, strain=3e-6)
    bag = tmp_path / "bag"
    writer = RawBagWriter(bag, storage)
    writer.add_topic("/rig1/estimated_state", LINK_STATE)
    writer.write("/rig1/estimated_state", 12_345_678_901, serialize_message(sent))
    writer.close()
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    (topic,) = info["topics_with_message_count"]
    assert topic["topic_metadata"]["type_description_hash"] == _rosidl_hash(LINK_STATE)
    with AnyReader([bag]) as reader:        # no default typestore: the bag's own definitions
        (conn,) = reader.connections
        ((_, _, raw),) = list(reader.messages(connections=[conn]))
        got = reader.deserialize(raw, conn.msgtype)
    assert conn.msgtype == LINK_STATE
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (12, 345_678_901)
    assert list(got.state_names) == names
    np.testing.assert_array_equal(got.state, x)
    assert (got.hub_angle, got.hub_velocity, got.applied_torque, got.strain) == (
        x[12], x[25], 0.25, 3e-6)
