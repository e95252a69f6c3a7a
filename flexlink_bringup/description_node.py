"""description_node: publishes the rig's URDF on ``robot_description`` (std_msgs/String).

The URDF is generated from the link file (:func:`flexlink_bringup.robot_description.make_urdf`)
and published once, reliable and transient-local with depth 1, as robot_state_publisher does:
a viewer or recorder that joins later still gets it. The node then only stays alive (a
transient-local message lives as long as its writer). In a namespace the link (frame) names
carry it as a prefix (``rig1/base``; robot_state_publisher's ``frame_prefix`` convention).
"""
from __future__ import annotations

import math

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from flexlink_common import topics
from flexlink_ros.node_main import run
from flexlink_ros.readiness import announce_ready
from flexlink_ros.params import LINK_PARAMETERS_FILE, ParameterSpec, declare_parameters

from .robot_description import RIG_RANGE_RAD, DescriptionSettings, make_urdf

__all__ = ["DescriptionNode", "PARAMETERS", "DESCRIPTION_QOS", "main"]

PARAMETERS = [
    LINK_PARAMETERS_FILE,
    ParameterSpec("angle_limit", RIG_RANGE_RAD,
                  "hub joint range +-angle_limit [rad] (the link file has none; default the "
                  "rig's +-25 deg)", min_value=1.0e-3, max_value=math.pi, read_only=True),
    ParameterSpec("velocity_limit", 10.0, "hub joint velocity limit written in the URDF [rad/s]",
                  min_value=1.0e-3, max_value=1.0e4, read_only=True),
]

DESCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)


class DescriptionNode(Node):
    """Publishes ``robot_description`` once (transient-local)."""

    def __init__(self, **node_kwargs):
        super().__init__("description_node", **node_kwargs)
        from flexlink_model import link_parameters

        p = declare_parameters(self, PARAMETERS)
        self.exit_code = None
        link = link_parameters(p["link_parameters_file"])
        self.urdf = make_urdf(link, DescriptionSettings(p["angle_limit"], p["velocity_limit"]),
                              frame_prefix=topics.frame_prefix_of(self.get_namespace()))
        self._pub = self.create_publisher(String, topics.ROBOT_DESCRIPTION, DESCRIPTION_QOS)
        self._pub.publish(String(data=self.urdf))
        self.get_logger().info(f"robot_description published ({len(self.urdf)} characters)")
        announce_ready(self)


def main(args=None) -> int:
    return run(DescriptionNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
