"""mpc_node: the incremental MPC (paper section IV) behind ``estimated_state`` -> ``torque_command``.

Thin: builds :class:`flexlink_control.mpc.IncrementalMPC` from the parameters (``settings_file``:
a preset of ``config/`` such as ``mpc_test1`` (default) or ``mpc_test2``, or a YAML path), as
:func:`flexlink_sim.experiment.run_closed_loop` does, and lets :class:`ControllerNode` do the message
handling. The output reference at a set-point is the nonlinear gravity equilibrium
``[u_mid_e(q_ref), q_ref]``, so the hub reaches the set-point without steady-state error.
"""
from __future__ import annotations

from flexlink_ros.node_main import run

from .controller_node_base import ControllerNode

__all__ = ["MPCNode", "main"]


class MPCNode(ControllerNode):
    """``IncrementalMPC`` as a node (parameters: see ``COMMON_PARAMETERS``)."""

    DEFAULT_SETTINGS = "mpc_test1"

    def __init__(self, **node_kwargs):
        super().__init__("mpc_node", **node_kwargs)

    def build_controller(self):
        from flexlink_sim.scenarios import config_path

        from .mpc import IncrementalMPC
        from .mpc_settings import MPCSettings

        settings = MPCSettings.from_yaml(config_path(self.params["settings_file"]))
        model = self.model
        return IncrementalMPC(self.dlin, settings,
                              reference=lambda q_ref: model.outputs(model.equilibrium(q_ref).x))


def main(args=None) -> int:
    return run(MPCNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
