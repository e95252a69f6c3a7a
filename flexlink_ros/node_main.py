"""``run(node_factory)``: the ``main()`` of every flexlink node.

What it does, in order:

1. ``rclpy.init(args)`` *without* rclpy's own signal handlers, then installs Python handlers for
   SIGINT and SIGTERM that only set a flag. rclpy's handlers would shut the context down at once,
   and then a plant node could no longer zero its torque or a recorder flush its bag.
2. Builds the node(s). A configuration error (``ParameterConfigError``, ``ValueError``,
   ``FileNotFoundError``, ...) is logged and the process exits with code 2: nothing was started.
3. Spins (``rclpy.experimental.EventsExecutor`` by default, ``SingleThreadedExecutor`` with
   ``executor="single"`` or ``FLEXLINK_EXECUTOR=single``) in ``spin_once(timeout)`` steps, so a
   signal is handled within ``timeout`` (0.1 s). Why events: on the 1 kHz loop it cut the
   overruns from 92 % to 24 % and the CPU per node by a third (docs/performance.md). Rule that
   comes with it: create every timer in the node's constructor (before ``add_node``): a timer
   created later, with a timeout-less spin, made Jazzy's EventsExecutor busy-spin.
   Before it spins, it freezes the start-up objects out of the garbage collector's reach
   (:mod:`flexlink_ros.gc_pauses`) and applies the real-time set-up asked for by
   ``FLEXLINK_RT_PRIORITY``, ``FLEXLINK_CPUS`` and ``FLEXLINK_CPU_DMA_LATENCY_US``
   (:mod:`flexlink_plant.realtime`): a malformed value is a configuration error (exit 2), a
   refusal by the kernel a warning.
4. Stops when a signal arrived, when a node sets ``node.exit_code`` (a node that finishes by
   itself, like the scenario player), or when a callback raises (exit code 1).
   It also stops when its supervisor is gone (orphaned): the supervisor starts it with
   ``PR_SET_PDEATHSIG`` (SIGTERM at the supervisor's death, any signal, SIGKILL included) and a
   pipe (``FLEXLINK_PARENT_PIPE_FD``) whose end-of-file a thread here waits for; either stops
   the node in order (a plant zeroes its torque first), and if that has not ended the process
   within :data:`ORPHAN_EXIT_BOUND_S`, it kills itself.
5. Calls each node's optional ``on_shutdown()`` hook (make outputs safe, close files), destroys
   the nodes, shuts rclpy down, and returns the exit code: 0 after a signal (an orderly stop
   is a success), the node's ``exit_code`` if it set one, 1 if a callback raised, 2 for a
   configuration error. Its signal handlers stay until the process exits, so a stop signal
   that comes while it exits cannot replace that code.

``run_composed`` does the same for several nodes on one executor (``flexlink-bringup
--composed``).

``-h`` / ``--help`` (before ``--ros-args``) prints the node's parameters (name, type, default,
allowed values, read-only or not, description; :func:`node_parameters`) and exits 0: the node's
constructor stops at its ``declare_parameters`` call, before it opens a device or starts a loop,
in a context with discovery off. A bad ``__ns`` / ``__node`` remap is a configuration error
(exit 2, one line) rather than an rcl traceback.

A node started in a namespace (``-r __ns:=/rig2``) gets the two topics ROS names absolutely,
``/clock`` and ``/diagnostics``, remapped into it (``/rig2/clock``, ``/rig2/diagnostics``;
:func:`namespace_remaps`): two lock-step rigs in one domain must not share a clock (the second
one's sim time would jump back to the first one's), and a per-robot diagnostics topic is what a
per-robot ``diagnostic_aggregator`` and a per-rig bag expect. An explicit remap of either given
on the command line comes first and wins.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import traceback
from typing import Callable, Sequence

__all__ = ["run", "run_composed", "CONFIG_ERROR_EXIT", "node_parameters", "help_text",
           "namespace_remaps", "composed_node_kwargs", "NAMESPACED_ABSOLUTE_TOPICS"]

CONFIG_ERROR_EXIT = 2
SPIN_TIMEOUT_S = 0.1
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: An orphaned node (its supervisor gone) has this long [s] for its orderly stop, then it
#: SIGKILLs itself: no node outlives its supervisor by more.
ORPHAN_EXIT_BOUND_S = 5.0


def _is_pipe(fd: int) -> bool:
    import stat
    try:
        return stat.S_ISFIFO(os.fstat(fd).st_mode)
    except OSError:
        return False


def _orphan_watch(received: list):
    """Stop (``received``) when the parent is gone; returns ``is_orphan() -> bool`` for the
    signal handler, which arms the self-kill bound when SIGTERM came from PR_SET_PDEATHSIG."""
    from .child_process import PARENT_PIPE_ENV
    parent = os.getppid()
    armed = []

    def arm_bound():
        if not armed:
            armed.append(threading.Timer(ORPHAN_EXIT_BOUND_S, os.kill,
                                         (os.getpid(), signal.SIGKILL)))
            armed[0].daemon = True
            armed[0].start()

    fd = os.environ.pop(PARENT_PIPE_ENV, None)    # ours only: not passed on to any child
    if fd and fd.isdigit() and _is_pipe(int(fd)):
        def wait_for_eof():
            try:
                while os.read(int(fd), 1):
                    pass
            except OSError:
                return           # not our pipe (the variable was inherited from elsewhere)
            arm_bound()
            received.append(signal.SIGTERM)
        threading.Thread(target=wait_for_eof, name="parent-pipe", daemon=True).start()

    def on_signal():
        if os.getppid() != parent:
            arm_bound()
    return on_signal


#: The absolute topics a namespaced node moves into its namespace (see the module doc).
NAMESPACED_ABSOLUTE_TOPICS = ("/clock", "/diagnostics")


def _ros_args_namespace(argv: Sequence[str]) -> str | None:
    """The namespace an ``-r __ns:=NS`` / ``--remap __ns:=NS`` of the ``--ros-args`` sections
    of ``argv`` sets for every node (the last one given), or None."""
    from .params import ros_assignments
    given = [value for name, value in ros_assignments(argv, ("-r", "--remap")) if name == "__ns"]
    return given[-1] if given else None


def composed_node_kwargs(kwargs: dict) -> dict:
    """A composed node's constructor arguments with the :func:`namespace_remaps` of its own
    ``cli_args``: in one process each node carries its namespace in its own arguments (the
    process has none), so without them a composed rig in a namespace would publish on the
    root's ``/clock`` and ``/diagnostics``, shared with every other rig of the domain."""
    cli_args = kwargs.get("cli_args")
    if not cli_args:
        return kwargs
    return {**kwargs, "cli_args": list(cli_args) + namespace_remaps(["node", *cli_args])}


