"""Process supervision for ``flexlink-bringup`` (ROS-free; any commands).

Starts child processes, each in its own session (so a terminal's Ctrl-C reaches only the
supervisor, which then stops the children *in order*), prefixes every output line with the
child's name, and watches them. It stops everything when

- the supervisor gets SIGINT or SIGTERM (Ctrl-C),
- a child marked ``finishes_run`` exits with code 0 (the scenario has ended), or
- any other child exits (a node died), unless the restart policy starts it again (below), or
- the run takes longer than ``max_duration`` (a stalled lock-step loop; counts as a failure).

Restart policy (``restart_policy``): ``"stop"`` (default) stops the run when a child dies.
``"restart"`` starts a child marked ``restartable`` again with the same command when it exits
while the run is under way, at most ``max_restarts`` times per child; the next exit after that
stops the run as under ``"stop"``. Not restarted, whatever the policy: an exit with code 2 (a
configuration error: it would fail again the same way), a death during start-up, and children
not marked ``restartable``. A restarted child is not waited for (``wait_ready``), and the run's
result lists each restart (``SupervisedRun.restarts``); the run itself succeeds if it then ends
normally.

A run-wide condition (``watch``, optional) is asked every poll from the first child's start to
the end of the run; it raises :class:`ChildFailed` to stop the run (``reason`` "child-failed"
mid-run, "start-failed" during the start): the bring-up's check that no process it did not
start carries one of its nodes' names.

Readiness is a condition the caller supplies per child (``ChildSpec.ready``, asked with the
child's pid): for a ROS node its latched ``~/ready`` status, for the UDP emulator its ready file
(:mod:`flexlink_ros.readiness`). The supervisor never reads meaning into a child's output; it
only forwards it (and keeps each child's last lines, to name a failure with the child's own
message). Waiting for readiness is on progress, not on a fixed time: a child still starting
(using CPU: importing, compiling numba kernels, building QP matrices) is waited for; a child
that exited (any child, not only the one waited for) fails the start at once, named with its
exit code and last line; a child idle and not ready for ``ready_timeout`` fails it too.

No orphans: every child is started with ``PR_SET_PDEATHSIG`` (SIGTERM when the supervisor's
thread dies, by any signal, SIGKILL included) and gets the read end of a pipe only the
supervisor writes to (end-of-file when it is gone); a flexlink node stops in order on either
(the plant zeroes its torque first) and kills itself if that has not ended it within
:data:`flexlink_ros.node_main.ORPHAN_EXIT_BOUND_S` (5 s). The children are started from the
thread that calls :meth:`Supervisor.run`, which returns only once they have all stopped.

Signals: SIGINT and SIGTERM stop the run (``reason`` "interrupted"); the run's exit status is
then 128 + the signal (130, 143), as a shell reports a command ended by it. A caller that runs
several supervised runs in a row (an experiment sequence) passes its own ``stop_signals`` list,
filled by its own handlers, so a signal between two runs is not lost.

Stopping is like ``ros2 launch``: for each child in ``stop_order``, SIGINT, then SIGTERM once it
was idle (no CPU progress) for ``sigint_timeout`` without exiting (a child busy with its orderly
stop is waited for, up to ``STOP_CEILING_S``), then SIGKILL after ``sigterm_timeout``; its last output
is taken before the next child is signalled, so the log reads in the stop order. A child whose
readiness condition has not held yet gets SIGTERM first instead (see :meth:`Supervisor._stop_one`).
The result says why it stopped and whether every child ended cleanly (exit code 0 after our
signal or by itself).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence, TextIO

from flexlink_ros.child_process import ChildProcess
from flexlink_ros.node_main import CONFIG_ERROR_EXIT

__all__ = ["ChildSpec", "ChildFailed", "Supervisor", "SupervisedRun", "process_cpu_seconds",
           "process_parent"]


class ChildFailed(Exception):
    """Raised by a readiness condition: child ``name`` cannot become ready (e.g. it refused a
    lifecycle transition). ``what`` names the step that failed; ``marker`` is text of the line
    in which the child itself gives the reason (quoted in the run's message)."""

    def __init__(self, name: str, what: str, marker: str = "", reason: str = ""):
        super().__init__(f"{name} failed to {what}" + (f": {reason}" if reason else ""))
        self.name, self.what, self.marker = name, what, marker
        #: Why, when the child itself has no line for it (another process of its name).
        self.reason = reason


@dataclass
class ChildSpec:
    """One child process.

    Attributes
    ----------
    name : str
        Output prefix and name in messages.
    command : list of str, or callable
        The command, or a function ``command(ready_values) -> list of str`` called just before
        the child starts, with the readiness value (what ``ready`` returned) of each child found
        ready so far: a child can then use what an earlier one reported (the UDP port the
        emulator picked).
    finishes_run : bool
        Its exit with code 0 means "the run is complete" (the scenario node).
    ready : callable, optional
        ``ready(pid) -> value or None``: the child's readiness (any value but None) once the
        process ``pid`` is ready, else None. Asked every ``poll_s``; must be quick.
    wait_ready : bool
        Start the next child only once this one is ready.
    ready_timeout : float
        How long [s] a child waited for may go without progress (CPU time) and without being
        ready before the start fails; a child busy starting is waited for up to
        :attr:`Supervisor.READY_CEILING_S`.
    start_after : tuple of str
        Names of earlier children that must be ready before this one starts, e.g. the plant only once the recorder has matched the publishers of
        the nodes already running.
    """

    name: str
    command: list
    finishes_run: bool = False
    ready: Callable[[int], Any] | None = None
    wait_ready: bool = False
    ready_timeout: float = 30.0
    env: dict = field(default_factory=dict)
    start_after: tuple = ()
    #: With ``restart_policy="restart"``, start it again if it dies mid-run.
    restartable: bool = False
    #: The command of a restart, if not ``command`` (a managed node that must activate itself:
    #: nobody drives its transitions mid-run).
    restart_command: list | None = None


@dataclass
class SupervisedRun:
    reason: str          # "finished", "interrupted", "child-exited", "child-failed",
    #                      "start-failed", "timeout"
    exit_codes: dict                   # name -> exit code (negative: killed by that signal)
    failed: list                       # names of children that failed
    killed: list                       # names that needed SIGTERM/SIGKILL
    restarts: dict = field(default_factory=dict)   # name -> exit codes of the replaced processes
    signal: int | None = None          # the signal that interrupted the run
    started: bool = False              # every child was started (the run got under way)
    message: str = ""                  # why it stopped, for people (the failing child's words)
    first_exit: tuple = ()             # (name, exit code) of the child whose exit ended the run

    @property
    def ok(self) -> bool:
        return not self.failed and self.reason == "finished"

    @property
    def exit_status(self) -> int:
        """0 finished, 128 + signal when interrupted (130 SIGINT, 143 SIGTERM), else 1."""
        if self.reason == "interrupted" and self.signal is not None:
            return 128 + int(self.signal)
        return 0 if self.ok else 1


def _proc_stat(pid: int) -> list:
    """The fields of ``/proc/<pid>/stat`` after the command name (state first); [] if gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return []


def process_cpu_seconds(pid: int) -> float:
    """CPU time process ``pid`` has used [s] (0 once it is gone)."""
    fields = _proc_stat(pid)
    try:
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (IndexError, ValueError):
        return 0.0


def process_parent(pid: int) -> int | None:
    """The parent pid of running process ``pid``; None if it is gone (or a zombie)."""
    fields = _proc_stat(pid)
    return int(fields[1]) if len(fields) > 1 and fields[0] != "Z" else None


class _Child:
    #: Output lines kept per child, to quote its own message when it fails.
    LAST_LINES = 20

    def __init__(self, spec: ChildSpec, command: list, out: TextIO, lock: threading.Lock,
                 parent_pipe: int | None = None):
        self.spec = spec
        self.command = command
        self.ready_value: Any = None
        self.reported_ready = False
        self._out, self._lock = out, lock
        self.last_lines: deque = deque(maxlen=self.LAST_LINES)
        self.runner = ChildProcess(command, env=spec.env, on_line=self._pump, keep_lines=False,
                                   die_with_parent=True, parent_pipe=parent_pipe)
        self.proc = self.runner.proc
        self._cpu_mark = (time.monotonic(), 0.0)
        self.signalled = False      # we asked it to stop
        self.escalated = False      # it needed SIGTERM or SIGKILL

    def is_ready(self) -> bool:
        """Ask the child's readiness condition (once it held, it holds)."""
        if self.ready_value is None and self.spec.ready is not None:
            self.ready_value = self.spec.ready(self.proc.pid)
        return self.ready_value is not None

    def cpu_seconds(self) -> float:
        """CPU time the child has used [s] (its /proc stat; 0 once it is gone)."""
        return process_cpu_seconds(self.proc.pid)

    def mark_progress(self, now: float) -> None:
        """Count idle time from ``now`` on."""
        self._cpu_mark = (now, self.cpu_seconds())

    def idle_for(self, now: float) -> float:
        """Seconds since the child last made progress (used 50 ms of CPU since the mark)."""
        mark_time, mark_cpu = self._cpu_mark
        cpu = self.cpu_seconds()
        if cpu - mark_cpu >= 0.05:
            self._cpu_mark = (now, cpu)
            return 0.0
        return now - mark_time

    def last_message(self) -> str:
        """Its own words about why it stopped: its last line that reports an error, else its
        last non-empty line (a node logs the error, then its orderly shutdown)."""
        lines = [line.strip() for line in self.last_lines if line.strip()]
        errors = [line for line in lines if "error" in line.lower()]
        return (errors or lines or [""])[-1]

    def _pump(self, line: str) -> None:
        self.last_lines.append(line)
        with self._lock:
            self._out.write(f"[{self.spec.name}] {line}\n")
            self._out.flush()

    def join_output(self, timeout: float = 2.0) -> None:
        self.runner.join_reader(timeout)


class Supervisor:
    """Runs and supervises a set of child processes.

    Parameters
    ----------
    children : sequence of ChildSpec
        In start order.
    stop_order : sequence of str, optional
        Names in the order to stop them (default: reverse start order).
    sigint_timeout, sigterm_timeout : float
        Seconds of idling to wait after the first signal before the next (SIGTERM, or SIGKILL
        for a child stopped with SIGTERM first), and after SIGTERM before SIGKILL.
    out : text stream
        Where prefixed output goes (default stdout).
    restart_policy : {"stop", "restart"}
        What to do when a ``restartable`` child dies mid-run (module docstring).
    max_restarts : int
        With ``"restart"``: restarts allowed per child (>= 1).
    watch : callable, optional
        ``watch()``: the run-wide condition (module docstring); raises ChildFailed to stop the
        run. Asked every ``poll_s``; must be quick.

    Raises
    ------
    ValueError
        Duplicate names, a child waited for (``wait_ready``, ``start_after``) without a
        ``ready`` condition, a ``stop_order`` that does not name each child once, an unknown
        ``restart_policy`` or a ``max_restarts`` that is not an integer >= 1.
    """

    RESTART_POLICIES = ("stop", "restart")
    #: The longest a child busy starting (using CPU) is waited for [s].
    READY_CEILING_S = 600.0
    #: The longest a child busy stopping after its first signal is waited for [s].
    STOP_CEILING_S = 120.0

    def __init__(self, children: Sequence[ChildSpec], stop_order: Sequence[str] | None = None,
                 sigint_timeout: float = 5.0, sigterm_timeout: float = 5.0,
                 out: TextIO | None = None, poll_s: float = 0.05,
                 max_duration: float | None = None, restart_policy: str = "stop",
                 max_restarts: int = 3, stop_signals: list | None = None,
                 watch: Callable[[], None] | None = None):
        if restart_policy not in self.RESTART_POLICIES:
            raise ValueError(f"restart_policy must be one of {self.RESTART_POLICIES}, got "
                             f"{restart_policy!r}")
        if isinstance(max_restarts, bool) or not isinstance(max_restarts, int) or max_restarts < 1:
            raise ValueError(f"max_restarts must be an integer >= 1, got {max_restarts!r}")
        self.restart_policy = restart_policy
        self.max_restarts = max_restarts
        self._run_condition = watch
        self._restarts: dict[str, list] = {}
        self.specs = list(children)
        names = [c.name for c in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"child names must be unique, got {names}")
        unready = sorted({c.name for c in self.specs if c.wait_ready and c.ready is None}
                         | {n for c in self.specs for n in c.start_after
                            if n in names and self.specs[names.index(n)].ready is None})
        if unready:
            raise ValueError(f"children {unready} are waited for but have no readiness "
                             "condition (ChildSpec.ready)")
        self.stop_order = list(stop_order) if stop_order is not None else names[::-1]
        if sorted(self.stop_order) != sorted(names):
            raise ValueError(f"stop_order {self.stop_order} must name each child once ({names})")
        self.sigint_timeout = sigint_timeout
        self.sigterm_timeout = sigterm_timeout
        self.out = out or sys.stdout
        self.poll_s = poll_s
        self.max_duration = max_duration
        self._lock = threading.Lock()
        self._children: dict[str, _Child] = {}
        self._own_signals = stop_signals is None
        self._signals: list[int] = [] if stop_signals is None else stop_signals
        self._pipe: tuple[int, int] | None = None
        self._message = ""
        self._first_exit: tuple = ()

    def say(self, text: str) -> None:
        with self._lock:
            self.out.write(f"[bringup] {text}\n")
            self.out.flush()

    def run(self) -> SupervisedRun:
        """Start the children, wait for the end of the run, stop them all; never raises on a
        child failure (it is in the result)."""
        previous = ({s: signal.signal(s, lambda signum, _f: self._signals.append(signum))
                     for s in (signal.SIGINT, signal.SIGTERM)} if self._own_signals else {})
        self._pipe = os.pipe()      # the children get the read end; EOF once we are gone
        os.set_inheritable(self._pipe[0], False)
        os.set_inheritable(self._pipe[1], False)
        try:
            reason = self._start_all()
            started = reason is None
            if reason is None:
                reason = self._watch()
            return self._stop_all(reason, started)
        finally:
            for fd in self._pipe:
                os.close(fd)
            for s, handler in previous.items():
                signal.signal(s, handler)

    def _start_all(self) -> str | None:
        for spec in self.specs:
            if self._signals:
                return "interrupted"
            waited = self._wait_for_earlier(spec)
            if waited is not None:
                return waited
            try:
                child = self._spawn(spec)
            except (OSError, ValueError) as exc:
                self.say(f"cannot start {spec.name}: {exc}")
                return "start-failed"
            self._children[spec.name] = child
            self.say(f"started {spec.name} (pid {child.proc.pid}): {' '.join(child.command)}")
            if spec.wait_ready:
                waited = self._wait_until_ready(child, spec.ready_timeout,
                                                f"{spec.name} not ready and idle for "
                                                f"{spec.ready_timeout:g} s")
                if waited is not None:
                    return waited
        return None

    def _exited_child(self) -> str | None:
        """``"child-exited"`` if any started child has exited (named, with its last words)."""
        for name, child in self._children.items():
            rc = child.proc.poll()
            if rc is not None:
                child.join_output()
                self._record_exit(name, child, rc, "while the system was starting")
                return "child-exited"
        return None

    def _record_exit(self, name: str, child: _Child, rc: int, when: str) -> None:
        what = (" (configuration error)" if rc == CONFIG_ERROR_EXIT else
                f" (killed by {signal.Signals(-rc).name})" if rc < 0 else "")
        words = child.last_message()
        self._first_exit = (name, rc)
        self._message = f"{name} exited with code {rc}{what} {when}" + (
            f": {words}" if words else "")
        self.say(self._message + ", stopping the others")

    #: How long to wait for a failed child's own line giving the reason [s]: it wrote it before
    #: it answered, so only our output reader is behind; without it the message has no reason.
    WORDS_WAIT_S = 5.0

    def _child_failed(self, failed: ChildFailed, reason: str = "start-failed") -> str:
        """A readiness or run-wide condition reported that a child cannot become ready or go
        on: say so with the child's own words, at once; ``reason`` is returned."""
        child = self._children.get(failed.name)
        words = failed.reason
        if child is not None and not words:
            until = time.monotonic() + self.WORDS_WAIT_S
            while not words and time.monotonic() < until:
                words = next((line.strip() for line in reversed(child.last_lines)
                              if failed.marker and failed.marker in line), "")
                if not words:
                    time.sleep(self.poll_s)
            words = words or child.last_message()
        self._message = f"{failed.name} failed to {failed.what}" + (f": {words}" if words else "")
        self.say(self._message + ", stopping the others")
        return reason

    def _wait_until_ready(self, child: _Child, idle_timeout: float, late: str) -> str | None:
        """Wait until ``child`` is ready, as long as it makes progress; None, or why the start
        stops (a child exited, a signal, a readiness condition raised :class:`ChildFailed`,
        ``child`` idle and not ready for ``idle_timeout``)."""
        ceiling = time.monotonic() + self.READY_CEILING_S
        while True:
            try:
                if self._run_condition is not None:
                    self._run_condition()
                if child.is_ready():
                    break
            except ChildFailed as failed:
                return self._child_failed(failed)
            exited = self._exited_child()
            if exited is not None:
                return exited
            if self._signals:
                return "interrupted"
            now = time.monotonic()
            if child.idle_for(now) > idle_timeout or now > ceiling:
                self._message = late
                self.say(late)
                return "start-failed"
            time.sleep(self.poll_s)
        if not child.reported_ready:
            child.reported_ready = True
            value = child.ready_value
            details = (", ".join(f"{k}={v}" for k, v in value.items() if k != "pid")
                       if isinstance(value, dict) else "")
            self.say(f"{child.spec.name} ready (pid {child.proc.pid})"
                     + (f": {details}" if details else ""))
        return None

    def _spawn(self, spec: ChildSpec, restart: bool = False) -> _Child:
        if restart and spec.restart_command is not None:
            command = list(spec.restart_command)
        else:
            command = (spec.command({n: c.ready_value for n, c in self._children.items()
                                     if c.ready_value is not None})
                       if callable(spec.command) else list(spec.command))
        return _Child(spec, command, self.out, self._lock,
                      parent_pipe=self._pipe[0] if self._pipe else None)

    def _restart(self, name: str, child: _Child, rc: int) -> bool:
        """Start ``name`` again if the policy allows it; False if the run must stop."""
        spec = child.spec
        if self.restart_policy != "restart" or not spec.restartable:
            return False
        done = self._restarts.setdefault(name, [])
        if rc == CONFIG_ERROR_EXIT:       # a node that refused its configuration
            self.say(f"{name} exited with code {rc} (configuration error): not restarted")
            return False
        if len(done) >= self.max_restarts:
            self.say(f"{name} exited with code {rc}; it was restarted {len(done)} time(s) "
                     f"already (--max-restarts {self.max_restarts}): not restarted again")
            return False
        child.join_output()
        try:
            new = self._spawn(spec, restart=True)
        except (OSError, ValueError) as exc:
            self.say(f"cannot restart {name}: {exc}")
            return False
        done.append(rc)
        self._children[name] = new
        self.say(f"{name} exited with code {rc}; restarted it (pid {new.proc.pid}, restart "
                 f"{len(done)} of at most {self.max_restarts})")
        return True

    def _wait_for_earlier(self, spec: ChildSpec) -> str | None:
        """Wait until the children named in ``spec.start_after`` are ready."""
        for name in spec.start_after:
            child = self._children.get(name)
            if child is None:
                continue                  # not part of this run (e.g. no recorder)
            waited = self._wait_until_ready(
                child, spec.ready_timeout,
                f"{name} not ready and idle for {spec.ready_timeout:g} s; not starting "
                f"{spec.name}")
            if waited is not None:
                return waited
        return None

    def _watch(self) -> str:
        deadline = None if self.max_duration is None else time.monotonic() + self.max_duration
        while True:
            if deadline is not None and time.monotonic() > deadline:
                self.say(f"run exceeded {self.max_duration:g} s, stopping")
                return "timeout"
            if self._signals:
                self._message = f"interrupted by {signal.Signals(self._signals[0]).name}"
                self.say(f"got signal {signal.Signals(self._signals[0]).name}, stopping")
                return "interrupted"
            if self._run_condition is not None:
                try:
                    self._run_condition()
                except ChildFailed as failed:
                    return self._child_failed(failed, "child-failed")
            for name, child in list(self._children.items()):
                rc = child.proc.poll()
                if rc is None:
                    continue
                if child.spec.finishes_run and rc == 0:
                    self.say(f"{name} finished the run, stopping the others")
                    return "finished"
                if self._restart(name, child, rc):
                    continue
                child.join_output()
                self._record_exit(name, child, rc, "mid-run")
                return "child-exited"
            time.sleep(self.poll_s)

    def _stop_one(self, child: _Child) -> None:
        """Stop one child: its first signal, waited on while it is busy, then escalation.

        The first signal is SIGINT, or SIGTERM for a child whose readiness condition has not
        held: it may still be importing, before its own handlers are in place, and there Python
        turns SIGINT into a KeyboardInterrupt that it can lose ("Exception ignored in ...
        _get_module_lock", raised in importlib's weakref callback). The child then starts and
        runs on, busy enough never to look idle (seen: a bring-up that refused a stray node
        waited on such a node for two minutes). SIGTERM cannot be lost that way: it ends the
        child at once, or, once its handlers are in place (``flexlink_ros.node_main``), asks
        for the same orderly stop as SIGINT. A child without a readiness condition gets SIGINT.
        """
        if child.proc.poll() is not None:
            return
        child.signalled = True
        ladder = [(signal.SIGINT, self.sigint_timeout), (signal.SIGTERM, self.sigterm_timeout),
                  (signal.SIGKILL, None)]
        if child.spec.ready is not None and not self._ready_now(child):
            ladder = [(signal.SIGTERM, self.sigint_timeout), (signal.SIGKILL, None)]
        for step, (sig, timeout) in enumerate(ladder):
            if step > 0:
                child.escalated = True
                self.say(f"{child.spec.name} did not stop, sending {sig.name}")
            try:
                # SIGKILL the whole session (the child may have started its own children).
                if sig == signal.SIGKILL:
                    os.killpg(child.proc.pid, sig)
                else:
                    child.proc.send_signal(sig)
            except ProcessLookupError:
                return
            if step == 0:
                if self._wait_while_busy(child, timeout):
                    return
                continue
            try:
                child.proc.wait(timeout)
                return
            except subprocess.TimeoutExpired:
                continue

    @staticmethod
    def _ready_now(child: _Child) -> bool:
        try:
            return child.is_ready()
        except ChildFailed:     # it cannot become ready: it is not ready now
            return False

    def _wait_while_busy(self, child: _Child, idle_timeout: float) -> bool:
        """After the first stop signal: wait for the exit as long as the child works on its orderly stop (a
        recorder closing a large bag on a loaded machine), up to :attr:`STOP_CEILING_S`; False
        once it was idle (no CPU progress) for ``idle_timeout``."""
        ceiling = time.monotonic() + self.STOP_CEILING_S
        child.mark_progress(time.monotonic())     # idle time counts from the signal on
        while True:
            try:
                child.proc.wait(min(self.poll_s * 4, idle_timeout))
                return True
            except subprocess.TimeoutExpired:
                now = time.monotonic()
                if child.idle_for(now) > idle_timeout or now > ceiling:
                    return False

    def _stop_all(self, reason: str, started: bool = True) -> SupervisedRun:
        first_exit = {n: c.proc.poll() for n, c in self._children.items()}
        for name in self.stop_order:
            child = self._children.get(name)
            if child is not None:
                self._stop_one(child)
                # Its last lines before the next child is signalled: the log then reads in the
                # stop order (a reader thread left behind printed "[a] stopped" before "[b]
                # stopped" when b was stopped first, on a loaded machine).
                child.join_output()
        codes = {n: c.proc.returncode for n, c in self._children.items()}
        failed = []
        for name, child in self._children.items():
            rc = codes[name]
            died_by_itself = first_exit[name] is not None and not (
                child.spec.finishes_run and rc == 0)
            if rc != 0 or child.escalated or died_by_itself:
                failed.append(name)
        killed = [n for n, c in self._children.items() if c.escalated]
        restarts = {n: list(codes_) for n, codes_ in self._restarts.items() if codes_}
        if reason == "interrupted" and not self._message:
            self._message = f"interrupted by {signal.Signals(self._signals[0]).name}"
        result = SupervisedRun(reason, codes, failed, killed, restarts,
                               signal=self._signals[0] if self._signals else None,
                               started=started, message=self._message,
                               first_exit=self._first_exit)
        self.say(f"stopped ({reason}); exit codes {codes}"
                 + (f"; failed: {', '.join(failed)}" if failed else "")
                 + (f"; restarted: " + ", ".join(f"{n} {len(c)}x (exit codes {c})"
                                                 for n, c in restarts.items())
                    if restarts else ""))
        return result
