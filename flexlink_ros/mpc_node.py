"""mpc_node: the incremental MPC (paper section IV) behind ``estimated_state`` -> ``torque_command``.

Thin: the controller is built by :mod:`flexlink_control.construction` (as the offline
experiment builds it) from ``settings_file`` (default preset ``mpc_test1``) and the setting
parameters; :class:`ControllerNode` does the message handling. The output reference at a
set-point is the nonlinear gravity equilibrium ``[u_mid_e(q_ref), q_ref]``, so the hub reaches
the set-point without steady-state error.
"""
from __future__ import annotations

from flexlink_ros.node_main import run

from flexlink_ros.controller_node_base import ControllerNode

__all__ = ["MPCNode", "main"]


class MPCNode(ControllerNode):
    """``IncrementalMPC`` as a node (parameters: see :mod:`flexlink_ros.controller_node_base`)."""

    def __init__(self, **node_kwargs):
        super().__init__("mpc_node", "mpc", **node_kwargs)


def main(args=None) -> int:
    return run(MPCNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