def namespace_remaps(argv: Sequence[str]) -> list[str]:
    """``--ros-args -r /clock:=NS/clock -r /diagnostics:=NS/diagnostics`` for a namespace set
    in ``argv`` (nothing at the root). Appended after the user's arguments: rcl applies the
    first matching rule, so a remap the user gave for either topic stays in force."""
    namespace = _ros_args_namespace(argv)
    if namespace is None or not namespace.strip("/"):
        return []
    ns = "/" + namespace.strip("/")
    remaps = ["--ros-args"]
    for topic in NAMESPACED_ABSOLUTE_TOPICS:
        remaps += ["-r", f"{topic}:={ns}{topic}"]
    return remaps


def _configuration_errors():
    """Exceptions from building a node that mean "bad configuration", not "bug"."""
    from rclpy.exceptions import NameValidationException, ParameterException

    from .params import ParameterConfigError
    return (ParameterConfigError, ParameterException, NameValidationException, ValueError,
            TypeError, KeyError, OSError)


def node_parameters(node_factory: Callable[..., object]) -> list:
    """The :class:`~flexlink_ros.params.ParameterSpec` list a node declares, without running it.

    Builds the node in :class:`flexlink_ros.params.describing` mode in its own context with
    discovery off (nobody sees it), and returns what it passed to ``declare_parameters``
    (``[]`` if it declares nothing).
    """
    import rclpy

    from .params import ParametersDescribed, describing
    saved = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    context = rclpy.Context()
    try:
        rclpy.init(args=[], context=context)
        with describing():
            try:
                node = node_factory(context=context)
            except ParametersDescribed as described:
                return described.specs
        node.destroy_node()
        return []
    finally:
        if context.ok():
            rclpy.try_shutdown(context=context)
        if saved is None:
            os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = saved


