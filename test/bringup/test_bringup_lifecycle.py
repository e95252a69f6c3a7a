"""flexlink-bringup drives the managed nodes' lifecycle (flexlink_bringup.lifecycle_manager):
the order of the transitions and a refusal, with stand-in clients (no ROS). The real bring-up
failing on a refused configure, named within 10 s: test/system/test_bringup_stop.py."""
from __future__ import annotations

import os
from concurrent.futures import Future

import pytest

from flexlink_bringup.lifecycle_manager import LifecycleManager
from flexlink_bringup.node_roles import ACTIVATION_ORDER, STOP_ORDER
from flexlink_bringup.supervisor import ChildFailed


#: The pid each node's process announced on ~/process (children of the test).
_PIDS = {"lq_node": [1], "estimator_node": [2], "sim_node": [3]}


class _Graph:
    servers = 1                                   # change_state servers of each name

    def count_services(self, _name):
        return self.servers


class _Listener:
    namespace = "rig1"

    def __init__(self):
        self.node, self.pids = _Graph(), {k: list(v) for k, v in _PIDS.items()}

    def watch_process(self, name):
        pass

    def process_pids(self, name):
        return self.pids[name]

    def status(self, name, pid):
        return {"pid": str(pid)}


class _Client:
    """A managed node's services as the manager sees them: up or not, and each request's
    future, answered by the test."""

    def __init__(self, log, name):
        self.name, self.log, self.up, self.futures = name, log, False, {}
        self.queries = []           # get_state futures, apart from the log of transitions
        self.forgotten = []         # the queries the manager gave up on

    def services_ready(self):
        return self.up

    def change_async(self, transition):
        self.log.append((self.name, transition))
        self.futures[transition] = Future()
        return self.futures[transition]

    def state_async(self):
        self.queries.append(Future())
        return self.queries[-1]

    def forget(self, future):
        self.forgotten.append(future)


class _Answer:
    def __init__(self, success):
        self.success = success


class _State:
    """A GetState response: ``current_state.label``."""

    def __init__(self, label):
        self.current_state = type("State", (), {"label": label})()


def _manager(names):
    log, clients = [], {}

    def client(_node, name):
        clients[name] = _Client(log, name)
        return clients[name]
    return LifecycleManager(_Listener(), names, client=client,
                            ours=lambda pid: pid in (1, 2, 3)), clients, log


def test_activation_order_is_the_stop_order_reversed_with_the_plant_last():
    managed = [n for n in STOP_ORDER if n in ACTIVATION_ORDER]
    assert list(ACTIVATION_ORDER) == managed[::-1]
    assert ACTIVATION_ORDER[0] == "estimator_node"
    assert ACTIVATION_ORDER.index("sim_node") > ACTIVATION_ORDER.index("mpc_node")


def test_each_node_is_configured_when_it_answers_and_activated_only_after_those_before_it():
    names = ("estimator_node", "lq_node", "sim_node")
    manager, clients, log = _manager(names)
    est, lq, sim = (clients[f"/rig1/{n}"] for n in names)
    lq.up = True                                  # the controller's process answers first
    assert manager.ready("lq_node", 1) is None
    assert log == [("/rig1/lq_node", "configure")]
    lq.futures["configure"].set_result(_Answer(True))
    est.up = sim.up = True
    assert manager.ready("lq_node", 1) is None    # configured, but the estimator is not active
    assert sorted(log[1:]) == [("/rig1/estimator_node", "configure"),
                               ("/rig1/sim_node", "configure")]
    sim.futures["configure"].set_result(_Answer(True))
    est.futures["configure"].set_result(_Answer(True))
    manager.ready("sim_node", 3)
    assert log[3:] == [("/rig1/estimator_node", "activate")]      # the plant waits its turn
    est.futures["activate"].set_result(_Answer(True))
    assert manager.ready("estimator_node", 2) == {"pid": "2"}
    assert log[4:] == [("/rig1/lq_node", "activate")]
    assert manager.ready("sim_node", 3) is None
    lq.futures["activate"].set_result(_Answer(True))
    manager.ready("lq_node", 1)
    assert log[5:] == [("/rig1/sim_node", "activate")]
    sim.futures["activate"].set_result(_Answer(True))
    assert manager.ready("sim_node", 3) == {"pid": "3"}


def test_a_refused_transition_fails_every_condition_naming_the_node():
    manager, clients, _ = _manager(("estimator_node", "lq_node"))
    for c in clients.values():
        c.up = True
    manager.ready("lq_node", 1)
    clients["/rig1/estimator_node"].futures["configure"].set_result(_Answer(False))
    for name in ("lq_node", "estimator_node"):     # whichever the supervisor asks about
        with pytest.raises(ChildFailed) as failed:
            manager.ready(name, 1)
        assert failed.value.name == "estimator_node" and failed.value.what == "configure"
        assert failed.value.marker == "lifecycle configure failed"


