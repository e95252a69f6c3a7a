"""The bring-up's lifecycle manager against real processes (issue 27).

- A node of one of the bring-up's names that the bring-up did not start. A person left an
  ``estimator_node`` running by hand in the domain and namespace of a bring-up, or starts one
  while the run goes. The bring-up must not drive it (a lifecycle request reaches every server
  of the service), must not hang, and must say which node is in the way: exit 1 naming the
  node, its process and the domain, no child left alive, the stray node untouched. Real
  processes over the real middleware: the stray node and ``flexlink-bringup --lockstep`` (its
  real children), in either order.
- Every managed node's transitions are in a ``--record`` bag, from the first: the recorder
  subscribes their ``transition_event`` at its start and the manager configures a node only once
  that subscription is in the graph (the events are volatile).
- A node whose ``change_state`` answers never arrive (a response the middleware dropped), nor
  the answer to the first ``get_state`` after each: the manager finds each transition taken
  from a later ``get_state`` and the start goes on, without asking for a transition twice.
  The peer (test/support/silent_lifecycle_peer.py) is a real process written from the
  lifecycle services' contract, not from flexlink's node.

The stand-in-client tests of the manager's order and refusals: test_bringup_lifecycle.py.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from flexlink_bringup.supervisor import process_parent
from flexlink_ros.lifecycle_client import LifecycleClient
from support.ros_process import START_TIMEOUT_S, NodeProcess, RosProbe, ask_until_answered

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]

#: Bounds a hang only (a stray node answering the wait for its transitions would be one).
HANG_S = 120.0
#: What the refusal may take [s], from the later of the two starts. It waits for nothing of its
#: own: it comes at the supervisor's first poll after the stray's latched ~/process (or its
#: services) reached the bring-up's listener. That is discovery, with no deadline of its own:
#: the later process's start-up (~1 s of CPU, a few s at load 15) and a few Fast DDS
#: announcements. Seen at load ~6 (a stray started before the bring-up): after the bring-up's
#: own estimator_node was active, the run under way. What the run then costs is its orderly
#: stop of the (at most 4) children it had started: each is signalled in turn and escalated
#: after 5 s of idling under SIGINT and 5 s under SIGTERM (the supervisor's defaults), 40 s of
#: waiting at worst. Before the fix the bring-up sent the stray its configure and waited for its
#: children's words: 27 s on a quiet machine (and a hang when the stray did not answer).
REFUSAL_BOUND_S = 60.0
#: The bring-up's run [s of simulated time]: far longer than the refusal, so a run that ends on
#: its own (exit 0) is a stray that was never noticed, whatever the load.
RUN_S = 600.0


def _state(probe: RosProbe, target: str) -> str:
    client = LifecycleClient(probe.node, target)
    assert probe.spin_until(client.services_ready, START_TIMEOUT_S), f"{target}'s lifecycle services"
    response = ask_until_answered(client.state_async, probe.spin_until)
    assert response is not None, f"no answer to {target}'s get_state"
    return response.current_state.label


@pytest.mark.parametrize("stray_first", [True, False], ids=["stray-before", "stray-mid-run"])
def test_a_stray_node_of_the_same_name_fails_the_bringup_naming_it_and_is_left_untouched(
        tmp_path, stray_first):
    namespace = "rig_stray"
    target = f"/{namespace}/estimator_node"
    scenario = tmp_path / "long.yaml"
    scenario.write_text(f"steps:\n  - {{t: 0.0, q_ref_deg: 0.0}}\n  - {{t: 0.1, q_ref_deg: 3.0}}\n"
                        f"duration_s: {RUN_S}\n")
    # The stray waits unconfigured (autostart false): a configure that reached it would show
    # in its state (inactive), not only in its log. A NodeProcess starts as it is made.
    def start_stray():
        return NodeProcess(["estimator_node", "--ros-args", "-r", f"__ns:=/{namespace}",
                            "-p", "autostart:=false"])

    def start_run():
        return NodeProcess(["flexlink-bringup", "--lockstep", "--controller", "lq", "--scenario",
                            str(scenario), "--namespace", namespace, "--no-report"])
    with ExitStack() as started, RosProbe("stray_watch") as probe:
        if stray_first:
            stray = started.enter_context(start_stray())
            assert _state(probe, target) == "unconfigured"
            t0 = time.monotonic()
            run = started.enter_context(start_run())
        else:   # the run under way: its plant is the last node the bring-up waits for
            run = started.enter_context(start_run())
            assert run.wait_for_output("[bringup] sim_node ready", HANG_S), run.output[-3000:]
            t0 = time.monotonic()
            stray = started.enter_context(start_stray())
        try:
            code = run.wait(HANG_S)
        except subprocess.TimeoutExpired:
            # what the bring-up said, and what the stray did, is the diagnosis
            pytest.fail(f"the bring-up neither refused the stray nor ended in {HANG_S} s:\n"
                        f"{run.output[-4000:]}\n--- the stray:\n{stray.output[-2000:]}")
        took = time.monotonic() - t0
        out = run.output
        domain = os.environ["ROS_DOMAIN_ID"]
        assert code == 1, out[-3000:]
        # Named by its pid when its ~/process reached the bring-up first, else by its services;
        # a run under way names it by its ~/process only (lifecycle_manager.check_strays).
        named = f"pid {stray.pid}|2 servers of its services" if stray_first else f"pid {stray.pid}"
        assert re.search(rf"a node {target} \(({named})\) already runs in domain {domain}, not "
                         rf"started by this bring-up; stop it or use another --namespace or "
                         rf"ROS_DOMAIN_ID", out), out[-3000:]
        assert took < REFUSAL_BOUND_S, (took, out[-3000:])
        children = {n: int(p) for n, p in re.findall(r"\[bringup\] started (\w+) \(pid (\d+)\)",
                                                      out)}
        assert "estimator_node" in children, out[-3000:]     # its own was started, then stopped
        # process_parent: None once a process is gone (or a zombie)
        assert not [n for n, p in children.items() if process_parent(p) is not None]
        # Untouched: still running, still unconfigured, no request in its log.
        assert stray.poll() is None
        assert _state(probe, target) == "unconfigured"
        assert "lifecycle" not in stray.output.replace("a lifecycle client", ""), stray.output


#: What configure then activate publish on ~/transition_event (rcl_lifecycle: one event into
#: the transition state, one out of it), in this order.
CONFIGURE_ACTIVATE = [("unconfigured", "configuring"), ("configuring", "inactive"),
                      ("inactive", "activating"), ("activating", "active")]


def test_a_recorded_bringup_has_every_managed_nodes_transitions_in_order(tmp_path):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text("steps:\n  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.1, q_ref_deg: 3.0}\n"
                        "duration_s: 0.5\n")
    run = NodeProcess(["flexlink-bringup", "--lockstep", "--controller", "lq", "--scenario",
                       str(scenario), "--record", str(tmp_path / "runs"), "--no-report"])
    with run:
        code = run.wait(HANG_S * 2)
    assert code == 0, run.output[-3000:]
    bag, = (tmp_path / "runs").glob("*/bag")
    events: dict = {}
    with AnyReader([Path(bag)]) as reader:
        connections = [c for c in reader.connections if c.topic.endswith("/transition_event")]
        for c, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, c.msgtype)
            events.setdefault(c.topic, []).append((msg.start_state.label, msg.goal_state.label))
    managed = ("estimator_node", "lq_node", "sim_node")
    assert sorted(events) == [f"/{n}/transition_event" for n in managed], events
    for topic, seen in events.items():
        # The stop (SIGINT) ends the nodes without driving transitions; if it did, they would
        # follow from "active" (deactivate, shutdown).
        assert seen[:4] == CONFIGURE_ACTIVATE, (topic, seen)
        assert all(start not in ("unconfigured", "configuring") for start, _ in seen[4:]), seen


PEER = Path(__file__).resolve().parents[1] / "support" / "silent_lifecycle_peer.py"


def test_a_node_whose_transition_answers_never_come_is_configured_and_activated_from_its_state():
    """The manager, as the bring-up runs it (its listener, the real clients), against a peer
    that takes configure and activate at once and never answers them, nor the first get_state
    after each: the node is active and its ~/ready arrives, each transition asked exactly once
    and found through the get_state asked after the lost one (the peer, idle while it holds
    the answers, would otherwise fail the start after REQUEST_IDLE_S)."""
    from flexlink_bringup.lifecycle_manager import REQUEST_IDLE_S, LifecycleManager
    from flexlink_ros.readiness import ReadinessListener
    namespace, name = f"lost_answers_{os.getpid()}", "sim_node"
    with NodeProcess([sys.executable, str(PEER), name, namespace]) as peer:
        assert peer.wait_for_output("peer up"), peer.output
        pid = peer.proc.pid
        with ReadinessListener(namespace) as listener:
            listener.watch(name)    # as the bring-up does for each node it waits for
            manager = LifecycleManager(listener, [name], ours=lambda p: p == pid)
            # The supervisor's poll (every 0.05 s, its default poll_s): each ready() moves the
            # transitions on, and raises ChildFailed if the start fails (a request neither
            # answered nor found taken while the peer idles for REQUEST_IDLE_S). The bound
            # covers discovery (START_TIMEOUT_S) and, per transition, the idle limit.
            deadline = time.monotonic() + START_TIMEOUT_S + 2 * REQUEST_IDLE_S
            status = None
            while status is None and time.monotonic() < deadline:
                status = manager.ready(name, pid)
                time.sleep(0.05)
            state = dict(manager.state)
        peer_output = peer.output
    assert status is not None and state == {name: "active"}, (state, peer_output[-2000:])
    assert status["pid"] == str(pid)
    requests = [line for line in peer_output.splitlines() if line.startswith(("change_state",
                                                                                "get_state"))]
    # each transition asked once; its first query lost too, so asked again, and answered
    changes = [line for line in requests if line.startswith("change_state")]
    assert changes == ["change_state configure", "change_state activate"], peer_output[-2000:]
    for transition in ("configure", "activate"):
        after = requests[requests.index(f"change_state {transition}") + 1:]
        assert after[:2] == ["get_state held", "get_state"], (transition, requests)