def help_text(node_factory: Callable[..., object], prog: str) -> str:
    """``--help`` of a node executable: what it is, how to set parameters, its parameters."""
    from .params import format_parameters
    module = sys.modules.get(getattr(node_factory, "__module__", ""), None)
    doc = (getattr(module, "__doc__", None) or "").strip().split("\n")[0]
    specs = node_parameters(node_factory)
    return (f"usage: {prog} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] "
            f"[-r __ns:=/NAMESPACE]]\n\n{doc}\n\nparameters "
            f"(ros2 param describe shows the same; read-only ones only at start-up):\n"
            f"{format_parameters(specs) if specs else '  (none)'}\n")


def _wants_help(argv: Sequence[str]) -> bool:
    before_ros = list(argv)[1:]
    if "--ros-args" in before_ros:
        before_ros = before_ros[:before_ros.index("--ros-args")]
    return "-h" in before_ros or "--help" in before_ros


def _make_executor(kind: str | None, context, default: str):
    import rclpy.executors
    kind = kind or os.environ.get("FLEXLINK_EXECUTOR") or default
    if kind == "single":
        return rclpy.executors.SingleThreadedExecutor(context=context)
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    raise ValueError(f"executor must be 'single' or 'events', got {kind!r}")


def _report_realtime(node, request, outcome) -> None:
    """Log what the real-time set-up did; a refusal is a warning, the node runs on without it."""
    if not request.requested:
        return
    if outcome.ok:
        applied = []
        if request.priority:
            applied.append(f"SCHED_FIFO priority {request.priority}")
        if request.cpus is not None:
            applied.append(f"CPUs {','.join(map(str, sorted(request.cpus)))}")
        if applied:
            applied[-1] += f" on {outcome.threads} threads"
        if request.cpu_dma_latency_us is not None:
            applied.append(f"CPU DMA latency {request.cpu_dma_latency_us} us")
        node.get_logger().info("real-time set-up: " + ", ".join(applied))
    else:
        node.get_logger().warning("real-time set-up not (fully) applied, running on without it: "
                                  + "; ".join(outcome.errors))


def run(node_factory: Callable[[], object], args: Sequence[str] | None = None,
        executor: str | None = None, default_executor: str = "events") -> int:
    """Run one node until it finishes or the process is signalled; return the exit code, for
    the process to exit with next (a node's console script: ``sys.exit(main())``).

    Parameters
    ----------
    node_factory : callable
        Builds the node (usually the Node subclass itself); called after ``rclpy.init``.
    args : sequence of str, optional
        Command-line arguments (``sys.argv`` if None), including ``--ros-args ...``.
    executor : {"single", "events"}, optional
        Overrides ``FLEXLINK_EXECUTOR``, which overrides ``default_executor``.
    default_executor : {"single", "events"}
        The node's own choice when neither says otherwise.
    """
    code = run_composed([(node_factory, {})], args=args, executor=executor,
                        default_executor=default_executor, keep_stop_handlers=True)
    # The code is decided; a SIGINT now (a supervisor stopping the run as the node stops by
    # itself) can only lose it. Python's finalization puts SIG_DFL back for the Python handlers
    # before it frees the modules, and a SIGINT in that window ends the process killed by it
    # (-2). SIG_IGN it keeps (a mask would not do: it is per thread, and the middleware's
    # threads would take the signal). SIGTERM stays as it is: it is the supervisor's escalation
    # and the parent-death signal, and must still end a process stuck in its exit.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return code


