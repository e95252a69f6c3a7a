"""Launch planned nodes: commands, readiness conditions, the real-time environment, and one
:class:`~flexlink_bringup.supervisor.Supervisor` run (or all nodes in this process with
``composed``). Stop order, loop nodes and restartable nodes come from the node-role table
(:mod:`flexlink_bringup.node_roles`).
"""
from __future__ import annotations

import os
from pathlib import Path

from .node_executables import find_executable, node_class
from .node_roles import ACTIVATION_ORDER, LOOP_NODES, RESTARTABLE, STOP_ORDER
from .planner import NodeLaunch, common_ros_args, node_command
from .supervisor import ChildSpec, SupervisedRun, Supervisor
from .system import SystemDescription

__all__ = ["child_environment", "commands_for", "realtime_environment", "readiness_conditions",
           "supervise", "run_composed_nodes", "dry_run_lines"]


def realtime_environment(system: SystemDescription) -> dict[str, str]:
    """The environment that asks ``node_main`` for the real-time set-up of ``system``."""
    from flexlink_plant import realtime
    env = {}
    if system.rt_priority:
        env[realtime.PRIORITY_ENV] = str(system.rt_priority)
    if system.cpu_dma_latency is not None:
        env[realtime.DMA_LATENCY_ENV] = str(system.cpu_dma_latency)
    return env


#: How far below the loop nodes' ``--rt-priority`` the recorder runs (SCHED_FIFO, at least 1).
#: At normal priority a loaded machine can starve it past the writers' 1000-sample history, and
#: the bag then loses samples; below the loop it can never take a CPU from a loop thread, which
#: preempts it at once.
RECORDER_PRIORITY_BELOW_LOOP = 10


#: Every child's BLAS (numpy's and scipy's OpenBLAS) in one thread, unless the caller's own
#: environment sets it: each OpenBLAS starts a thread per core as it loads, a measurable part of
#: a node's start-up (docs/performance.md, "One BLAS thread per node process"), for matrices of
#: a few tens of rows that gain nothing from a second thread; on a 2-core machine that thread's
#: core is the other loop process's.
SINGLE_THREADED_BLAS = {"OPENBLAS_NUM_THREADS": "1"}


def child_environment(name: str, system: SystemDescription) -> dict[str, str]:
    """The environment added to child ``name``'s: :data:`SINGLE_THREADED_BLAS` for every child
    (where the caller has not set it), and the real-time set-up for the loop nodes, a lower
    SCHED_FIFO priority (and nothing else of it) for the recorder."""
    from flexlink_plant import realtime
    env = {k: v for k, v in SINGLE_THREADED_BLAS.items() if k not in os.environ}
    if name in LOOP_NODES:
        env.update(realtime_environment(system))
    elif name == "recorder_node" and system.rt_priority:
        env[realtime.PRIORITY_ENV] = str(max(1, system.rt_priority - RECORDER_PRIORITY_BELOW_LOOP))
    return env


def commands_for(nodes: list[NodeLaunch], system: SystemDescription,
                 params_files: list[Path]) -> dict:
    """``{name: command}`` of the planned nodes; FileNotFoundError names a missing executable.
    A managed node gets ``autostart:=false``: the bring-up drives its transitions
    (:mod:`flexlink_bringup.lifecycle_manager`)."""
    common = common_ros_args(system, params_files)
    managed = [n.name for n in nodes if n.name in ACTIVATION_ORDER]
    return {n.name: node_command(_driven(n, managed), n.executable or find_executable(n.name),
                                 common) for n in nodes}


def _driven(n: NodeLaunch, managed: list) -> NodeLaunch:
    """``n`` as the lifecycle manager drives it: a managed node with ``autostart:=false``, the
    recorder subscribed to the managed nodes' ``transition_event`` from its start."""
    from dataclasses import replace
    if n.name == "recorder_node" and managed:
        return replace(n, parameters={**n.parameters, "lifecycle_nodes": ",".join(managed)})
    if n.name not in ACTIVATION_ORDER:
        return n
    return replace(n, parameters={**n.parameters, "autostart": False})


#: Appended to a restarted managed node's command (the last ``-p`` wins): mid-run nobody drives
#: its transitions, so it configures and activates itself, as a node started by hand does.
RESTART_AUTOSTART = ["-p", "autostart:=true"]


def dry_run_lines(nodes: list[NodeLaunch], commands: dict,
                  system: SystemDescription) -> list[str]:
    """The command lines ``--dry-run`` prints (a late parameter shown as where it comes from)."""
    lines = []
    for n in nodes:
        cmd = commands[n.name]
        if callable(cmd):
            cmd = cmd({}, dry_run=True)
        env = child_environment(n.name, system)
        lines.append(" ".join([f"{k}={v}" for k, v in env.items()] + list(cmd)))
    return lines


