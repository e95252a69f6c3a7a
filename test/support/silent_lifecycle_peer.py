"""A managed node whose ``change_state`` answers never reach the client: a misbehaving peer.

Written from the lifecycle services' contract (``lifecycle_msgs``: ``~/change_state``,
``~/get_state``), not from flexlink's ``ManagedNode``: a plain rclpy node serving the two
services itself. It takes every configure and activate it is asked for (its state changes at
once) and withholds the answer until it is stopped, which is what a client sees when the
middleware dropped the response; it withholds the answer to the first ``get_state`` after each
of them too (lost as well), and answers the ones after it. It carries the bring-up's
process contract (``~/process`` from its start, ``~/ready`` once active), so a lifecycle
manager drives it as one of its own nodes.

Each request is printed as it arrives (``change_state configure``, ``get_state held``,
``get_state``), for the test to count.

Usage: ``python silent_lifecycle_peer.py NAME NAMESPACE``
"""
import sys
import threading

import rclpy
from lifecycle_msgs.msg import State
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

from flexlink_ros.readiness import announce_process, announce_ready

#: transition label -> (the state it starts from, the state it ends in), lifecycle_msgs/State
_TRANSITIONS = {"configure": (State.PRIMARY_STATE_UNCONFIGURED, State.PRIMARY_STATE_INACTIVE),
                "activate": (State.PRIMARY_STATE_INACTIVE, State.PRIMARY_STATE_ACTIVE)}
_LABELS = {State.PRIMARY_STATE_UNCONFIGURED: "unconfigured",
           State.PRIMARY_STATE_INACTIVE: "inactive", State.PRIMARY_STATE_ACTIVE: "active"}


def main() -> None:
    name, namespace = sys.argv[1], sys.argv[2]
    rclpy.init()
    node = Node(name, namespace=namespace)
    state = [State.PRIMARY_STATE_UNCONFIGURED]
    hold_next_query = [False]
    stopping = threading.Event()
    group = ReentrantCallbackGroup()   # get_state is served while other requests are held

    def hold_the_answer():
        # The client sees what a dropped response looks like; the answer goes only at the stop.
        while not stopping.wait(0.1) and rclpy.ok():
            pass

    def change_state(request, response):
        label = request.transition.label
        print(f"change_state {label}", flush=True)
        start, goal = _TRANSITIONS.get(label, (None, None))
        response.success = state[0] == start
        if response.success:
            state[0] = goal
            hold_next_query[0] = True
            if goal == State.PRIMARY_STATE_ACTIVE:
                announce_ready(node)
        hold_the_answer()
        return response

    def get_state(request, response):
        response.current_state = State(id=state[0], label=_LABELS[state[0]])
        if hold_next_query[0]:
            hold_next_query[0] = False
            print("get_state held", flush=True)
            hold_the_answer()
        else:
            print("get_state", flush=True)
        return response

    node.create_service(ChangeState, "~/change_state", change_state, callback_group=group)
    node.create_service(GetState, "~/get_state", get_state, callback_group=group)
    announce_process(node)
    print("peer up", flush=True)
    # a thread for each held request (two transitions, two queries) and the answering ones
    executor = MultiThreadedExecutor(num_threads=8)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        stopping.set()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