def run_composed(factories: Sequence[tuple[Callable[..., object], dict]],
                 args: Sequence[str] | None = None, executor: str | None = None,
                 default_executor: str = "events", stop_signals: list | None = None,
                 keep_stop_handlers: bool = False) -> int:
    """Build ``factory(**kwargs)`` for each entry and spin them all on one executor.

    The process stops when any node sets ``exit_code`` (its value is returned) or on a signal.
    ``stop_signals``: the caller's list, to which the SIGINT / SIGTERM received are appended
    (the exit code after a signal is 0, an orderly stop; a caller that runs a whole system in
    this process, ``flexlink-bringup --composed``, needs to know it was interrupted).
    ``keep_stop_handlers``: leave this function's SIGINT / SIGTERM handlers (which only record
    the signal) in place when it returns, for a process that exits next (`run`): with the
    previous ones back, a SIGINT in the process's last milliseconds (a supervisor stopping the
    run just as the node stops by itself) would raise KeyboardInterrupt there and end the
    process killed by SIGINT instead of with its code (a plant's 3, the run invalid, read as a
    failure).
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from . import gc_pauses
    from flexlink_plant.realtime import apply_realtime, request_from_environment

    argv = list(sys.argv if args is None else args)
    if len(factories) == 1 and _wants_help(argv):
        prog = os.path.basename(argv[0]) if argv else "node"
        print(help_text(factories[0][0], prog), end="", flush=True)
        return 0
    user_argv = argv
    argv = argv + namespace_remaps(argv)

    try:
        realtime = request_from_environment()
    except ValueError as exc:
        print(f"configuration error: {exc}", file=sys.stderr, flush=True)
        return CONFIG_ERROR_EXIT
    received: list[int] = stop_signals if stop_signals is not None else []

    def _on_signal(signum, _frame):
        orphan_check()
        received.append(signum)

    orphan_check = _orphan_watch(received)

    previous = {s: signal.signal(s, _on_signal) for s in _STOP_SIGNALS}
    context = rclpy.Context()
    try:
        rclpy.init(args=argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:   # rcl refused the arguments (e.g. a malformed remap)
        print(f"configuration error: bad ROS arguments {user_argv[1:]}: {exc}", file=sys.stderr,
              flush=True)
        if not keep_stop_handlers:
            for s_, handler in previous.items():
                signal.signal(s_, handler)
        return CONFIG_ERROR_EXIT
    nodes = []
    code = 0
    try:
        try:
            for factory, kwargs in factories:
                nodes.append(factory(context=context, **composed_node_kwargs(kwargs)))
        except _configuration_errors() as exc:
            name = getattr(factory, "__name__", str(factory))
            msg = f"{name}: configuration error: {exc}"
            if nodes:
                nodes[-1].get_logger().error(msg)
            print(msg, file=sys.stderr, flush=True)
            return CONFIG_ERROR_EXIT
        # Everything built so far (modules, models, matrices, nodes) lives as long as the
        # process: move it out of the collector's reach. A full collection otherwise walks
        # 80 000-96 000 objects and took 29-34 ms, about once a minute in each node: the longest
        # pause of the 1 kHz loop (docs/notes/realtime-setup-is-opt-in-per-process.md, section 0).
        gc_pauses.freeze_startup_objects()
        ex = _make_executor(executor, context, default_executor)
        for node in nodes:
            ex.add_node(node)
        _report_realtime(nodes[0], realtime, apply_realtime(realtime))
        try:
            while not received and context.ok():
                ex.spin_once(timeout_sec=SPIN_TIMEOUT_S)
                finished = [n for n in nodes if getattr(n, "exit_code", None) is not None]
                if finished:
                    code = max(int(n.exit_code) for n in finished)
                    break
                if any(getattr(n, "finalized", False) for n in nodes):
                    break       # a lifecycle shutdown (flexlink_ros.managed_node): exit code 0
            else:
                if received:
                    code = 0  # stopping on SIGINT / SIGTERM is an orderly, successful end
        except Exception:  # a callback raised: report it, then shut down cleanly
            traceback.print_exc()
            code = 1
        finally:
            for node in nodes:
                hook = getattr(node, "on_shutdown", None)
                if hook is not None:
                    try:
                        hook()
                    except Exception:
                        traceback.print_exc()
                        code = code or 1
            ex.shutdown(timeout_sec=1.0)
        return code
    finally:
        for node in nodes:
            try:
                node.destroy_node()
            except Exception:
                traceback.print_exc()
        if context.ok():
            rclpy.try_shutdown(context=context)
        if not keep_stop_handlers:
            for s, handler in previous.items():
                signal.signal(s, handler)
