"""A node started in a namespace moves /clock and /diagnostics into it (issue 30): how rcl
resolves the names with the remaps node_main adds, in-process (no discovery; well under a
second). The two-rig bring-up test (test/bringup/test_bringup.py) shows it end to end."""
from __future__ import annotations

import pytest


def _resolved(process_args: list[str], cli_args: list[str] | None = None) -> dict[str, str]:
    """How a node resolves /clock and /diagnostics: in a process of its own (``process_args``
    with node_main's remaps, as ``run`` starts it), or composed (``cli_args`` with
    ``composed_node_kwargs``, as ``run_composed`` builds each node of one process)."""
    import rclpy
    from rclpy.node import Node

    from flexlink_ros.node_main import (NAMESPACED_ABSOLUTE_TOPICS, composed_node_kwargs,
                                        namespace_remaps)
    context = rclpy.Context()
    rclpy.init(args=process_args + namespace_remaps(process_args), context=context)
    try:
        kwargs = composed_node_kwargs({"cli_args": cli_args}) if cli_args else {}
        node = Node("remap_probe", context=context, start_parameter_services=False, **kwargs)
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
    assert _resolved(["flexlink-bringup"], cli_args) == {"/clock": clock, "/diagnostics": diagnostics}
