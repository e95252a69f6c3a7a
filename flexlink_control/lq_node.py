"""lq_node: LQ with integral action (paper section VII) behind ``estimated_state`` -> ``torque_command``.

Thin: builds :class:`flexlink_control.lq.LQIntegral` from the parameters (``settings_file``: a
preset of ``config/``, default ``lq``, or a YAML path), as the offline experiment does, with the nonlinear gravity equilibrium at the set-point as
feed-forward, and lets :class:`ControllerNode` do the message handling.
"""
from __future__ import annotations

from flexlink_ros.node_main import run

from .controller_node_base import ControllerNode

__all__ = ["LQNode", "main"]


class LQNode(ControllerNode):
    """``LQIntegral`` as a node (parameters: see ``COMMON_PARAMETERS``)."""

    DEFAULT_SETTINGS = "lq"

    def __init__(self, **node_kwargs):
        super().__init__("lq_node", **node_kwargs)

    def build_controller(self):
        from flexlink_sim.scenarios import config_path

        from .lq import LQIntegral, LQSettings

        settings = LQSettings.from_yaml(config_path(self.params["settings_file"]))
        model = self.model

        def equilibrium(q_ref):
            eq = model.equilibrium(q_ref)
            return eq.x, eq.torque

        return LQIntegral(self.dlin, settings, equilibrium=equilibrium)


def main(args=None) -> int:
    return run(LQNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
