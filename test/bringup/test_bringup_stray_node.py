"""A node of one of the bring-up's names that the bring-up did not start (issue 27).

A person left an ``estimator_node`` running by hand in the domain and namespace of a bring-up.
The bring-up must not drive it (a lifecycle request reaches every server of the service), must
not hang, and must say which node is in the way: exit 1 naming the node, its process and the
domain, no child left alive, the stray node untouched. Real processes over the real
middleware: the stray node, then ``flexlink-bringup --lockstep`` (its real children).
"""
from __future__ import annotations

import os
import re
import time

import pytest

from flexlink_ros.lifecycle_client import LifecycleClient
from support.ros_process import NodeProcess, RosProbe

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]

#: Bounds a hang only (a stray node answering the wait for its transitions would be one).
HANG_S = 120.0
#: What the refusal may take [s]. It waits for nothing of its own: it comes at the supervisor's
#: first poll after the stray's latched ~/process reached the bring-up's listener, while the
#: bring-up's own children still import rclpy. What the run then costs is its orderly stop of
#: the (at most 3) children it had started: each is signalled in turn and escalated after 5 s of
#: idling under SIGINT and 5 s under SIGTERM (the supervisor's defaults), 30 s of waiting at
#: worst, plus the bring-up's own start-up (~1 s of CPU, a few s at load 15). Before the fix the
#: bring-up sent the stray its configure and waited for its children's words: 27 s on a quiet
#: machine (and a hang when the stray did not answer).
REFUSAL_BOUND_S = 45.0


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _state(probe: RosProbe, target: str) -> str:
    client = LifecycleClient(probe.node, target)
    assert probe.spin_until(client.services_ready, 30), f"{target}'s lifecycle services"
    future = client.state_async()
    assert probe.spin_until(future.done, 30), f"{target}'s get_state"
    return future.result().current_state.label


def test_a_stray_node_of_the_same_name_fails_the_bringup_naming_it_and_is_left_untouched(tmp_path):
    namespace = "rig_stray"
    # The stray waits unconfigured (autostart false): a configure that reached it would show
    # in its state (inactive), not only in its log.
    stray = NodeProcess(["estimator_node", "--ros-args", "-r", f"__ns:=/{namespace}",
                         "-p", "autostart:=false"])
    with stray, RosProbe("stray_watch") as probe:
        target = f"/{namespace}/estimator_node"
        assert _state(probe, target) == "unconfigured"
        t0 = time.monotonic()
        run = NodeProcess(["flexlink-bringup", "--lockstep", "--controller", "lq",
                           "--namespace", namespace])
        with run:
            code = run.wait(HANG_S)
        took = time.monotonic() - t0
        out = run.output
        domain = os.environ["ROS_DOMAIN_ID"]
        assert code == 1, out[-3000:]
        assert (f"a node {target} (pid {stray.pid}) already runs in domain {domain}, not "
                f"started by this bring-up; stop it or use another --namespace or "
                f"ROS_DOMAIN_ID") in out, out[-3000:]
        assert took < REFUSAL_BOUND_S, (took, out[-3000:])
        children = {n: int(p) for n, p in re.findall(r"\[bringup\] started (\w+) \(pid (\d+)\)",
                                                      out)}
        assert "estimator_node" in children, out[-3000:]     # its own was started, then stopped
        assert not [n for n, p in children.items() if _alive(p)]
        # Untouched: still running, still unconfigured, no request in its log.
        assert stray.poll() is None
        assert _state(probe, target) == "unconfigured"
        assert "lifecycle" not in stray.output.replace("a lifecycle client", ""), stray.output
