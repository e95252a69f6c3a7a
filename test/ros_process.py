"""Helpers for tests that start flexlink node processes and talk to them over ROS.

- :class:`NodeProcess`: a child process (a console script from the venv, or any command) whose
  merged stdout/stderr is collected by a thread, with ``wait_for_output`` and orderly stop.
- :class:`RosProbe`: an rclpy node *in the test process* (own context) with ``spin_until``.

Timeouts are generous on purpose (rclpy start-up takes 1-2 s, more on a loaded 2-core machine);
they bound how long a failing test hangs, they are never used to measure speed.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

VENV_BIN = Path(sys.executable).parent
START_TIMEOUT_S = 30.0


def executable(name: str) -> str:
    """Path of a console script installed next to the test interpreter."""
    path = VENV_BIN / name
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: run `make venv` (pip install -e .)")
    return str(path)


class NodeProcess:
    """A child process with collected output.

    Parameters
    ----------
    command : sequence of str
        The command; a bare console-script name is looked up in the venv's bin.
    env : dict, optional
        Extra environment variables (on top of this process's environment).
    """

    def __init__(self, command: Sequence[str], env: dict | None = None,
                 cwd: str | Path | None = None):
        command = list(command)
        if os.sep not in command[0] and (VENV_BIN / command[0]).exists():
            command[0] = str(VENV_BIN / command[0])
        self.command = command
        self._lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}, cwd=cwd,
            start_new_session=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self._lines.append(line)
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return "".join(self._lines)

    def wait_for_output(self, text: str, timeout: float = START_TIMEOUT_S) -> bool:
        """True once ``text`` appeared in the output; False on timeout or process exit."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if text in "".join(self._lines):
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    return False
                self._cond.wait(min(remaining, 0.2))

    def send_signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait(self, timeout: float = START_TIMEOUT_S) -> int:
        rc = self.proc.wait(timeout)
        self._reader.join(5.0)
        return rc

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL of the whole process group if it does not end in ``timeout``."""
        self.send_signal(signal.SIGINT)
        try:
            return self.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            return self.wait(timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.stop()
        return False


class RosProbe:
    """An rclpy node in the test process, on its own context, for publishing and listening."""

    def __init__(self, name: str = "test_probe", namespace: str | None = None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        kwargs = {"context": self.context}
        if namespace:
            kwargs["namespace"] = namespace
        self.node = Node(name, **kwargs)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate: Callable[[], bool], timeout: float = START_TIMEOUT_S) -> bool:
        """Spin until ``predicate()`` is true; False on timeout."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def wait_for_subscribers(self, publisher, count: int = 1,
                             timeout: float = START_TIMEOUT_S) -> bool:
        return self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout)

    def close(self) -> None:
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
