"""One runner for child processes: start, collect output line by line, wait on it, stop in order.

The bring-up's supervisor, the tests (``test/support/ros_process.py``) and the benches (``bench/_common.py``)
all start node processes the same way: merged stdout/stderr read by a thread, unbuffered Python,
the child in its own session (so a SIGKILL can take its whole process group), and an orderly stop
that escalates SIGINT -> SIGTERM -> SIGKILL. ROS-free (only the standard library).

Readers wait on *conditions* of the output (a line containing a text), never on time: a timeout
only bounds how long a failing caller hangs.
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

__all__ = ["ChildProcess", "PARENT_PIPE_ENV", "death_signal_setter"]

#: Environment variable naming the file descriptor of a pipe whose other end only the parent
#: holds: it reads end-of-file when the parent is gone (:mod:`flexlink_ros.node_main` watches it).
PARENT_PIPE_ENV = "FLEXLINK_PARENT_PIPE_FD"
_PR_SET_PDEATHSIG = 1
_libc = None


def death_signal_setter(parent_pid: int, sig: int):
    """A ``preexec_fn``: the kernel sends ``sig`` to the child when the parent's forking thread
    dies (by any signal, SIGKILL included); if the parent died before this ran, send it now.
    ctypes is loaded here, before the fork: the child runs only the prctl call."""
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(None, use_errno=True)
    prctl = _libc.prctl

    def set_death_signal():
        prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent_pid:
            os.kill(os.getpid(), sig)
    return set_death_signal


class ChildProcess:
    """A child process whose merged stdout/stderr is read line by line by a thread.

    Parameters
    ----------
    command : sequence of str
        The command and its arguments (``command[0]`` a path or a name on ``PATH``).
    env : mapping, optional
        Variables set on top of this process's environment (``PYTHONUNBUFFERED=1`` is always set,
        so a Python child's lines arrive as they are printed).
    cwd : path, optional
        Working directory of the child.
    on_line : callable, optional
        Called with every output line (``"\\n"`` stripped) on the reader thread, before the line
        is stored; use it to forward output or to parse a protocol. Keep it short.
    keep_lines : bool
        Store the lines (for :attr:`output` and :meth:`wait_for_output`); a long-running child
        whose output is only forwarded may turn this off.
    replace_env : bool
        Use ``env`` as the whole environment instead of adding it to this process's.
    die_with_parent : bool
        Orphans never outlive us: the child gets SIGTERM (its orderly stop) as soon as the
        thread that started it dies, whatever killed it (``PR_SET_PDEATHSIG``). Start such
        children from a thread that lives as long as they should (the supervisor's run loop).
    parent_pipe : int, optional
        A second way for the same: the read end of a pipe whose write end only this process
        holds, passed to the child and named in ``FLEXLINK_PARENT_PIPE_FD``; the child reads
        end-of-file when this process is gone.

    Raises
    ------
    ValueError
        If ``command`` is empty.
    """

    def __init__(self, command: Sequence[str], env: Mapping[str, str] | None = None,
                 cwd: str | Path | None = None, on_line: Callable[[str], None] | None = None,
                 keep_lines: bool = True, replace_env: bool = False,
                 die_with_parent: bool = False, parent_pipe: int | None = None):
        command = [str(c) for c in command]
        if not command:
            raise ValueError("command must name a program, got an empty sequence")
        self.command = command
        self._on_line = on_line
        self._keep = bool(keep_lines)
        self._lines: list[str] = []
        self._cond = threading.Condition()
        base = {} if replace_env else dict(os.environ)
        extra = {"PYTHONUNBUFFERED": "1"}
        if parent_pipe is not None:
            extra[PARENT_PIPE_ENV] = str(parent_pipe)
        self.proc = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            env={**base, **{k: str(v) for k, v in (env or {}).items()}, **extra},
            cwd=cwd, start_new_session=True,
            pass_fds=() if parent_pipe is None else (parent_pipe,),
            preexec_fn=(death_signal_setter(os.getpid(), signal.SIGTERM) if die_with_parent
                        else None))
        self._reader = threading.Thread(target=self._read, daemon=True,
                                        name=f"reader-{Path(command[0]).name}")
        self._reader.start()

    # ------------------------------------------------------------------ output
    def _read(self) -> None:
        assert self.proc.stdout is not None
        try:
            for line in self.proc.stdout:
                line = line.rstrip("\n")
                if self._on_line is not None:
                    self._on_line(line)
                with self._cond:
                    if self._keep:
                        self._lines.append(line)
                    self._cond.notify_all()
        finally:
            with self._cond:
                self._cond.notify_all()

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def output(self) -> str:
        """Everything the child printed so far (stdout and stderr merged)."""
        with self._cond:
            return "".join(line + "\n" for line in self._lines)

    @property
    def lines(self) -> list[str]:
        with self._cond:
            return list(self._lines)

    def wait_for_line(self, predicate: Callable[[str], bool], timeout: float) -> str | None:
        """The first stored line for which ``predicate`` is true, waiting for it to be printed.

        Returns None on timeout, or once the child has exited and all its output was read.
        """
        deadline = time.monotonic() + timeout
        checked = 0
        with self._cond:
            while True:
                for line in self._lines[checked:]:
                    if predicate(line):
                        return line
                checked = len(self._lines)
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._reader.is_alive():
                    return None
                self._cond.wait(remaining)

    def wait_for_output(self, text: str, timeout: float) -> bool:
        """True once a line containing ``text`` was printed; False on timeout or exit."""
        return self.wait_for_line(lambda line: text in line, timeout) is not None

    def join_reader(self, timeout: float) -> bool:
        """Wait (up to ``timeout``) until all output of an exited child was read; True if so."""
        self._reader.join(timeout)
        return not self._reader.is_alive()

    # ------------------------------------------------------------------ life cycle
    def poll(self) -> int | None:
        return self.proc.poll()

    def send_signal(self, sig: int) -> None:
        """Signal the child if it still runs (a child that already exited is not an error)."""
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def kill_group(self) -> None:
        """SIGKILL the child's whole process group (it may have started children of its own)."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the exit and for the reader to take the last output; the exit code.

        Raises ``subprocess.TimeoutExpired`` if the child still runs after ``timeout``.
        """
        rc = self.proc.wait(timeout)
        self._reader.join(5.0)
        return rc

    def stop(self, timeouts: Sequence[float] = (10.0, 5.0),
             on_escalate: Callable[[signal.Signals], None] | None = None) -> int:
        """Orderly stop: SIGINT, then SIGTERM, then SIGKILL of the process group.

        Parameters
        ----------
        timeouts : sequence of float, length 1 or 2
            How long to wait after SIGINT and after SIGTERM (one value: after SIGINT, and
            SIGKILL follows at once if it does not end).
        on_escalate : callable, optional
            Called with the signal before each escalation beyond SIGINT (to report it).

        Returns
        -------
        int
            The exit code (negative: the signal that ended it).
        """
        timeouts = tuple(float(t) for t in timeouts)
        if not 1 <= len(timeouts) <= 2 or any(t <= 0 for t in timeouts):
            raise ValueError(f"timeouts must be one or two positive seconds, got {timeouts}")
        steps = [(signal.SIGINT, timeouts[0])]
        if len(timeouts) == 2:
            steps.append((signal.SIGTERM, timeouts[1]))
        for sig, timeout in steps:
            if self.proc.poll() is not None:
                break
            if sig != signal.SIGINT and on_escalate is not None:
                on_escalate(sig)
            self.send_signal(sig)
            try:
                return self.wait(timeout)
            except subprocess.TimeoutExpired:
                continue
        if self.proc.poll() is None:
            if on_escalate is not None:
                on_escalate(signal.SIGKILL)
            self.kill_group()
        return self.wait(30.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.stop()
        return False
