"""lq_node: LQ with integral action (paper section VII) behind ``estimated_state`` -> ``torque_command``.

Thin: the controller is built by :mod:`flexlink_control.construction` (as the offline
experiment builds it) from ``settings_file`` (default preset ``lq``) and the setting
parameters, with the nonlinear gravity equilibrium at the set-point as feed-forward;
:class:`ControllerNode` does the message handling.
"""
from __future__ import annotations

from flexlink_ros.node_main import run

from flexlink_ros.controller_node_base import ControllerNode

__all__ = ["LQNode", "main"]


class LQNode(ControllerNode):
    """``LQIntegral`` as a node (parameters: see :mod:`flexlink_ros.controller_node_base`)."""

    def __init__(self, **node_kwargs):
        super().__init__("lq_node", "lq", **node_kwargs)


def main(args=None) -> int:
    return run(LQNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
