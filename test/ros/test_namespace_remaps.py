"""A node started in a namespace moves /clock and /diagnostics into it (issue 30): how rcl
resolves the names with the remaps node_main adds, in-process (no discovery; well under a
second). The two-rig bring-up test (test/bringup/test_bringup.py) shows it end to end."""
from __future__ import annotations

import pytest


def _resolved(argv: list[str]) -> dict[str, str]:
    import rclpy
    from rclpy.node import Node

    from flexlink_ros.node_main import NAMESPACED_ABSOLUTE_TOPICS, namespace_remaps
    context = rclpy.Context()
    rclpy.init(args=argv + namespace_remaps(argv), context=context)
    try:
        node = Node("remap_probe", context=context, start_parameter_services=False)
        try:
            return {t: node.resolve_topic_name(t) for t in NAMESPACED_ABSOLUTE_TOPICS}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("argv, clock, diagnostics", [
    (["node"], "/clock", "/diagnostics"),
    (["node", "--ros-args", "-r", "__ns:=/"], "/clock", "/diagnostics"),
    (["node", "--ros-args", "-r", "__ns:=/rig2"], "/rig2/clock", "/rig2/diagnostics"),
    (["node", "--ros-args", "--remap", "__ns:=/lab/rig_1", "-p", "x:=1"],
     "/lab/rig_1/clock", "/lab/rig_1/diagnostics"),
    # A remap the user gave comes first and wins.
    (["node", "--ros-args", "-r", "__ns:=/rig2", "-r", "/clock:=/shared_clock"],
     "/shared_clock", "/rig2/diagnostics"),
])
def test_a_namespaced_node_resolves_clock_and_diagnostics_in_its_namespace(argv, clock,
                                                                            diagnostics):
    assert _resolved(argv) == {"/clock": clock, "/diagnostics": diagnostics}