def test_a_lost_answer_is_found_from_the_nodes_state_and_the_start_goes_on(monkeypatch):
    """rmw_fastrtps can drop a service response for good (lifecycle_manager's docstring). While
    a request is unanswered, the node's get_state is asked every STATE_QUERY_S (on the
    manager's clock, set by the test here): a state short of the goal, or a query that failed
    or is still unanswered by then (lost too), is asked again, one query out at a time, and
    never a second change_state; the goal state counts as the answer, for configure and for
    activate alike."""
    import types

    import flexlink_bringup.lifecycle_manager as lifecycle_manager
    clock = [0.0]
    monkeypatch.setattr(lifecycle_manager, "time",
                        types.SimpleNamespace(monotonic=lambda: clock[0]))
    every = lifecycle_manager.STATE_QUERY_S
    manager, clients, log = _manager(("estimator_node", "lq_node"))
    est, lq = clients["/rig1/estimator_node"], clients["/rig1/lq_node"]
    est.up = lq.up = True
    manager.ready("lq_node", 1)
    lq.futures["configure"].set_result(_Answer(True))
    assert manager.ready("estimator_node", 2) is None     # no answer from the estimator yet
    assert est.queries == [] and lq.queries == []          # none before STATE_QUERY_S
    clock[0] = every
    manager.ready("estimator_node", 2)
    assert len(est.queries) == 1 and lq.queries == []
    clock[0] = 1.5 * every
    manager.ready("estimator_node", 2)
    assert len(est.queries) == 1                           # one query out at a time
    est.queries[0].set_result(_State("unconfigured"))      # still configuring
    manager.ready("estimator_node", 2)
    assert len(est.queries) == 1                           # asked again only STATE_QUERY_S on
    clock[0] = 2 * every
    manager.ready("estimator_node", 2)
    est.queries[1].set_exception(RuntimeError("the query failed"))
    clock[0] = 3 * every
    manager.ready("estimator_node", 2)
    assert len(est.queries) == 3 and est.forgotten == []
    clock[0] = 4 * every                                   # its answer never came: lost
    manager.ready("estimator_node", 2)
    assert len(est.queries) == 4 and est.forgotten == [est.queries[2]]
    assert manager.state["estimator_node"] == "configuring"
    est.queries[3].set_result(_State("inactive"))          # configured; its answer was lost
    manager.ready("estimator_node", 2)
    assert log[-1] == (est.name, "activate") and manager.state["estimator_node"] == "activating"
    assert manager.ready("estimator_node", 2) is None
    clock[0] = 5 * every
    manager.ready("estimator_node", 2)
    est.queries[-1].set_result(_State("active"))
    assert manager.ready("estimator_node", 2) == {"pid": "2"}
    assert log[-1] == (lq.name, "activate")               # the next node, in the order
    assert log.count((est.name, "configure")) == 1 and log.count((est.name, "activate")) == 1
    est.futures["configure"].set_result(_Answer(True))     # a late answer changes nothing
    assert manager.ready("estimator_node", 2) == {"pid": "2"}


def test_a_node_of_the_same_name_from_another_process_fails_the_start_before_any_request():
    """The stray is seen on ~/process (a running process not started by the run), or as a
    second server of change_state: no request is sent, and the failure names it. The real
    processes: test/bringup/test_bringup_lifecycle_processes.py."""
    manager, clients, log = _manager(("estimator_node", "lq_node"))
    for c in clients.values():
        c.up = True
    manager._listener.pids["estimator_node"] = [os.getpid(), 2]    # a running foreign process
    with pytest.raises(ChildFailed) as failed:
        manager.ready("lq_node", 1)
    assert failed.value.name == "estimator_node" and log == []
    assert f"/rig1/estimator_node (pid {os.getpid()}) already runs" in failed.value.reason
    manager, clients, log = _manager(("estimator_node",))
    clients["/rig1/estimator_node"].up = True
    manager._listener.node.servers = 2
    with pytest.raises(ChildFailed, match=r"a node /rig1/estimator_node \(2 servers of its "
                                          r"services\) already runs"):
        manager.ready("estimator_node", 2)
    assert log == []


def test_a_node_is_not_configured_before_its_own_process_announced_itself():
    manager, clients, log = _manager(("estimator_node",))
    clients["/rig1/estimator_node"].up = True     # services up: another process's, maybe
    manager._listener.pids["estimator_node"] = []
    assert manager.ready("estimator_node", 2) is None and log == []
    manager._listener.pids["estimator_node"] = [2]
    manager.ready("estimator_node", 2)
    assert log == [("/rig1/estimator_node", "configure")]


def test_a_stray_announced_once_the_run_is_under_way_fails_the_run_check():
    """Discovery has no deadline: a stray's ~/process can arrive after the run's own node of
    the name is active (or the stray is started mid-run). check_strays, asked every poll to the
    end of the run, fails then; a second server of a service alone does not (a killed and
    restarted node leaves one in the graph until its lease runs out)."""
    manager, clients, log = _manager(("estimator_node",))
    est = clients["/rig1/estimator_node"]
    est.up = True
    manager.ready("estimator_node", 2)
    est.futures["configure"].set_result(_Answer(True))
    manager.ready("estimator_node", 2)
    est.futures["activate"].set_result(_Answer(True))
    assert manager.ready("estimator_node", 2) == {"pid": "2"}
    manager._listener.node.servers = 2                  # the restarted node's predecessor
    manager.check_strays()
    manager._listener.pids["estimator_node"] = [2, os.getpid()]    # a running foreign process
    with pytest.raises(ChildFailed) as failed:
        manager.check_strays()
    assert failed.value.name == "estimator_node" and failed.value.what == "run alone"
    assert f"/rig1/estimator_node (pid {os.getpid()}) already runs" in failed.value.reason
    assert log == [("/rig1/estimator_node", "configure"), ("/rig1/estimator_node", "activate")]
    with pytest.raises(ChildFailed):                    # and every later condition fails too
        manager.ready("estimator_node", 2)
