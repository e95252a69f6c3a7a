"""The bring-up's lifecycle manager: it drives the managed nodes' transitions.

What nav2's lifecycle manager does, for one run: every managed node of the run (the plant,
the estimator, the controller: :data:`flexlink_bringup.node_roles.ACTIVATION_ORDER`) is
started with ``autostart:=false``; as soon as a node's lifecycle services answer it is asked
to **configure** (each on its own, so the MPC builds its QP while the others build theirs);
then the nodes are **activated** in :data:`~flexlink_bringup.node_roles.ACTIVATION_ORDER`
(estimator, controller, plant last), each once every node before it is active. So the plant,
whose drive stays disabled until its activate, applies no torque before the controller
commands.

A node that refuses a transition (``success: false``, or no answer because its process ended)
stops the start at once: :meth:`LifecycleManager.ready` raises
:class:`~flexlink_bringup.supervisor.ChildFailed` naming the node and the transition, and the
supervisor quotes the node's own ``lifecycle <transition> failed: <reason>`` line.

Only the nodes it started: every managed node announces, latched, the pid of its process on
``~/process`` as it is made (:func:`flexlink_ros.readiness.announce_process`), before any
transition. A node is asked to configure only once its ``~/process`` came from a child of this
process and it is the only server of its ``change_state`` service in the graph. A node of one
of the run's names from any other running process (a node started by hand in the same domain
and namespace), or a second server of the service, fails the start at once, before any request
reaches it: :class:`~flexlink_bringup.supervisor.ChildFailed` naming the node, the process and
the domain. (A request would reach every server of the service, the stray node included.)
Discovery has no deadline, so a node that was already running can reach this process only
after the run's own node of the name was configured (seen at load ~6: after its activation), and
a node started by hand mid-run announces itself only then: :meth:`LifecycleManager.check_strays`
(the supervisor's run-wide ``watch``, asked every poll to the end of the run) ends the run the
moment such a node's ``~/process`` arrives.

When the run records, a node is configured only once its own ``~/process`` lists the recorder
among the subscribers of its ``transition_event`` (the recorder subscribes them from its start,
``lifecycle_nodes``; the node re-announces while unconfigured): the events are volatile, and
the bag then has every transition.

No request waits for ever: one that the node's process neither answers nor works on (no CPU
progress) for :data:`REQUEST_IDLE_S` fails the start, naming the node and the transition.
An answer that is lost does not fail it: rmw_fastrtps drops a service response when the
client's reply reader has not matched the server within 100 ms, and sends it never again (a
server can discover a client it has just met after the client discovered it). So while a
request is unanswered the node's ``get_state`` is asked every :data:`STATE_QUERY_S` (a query
changes nothing, so asking again is safe, and a query unanswered by then is asked anew; a
``change_state`` is never sent twice), and a node that reports the transition's goal state
(``inactive`` after configure, ``active`` after activate) has taken it. A refusal leaves the
node in its start state, so only its own answer (``success: false``) or the idle limit ends
the start.

Non-blocking: :meth:`LifecycleManager.ready` is the supervisor's readiness condition (asked
every poll), and each call moves the transitions on. The clients live on the
:class:`~flexlink_ros.readiness.ReadinessListener`'s node, spun by its thread.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

from flexlink_ros.lifecycle_client import LifecycleClient

from .supervisor import ChildFailed, process_cpu_seconds, process_parent

__all__ = ["LifecycleManager", "REQUEST_IDLE_S", "STATE_QUERY_S"]

#: How long a request may go unanswered while the node's process makes no CPU progress [s]. A
#: transition's step is computation (the MPC's QP build: CPU all along); its answer is one
#: message on the loopback. A process that neither answers nor computes for this long has lost
#: the request: on a 2-core machine at load 15 a runnable process still gets ~1/8 of a core,
#: i.e. the 50 ms of CPU counted as progress within ~0.4 s, far below this.
REQUEST_IDLE_S = 10.0

#: How often an unanswered request's node is asked its state [s] (module docstring): a lost
#: answer is then found within this, and a node busy with the transition (the MPC's QP build,
#: ~1 s of CPU) gets a handful of queries, each one message on the loopback.
STATE_QUERY_S = 2.0

#: The state a node is in once it took the transition.
_GOAL_STATE = {"configure": "inactive", "activate": "active"}


@dataclass
class _Request:
    """A transition asked of one node and not answered yet."""

    transition: str
    answer: object                  # the change_state future
    pid: int
    progress: list                  # [time, CPU seconds] when the process last made progress
    queried: float                  # time.monotonic() of the request, then of the latest query
    query: object = None            # the latest get_state future, while one is out


def _our_child(pid: int) -> bool:
    return process_parent(pid) == os.getpid()


class LifecycleManager:
    """Configure, then activate in order, the managed nodes ``names`` (module docstring).

    Parameters
    ----------
    listener : flexlink_ros.readiness.ReadinessListener
        Its node carries the clients; its ``~/ready`` statuses tell this run's processes apart.
    names : sequence of str
        The run's managed nodes, in activation order.
    client : callable, optional
        ``client(node, fully_qualified_name)`` -> a
        :class:`~flexlink_ros.lifecycle_client.LifecycleClient` (the default) or the like.
    ours : callable, optional
        ``ours(pid)``: process ``pid`` was started by this run (default: it is a child of this
        process, as the supervisor's children are).
    recorder : str, optional
        The run's recorder node (when it records): a node is configured only once it reports
        the recorder's subscription of its ``transition_event`` (:meth:`_recorded`), so the
        bag gets every transition (those topics are volatile: an event before the match is
        lost).
    """

    def __init__(self, listener, names, client=LifecycleClient, ours=_our_child,
                 recorder: str | None = None):
        ns = "/" + (listener.namespace or "").strip("/")
        self._listener = listener
        self._ours = ours
        self._recorder = recorder
        self._namespace = ns
        self.order = tuple(names)
        self._targets = {n: f"{ns.rstrip('/')}/{n}" for n in self.order}
        self._clients = {n: client(listener.node, self._targets[n]) for n in self.order}
        for n in self.order:
            listener.watch_process(n)
        self.state = {n: "unconfigured" for n in self.order}
        self._pending: dict = {}            # name -> its _Request
        self._pids: dict = {}               # name -> the pid of this run's process of it
        self._failure: ChildFailed | None = None
        self._lock = threading.Lock()

    def ready(self, name: str, pid: int):
        """The supervisor's condition for ``name``: its ``~/ready`` status from process ``pid``
        once the node is active, else None; raises ChildFailed once any node refused."""
        with self._lock:
            self._advance()
            if self.state[name] != "active":
                return None
        return self._listener.status(name, pid)

    def _fail(self, name: str, what: str, reason: str = "", marker: str = "") -> None:
        self._failure = ChildFailed(name, what, marker=marker, reason=reason)
        raise self._failure

    def check_strays(self) -> None:
        """Raise ChildFailed if a running process this run did not start announced one of the
        run's managed nodes (its ``~/process``), whatever their states (module docstring).

        Only the announcements count here: a second server of a node's service is also what a
        killed and restarted node leaves in the graph until its lease runs out, which is no
        stray."""
        with self._lock:
            if self._failure is not None:
                raise self._failure
            for name in self.order:
                stray = self._strays(self._listener.process_pids(name))
                if stray:
                    self._fail_stray(name, f"(pid {stray[0]})",
                                     "start" if self.state[name] != "active" else "run alone")

    def _strays(self, pids: list) -> list:
        return [p for p in pids if not self._ours(p) and process_parent(p) is not None]

    def _fail_stray(self, name: str, which: str, what: str = "start") -> None:
        self._fail(name, what, reason=(
            f"a node {self._targets[name]} {which} already runs in domain "
            f"{os.environ.get('ROS_DOMAIN_ID', '0')}, not started by this bring-up; stop "
            "it or use another --namespace or ROS_DOMAIN_ID"))

    def _own_process(self, name: str) -> int | None:
        """The pid of this run's process of ``name``, once it announced itself; fails the start
        if another running process carries the name, or a second server answers its service."""
        pids = self._listener.process_pids(name)
        stray = self._strays(pids)
        servers = self._listener.node.count_services(f"{self._targets[name]}/change_state")
        if stray or servers > 1:
            # Whichever the bring-up learnt first: the other's ~/process, or its services.
            self._fail_stray(name, f"(pid {stray[0]})" if stray
                             else f"({servers} servers of its services)")
        own = [p for p in pids if self._ours(p)]
        return own[-1] if own and servers == 1 else None

    def _advance(self) -> None:
        if self._failure is not None:
            raise self._failure
        for name in self.order:
            pid = self._own_process(name) if self.state[name] != "active" else None
            request = self._pending.get(name)
            if request is not None:
                if not request.answer.done():
                    if not self._state_shows_taken(name, request):
                        self._check_progress(name, request)
                        continue
                else:
                    response = (request.answer.result() if request.answer.exception() is None
                                else None)
                    if response is None or not response.success:
                        self._fail(name, request.transition,
                                   marker=f"lifecycle {request.transition} failed")
                del self._pending[name]
                self.state[name] = _GOAL_STATE[request.transition]
            elif (self.state[name] == "unconfigured" and pid is not None
                  and self._clients[name].services_ready() and self._recorded(name, pid)):
                self._request(name, "configure", pid)
        for i, name in enumerate(self.order):
            if (self.state[name] == "inactive" and name not in self._pending
                    and all(self.state[m] == "active" for m in self.order[:i])):
                self._request(name, "activate", self._pids[name])

    def _recorded(self, name: str, pid: int) -> bool:
        """No recorder, or ``name``'s own process sees the recorder among the subscribers of
        its transition_event (its ``~/process`` says so): then its writer has paired with the
        recorder's reader. The graph of this process would not tell: it learns of the
        recorder's subscription on its own, before or after the node's process does (seen:
        1 run in 3 lost the controller's first event that way)."""
        if self._recorder is None:
            return True
        readers = self._listener.process_values(name, pid).get("transition_event_readers", "")
        return f"{self._namespace.rstrip('/')}/{self._recorder}" in readers.split(",")

    def _state_shows_taken(self, name: str, request: _Request) -> bool:
        """Whether ``name``'s ``get_state`` reports the goal state of its unanswered request
        (module docstring); asks it again every STATE_QUERY_S while it does not. A query
        still unanswered then is taken for lost (its answer can be dropped like any other)
        and replaced, so one query is out at a time."""
        query = request.query
        if query is not None and query.done():
            request.query = None
            response = query.result() if query.exception() is None else None
            if (response is not None
                    and response.current_state.label == _GOAL_STATE[request.transition]):
                return True
        now = time.monotonic()
        if now - request.queried >= STATE_QUERY_S:
            if request.query is not None:
                self._clients[name].forget(request.query)
            request.query, request.queried = self._clients[name].state_async(), now
        return False

    def _check_progress(self, name: str, request: _Request) -> None:
        """Fail if ``name``'s process neither answered nor computed for REQUEST_IDLE_S."""
        now, cpu = time.monotonic(), process_cpu_seconds(request.pid)
        mark = request.progress
        if cpu - mark[1] >= 0.05:
            mark[:] = [now, cpu]
        elif now - mark[0] > REQUEST_IDLE_S:
            self._fail(name, request.transition, reason=(
                f"no answer to its {request.transition} request from {self._targets[name]} "
                f"(pid {request.pid}) while its process was idle for {REQUEST_IDLE_S:g} s"))

    def _request(self, name: str, transition: str, pid: int) -> None:
        self._pids[name] = pid
        now = time.monotonic()
        self._pending[name] = _Request(transition, self._clients[name].change_async(transition),
                                       pid, [now, process_cpu_seconds(pid)], now)
        self.state[name] = {"configure": "configuring", "activate": "activating"}[transition]
