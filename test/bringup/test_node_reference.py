"""docs/nodes.md is what flexlink-node-reference writes from the nodes' declared parameters: a
node whose parameters changed without the reference being regenerated fails here."""
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[2] / "docs" / "nodes.md"


@pytest.mark.ros
def test_nodes_md_is_up_to_date():
    from flexlink_bringup.node_reference import render
    assert DOC.read_text() == render(), (
        "docs/nodes.md is out of date: run `flexlink-node-reference docs/nodes.md`")


@pytest.mark.ros
def test_every_node_executable_is_in_the_reference():
    """An independent list (setup.py's console scripts) against the reference's nodes."""
    import ast
    from flexlink_bringup.node_reference import NODES
    setup = (DOC.parent.parent / "setup.py").read_text()
    tree = ast.parse(setup)
    nodes = next(ast.literal_eval(n.value) for n in ast.walk(tree)
                 if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "NODES")
    ros_nodes = set(nodes) - {"udp_emulator"}        # a device emulator, not a ROS node
    assert set(NODES) == ros_nodes
    text = DOC.read_text()
    for name in ros_nodes:
        assert f"## {name}\n" in text
