"""A client of one managed node's standard lifecycle services (``lifecycle_msgs``).

What ``ros2 lifecycle set/get`` does, from any rclpy node: ``~/change_state``
(``lifecycle_msgs/srv/ChangeState``, the transition given by its label, so ``shutdown`` works
from every state) and ``~/get_state`` (``lifecycle_msgs/srv/GetState``). Used by the bring-up
(:mod:`flexlink_bringup.lifecycle_manager`) and the tests; the nodes' side is
:mod:`flexlink_ros.managed_node`.
"""
from __future__ import annotations

__all__ = ["LifecycleClient", "TRANSITIONS"]

#: The transitions a client asks for, by label (lifecycle_msgs/msg/Transition).
TRANSITIONS = ("configure", "activate", "deactivate", "cleanup", "shutdown")


class LifecycleClient:
    """ChangeState and GetState clients of the managed node ``target`` on ``node``.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the clients (spun by its caller).
    target : str
        The managed node's fully qualified name, e.g. ``/rig1/sim_node``.
    """

    def __init__(self, node, target: str):
        from lifecycle_msgs.srv import ChangeState, GetState
        self.target = target
        self._change = node.create_client(ChangeState, f"{target}/change_state")
        self._get = node.create_client(GetState, f"{target}/get_state")

    def services_ready(self) -> bool:
        """Both services have a server (the node's process is up)."""
        return self._change.service_is_ready() and self._get.service_is_ready()

    def change_async(self, transition: str):
        """Ask for ``transition`` (one of :data:`TRANSITIONS`); a future of the response,
        whose ``success`` says whether the node took it."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        if transition not in TRANSITIONS:
            raise ValueError(f"unknown transition {transition!r}: expected one of {TRANSITIONS}")
        return self._change.call_async(ChangeState.Request(transition=Transition(label=transition)))

    def state_async(self):
        """A future of the ``GetState`` response (``current_state.label``)."""
        from lifecycle_msgs.srv import GetState
        return self._get.call_async(GetState.Request())

    def forget(self, future) -> None:
        """Stop waiting for the answer of ``future`` (from :meth:`state_async`): the client
        drops its record of the request, so an answer that was lost leaves nothing behind."""
        self._get.remove_pending_request(future)
