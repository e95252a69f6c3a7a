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


def _resolved_composed(cli_args: list[str]) -> dict[str, str]:
    """As ``run_composed`` builds a node: the process's own arguments carry no namespace (one
    process holds every node), the node's ``cli_args`` do."""
    import rclpy
    from rclpy.node import Node

    from flexlink_ros.node_main import NAMESPACED_ABSOLUTE_TOPICS, composed_node_kwargs
    context = rclpy.Context()
    rclpy.init(args=["flexlink-bringup"], context=context)
    try:
        kwargs = composed_node_kwargs({"cli_args": cli_args})
        node = Node("remap_probe", context=context, start_parameter_services=False, **kwargs)
        try:
            return {t: node.resolve_topic_name(t) for t in NAMESPACED_ABSOLUTE_TOPICS}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("cli_args, clock, diagnostics", [
    (["--ros-args", "-p", "x:=1"], "/clock", "/diagnostics"),
    (["--ros-args", "-r", "__ns:=/rig2", "-p", "x:=1"], "/rig2/clock", "/rig2/diagnostics"),
    (["--ros-args", "-r", "__ns:=/rig2", "-r", "/diagnostics:=/all_diagnostics"],
     "/rig2/clock", "/all_diagnostics"),
])
def test_a_composed_node_in_a_namespace_resolves_clock_and_diagnostics_in_it(cli_args, clock,
                                                                             diagnostics):
    """The bring-up's --composed mode (and bench_loop's composed chain) in a namespace: the
    remaps ride on each node's own arguments. Before, they were added to the process's arguments
    only, which hold no namespace, so a composed rig published on the root's /diagnostics."""
    assert _resolved_composed(cli_args) == {"/clock": clock, "/diagnostics": diagnostics}