def readiness_conditions(nodes: list, namespace: str | None):
    """``{name: ready(pid)}`` for the supervisor, the run-wide condition (the lifecycle
    manager's stray-node check, or None) and the listener to close after the run.

    A ROS node is ready when its latched ``~/ready`` status from that very process has arrived
    (a status left by an earlier process of the same name does not count), a managed node once
    the lifecycle manager has configured and activated it too (it announces ``~/ready`` on its
    activation); the emulator when its ready file from that process exists.
    """
    from flexlink_common.ready_file import read_ready_file
    from flexlink_ros.readiness import ReadinessListener
    ros_nodes = [n.name for n in nodes if n.ros]
    listener = ReadinessListener(namespace) if ros_nodes else None
    managed = [name for name in ACTIVATION_ORDER if name in ros_nodes]
    manager = None
    if managed:
        from .lifecycle_manager import LifecycleManager
        manager = LifecycleManager(listener, managed,
                                   recorder="recorder_node" if "recorder_node" in ros_nodes
                                   else None)
    conditions = {}
    for n in nodes:
        if n.ros:
            listener.watch(n.name)
            conditions[n.name] = ((lambda pid, name=n.name: manager.ready(name, pid))
                                  if n.name in managed
                                  else (lambda pid, name=n.name: listener.status(name, pid)))
        elif n.ready_file is not None:
            conditions[n.name] = lambda pid, path=n.ready_file: read_ready_file(path, pid)
    return conditions, (manager.check_strays if manager is not None else None), listener


def supervise(nodes: list, commands: dict, system: SystemDescription, *,
              stop_signals: list | None = None) -> SupervisedRun:
    """Run the planned nodes under one :class:`~flexlink_bringup.supervisor.Supervisor`.

    Each child starts once the children it waits for are ready (:func:`readiness_conditions`);
    the loop nodes get the real-time environment, the recorder a lower priority
    (:func:`child_environment`); they stop in the table's stop order (the
    plant first: it zeroes its torque). ``stop_signals``: the caller's list of received
    SIGINT/SIGTERM (an experiment sequence keeps one for all its runs).
    """
    ready, watch, listener = readiness_conditions(nodes, system.namespace)
    try:
        return Supervisor(
            [ChildSpec(n.name, commands[n.name], finishes_run=n.finishes_run,
                       ready=ready.get(n.name), wait_ready=n.wait_ready,
                       start_after=n.start_after, restartable=n.name in RESTARTABLE,
                       restart_command=(commands[n.name] + RESTART_AUTOSTART
                                        if n.name in ACTIVATION_ORDER
                                        and isinstance(commands[n.name], list) else None),
                       env=child_environment(n.name, system)) for n in nodes],
            stop_order=[name for name in STOP_ORDER if name in commands],
            max_duration=system.timeout, restart_policy=system.restart_policy,
            max_restarts=system.max_restarts or 1, stop_signals=stop_signals,
            watch=watch).run()
    finally:
        if listener is not None:
            listener.close()


def run_composed_nodes(nodes: list[NodeLaunch], system: SystemDescription,
                       params_files: list[Path], stop_signals: list | None = None) -> int:
    """All nodes in this process on one executor (``composed``); the exit code.
    ``stop_signals``: the caller's list, to which a SIGINT / SIGTERM received is appended."""
    from flexlink_ros.node_main import run_composed
    os.environ.update(realtime_environment(system))   # one process: the recorder shares it
    common = common_ros_args(system, params_files)
    factories = []
    for n in nodes:
        if not n.ros:
            raise ValueError(f"{n.name} is not a node and cannot be composed")
        launch = n
        if n.name == "recorder_node":   # positional arguments become parameters
            launch = NodeLaunch(n.name, [], {"bag_path": n.arguments[0], "storage":
                                             n.arguments[2], **n.parameters})
        factories.append((node_class(n.name), {"cli_args": launch.ros_args(common)}))
    # Shutdown hooks run in list order: plant first, recorder last (as in STOP_ORDER).
    order = {name: i for i, name in enumerate(STOP_ORDER)}
    factories_stop_first = [f for _, f in sorted(zip([order[n.name] for n in nodes], factories),
                                                 key=lambda p: p[0])]
    return run_composed(factories_stop_first, args=["flexlink-bringup"],
                        executor=system.executor, stop_signals=stop_signals)
