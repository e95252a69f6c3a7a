"""controller_node: a controller from outside the package behind ``estimated_state`` ->
``torque_command``.

The same node as ``mpc_node`` and ``lq_node`` (:class:`ControllerNode`: the same policies, the
settings as parameters), with the controller named by the read-only parameter ``controller``:
an entry point of the group ``flexlink.controllers`` (an installed plugin), or
``package.module:ATTRIBUTE`` naming a :class:`flexlink_control.construction.ControllerKind` in a
module on the node's Python path (docs/extending.md).
"""
from __future__ import annotations

from flexlink_control.construction import GENERIC_CONTROLLER_NODE
from flexlink_ros.controller_node_base import ControllerNode
from flexlink_ros.node_main import run

__all__ = ["PluginControllerNode", "main"]


class PluginControllerNode(ControllerNode):
    """The controller of the parameter ``controller`` as a node (other parameters: see
    :mod:`flexlink_ros.controller_node_base`)."""

    def __init__(self, **node_kwargs):
        super().__init__(GENERIC_CONTROLLER_NODE, None, **node_kwargs)


def main(args=None) -> int:
    return run(PluginControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
