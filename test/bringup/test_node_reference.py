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
def test_every_node_executable_is_in_the_reference_and_installed():
    """The node-role table (flexlink_bringup.node_roles) against the reference's nodes and the
    installed distribution's console scripts (what setup.py made of the table)."""
    from importlib.metadata import distribution

    from flexlink_bringup.node_reference import NODES
    from flexlink_bringup.node_roles import NODE_ROLES
    ros_nodes = {r.executable for r in NODE_ROLES if r.ros}
    assert set(NODES) == ros_nodes
    scripts = {ep.name: ep.value for ep in distribution("flexlink").entry_points
               if ep.group == "console_scripts"}
    for r in NODE_ROLES:
        assert scripts.get(r.executable) == r.entry_point, r
    text = DOC.read_text()
    for name in ros_nodes:
        assert f"## {name}\n" in text


def test_the_node_roles_cover_every_controller_and_stop_the_plant_first():
    """Every registered controller has a row with role "controller", loop and restartable;
    the plants stop before anything that commands them, the recorder last."""
    from flexlink_bringup.node_roles import NODE_ROLES, STOP_ORDER, role
    from flexlink_control.construction import CONTROLLERS
    for kind in CONTROLLERS.values():
        r = role(kind.node)
        assert (r.kind, r.loop, r.restartable) == ("controller", True, True), r
    plants = [i for i, r in enumerate(NODE_ROLES) if r.kind == "plant"]
    commanders = [i for i, r in enumerate(NODE_ROLES)
                  if r.kind in ("controller", "excitation", "estimator")]
    assert max(plants) < min(commanders)
    assert STOP_ORDER[-1] == "recorder_node"
