"""Shared helpers for the benchmarks in ``bench/``.

Benchmarks print numbers; they never pass or fail on time. This module holds what every bench
needs: robust statistics (percentiles, not means), one-line JSON output, the middleware
environment a bench runs in, the QoS the loop uses, CPU accounting of child processes read from
``/proc`` (no psutil), and start-up/shut-down of the child processes a bench measures (on
:mod:`flexlink_ros.child_process`, the runner the tests and the bring-up use).

Child processes talk to their harness with lines ``@@ {json}`` on stdout, so their ordinary log
output can be shown or ignored without confusing the protocol.
"""
from __future__ import annotations

import json
import os
import platform
import queue
import random
import sys
import time
from dataclasses import dataclass
from typing import Any, Iterable, Optional

import numpy as np

__all__ = [
    "MARK",
    "summarize",
    "emit_json",
    "emit_event",
    "bench_env",
    "machine_info",
    "loop_qos",
    "ProcCpu",
    "self_cpu_seconds",
    "Child",
    "start_child",
]

#: Prefix of the protocol lines a child process prints for its harness.
MARK = "@@ "

#: Percentiles reported everywhere. p99 and max matter for a real-time loop; the median alone hides
#: the tail that makes a 1 kHz loop miss deadlines.
PERCENTILES = (50, 90, 99, 99.9)


def summarize(values: Iterable[float], scale: float = 1.0, prefix: str = "") -> dict[str, float]:
    """Robust summary of a sample: count, min, percentiles, max, mean and standard deviation.

    Parameters
    ----------
    values : iterable of float
        The samples (for example round-trip times in seconds).
    scale : float
        Factor applied to every statistic (``1e3`` turns seconds into milliseconds).
    prefix : str
        Prepended to each key (``"rtt_"`` gives ``rtt_p50`` ...).

    Returns
    -------
    dict
        ``n``, ``min``, ``p50``, ``p90``, ``p99``, ``p99.9``, ``max``, ``mean``, ``std``;
        all NaN except ``n`` when the sample is empty.
    """
    a = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"summarize expects a 1-D sample, got shape {a.shape}")
    out: dict[str, float] = {f"{prefix}n": int(a.size)}
    if a.size == 0:
        for k in ("min", *[f"p{p:g}" for p in PERCENTILES], "max", "mean", "std"):
            out[f"{prefix}{k}"] = float("nan")
        return out
    out[f"{prefix}min"] = float(a.min() * scale)
    for p, v in zip(PERCENTILES, np.percentile(a, PERCENTILES)):
        out[f"{prefix}p{p:g}"] = float(v * scale)
    out[f"{prefix}max"] = float(a.max() * scale)
    out[f"{prefix}mean"] = float(a.mean() * scale)
    out[f"{prefix}std"] = float(a.std() * scale)
    return out


def _round(obj: Any, digits: int = 4) -> Any:
    if isinstance(obj, float):
        return round(obj, digits) if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _round(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_round(v, digits) for v in obj]
    return obj


def emit_json(obj: dict, stream=None) -> None:
    """Print ``obj`` as one JSON line (floats rounded, NaN as null) and flush."""
    stream = stream or sys.stdout
    stream.write(json.dumps(_round(obj), sort_keys=False) + "\n")
    stream.flush()


def emit_event(event: str, **fields: Any) -> None:
    """Print a protocol line ``@@ {"event": ..., ...}`` for the harness (child side)."""
    sys.stdout.write(MARK + json.dumps({"event": event, **fields}) + "\n")
    sys.stdout.flush()


def bench_env(domain_id: Optional[int] = None, extra: Optional[dict] = None) -> dict[str, str]:
    """Environment for the child processes of one bench run.

    Each run gets its own ROS domain (so parallel test sessions on this machine are neither
    disturbed nor measured) and localhost-only discovery, like the test suite.
    """
    env = dict(os.environ)
    if domain_id is None:
        # Same range as test/conftest.py (0-101 are safe for Fast DDS on Linux); benches also put
        # their topics in a run-unique namespace, so a collision with a test session is harmless.
        domain_id = random.Random(os.getpid() ^ time.time_ns()).randint(1, 100)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["PYTHONUNBUFFERED"] = "1"
    if extra:
        env.update({k: str(v) for k, v in extra.items()})
    return env


def machine_info() -> dict[str, Any]:
    """Settings that qualify every number: cores, load at start, Python, rclpy, middleware."""
    try:
        load1, load5, _ = os.getloadavg()
    except OSError:
        load1 = load5 = float("nan")
    try:
        from importlib.metadata import version
        rclpy_version = version("ros-jazzy-rclpy")
    except Exception:  # noqa: BLE001 - informative only
        rclpy_version = "unknown"
    return {
        "cpus": os.cpu_count(),
        "loadavg_1min": load1,
        "loadavg_5min": load5,
        "python": platform.python_version(),
        "rclpy": rclpy_version,
        "rmw": os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp"),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def loop_qos(reliable: bool = True, depth: Optional[int] = None):
    """The QoS of the control-loop topics (``flexlink_ros.qos.SAMPLES``: reliable, keep-last
    1000, volatile), optionally best-effort or with another depth, for comparisons.

    Imported lazily so that modules using only the statistics helpers do not need rclpy.
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from flexlink_ros import qos

    base = qos.SAMPLES
    return QoSProfile(
        history=base.history, depth=base.depth if depth is None else int(depth),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=base.durability)


_CLK_TCK = os.sysconf("SC_CLK_TCK")


@dataclass
class CpuSample:
    """CPU time of a process (user + system, all threads) at a wall-clock instant."""

    wall: float
    user: float
    system: float
    voluntary_ctxt: int
    involuntary_ctxt: int


class ProcCpu:
    """CPU accounting of a (child) process from ``/proc/PID/stat`` and ``/proc/PID/status``.

    ``mark()`` takes a sample; ``since(sample)`` gives the CPU share (percent of one core) and the
    context switches between that sample and now. Works for any pid we may read, so the harness
    measures its children without their cooperation.
    """

    def __init__(self, pid: int):
        self.pid = int(pid)

    def mark(self) -> CpuSample:
        with open(f"/proc/{self.pid}/stat", "rb") as f:
            raw = f.read().decode()
        # The command name (field 2) may contain spaces; the fields after its ')' are fixed.
        fields = raw[raw.rindex(")") + 2:].split()
        utime, stime = int(fields[11]), int(fields[12])
        vol = invol = 0
        with open(f"/proc/{self.pid}/status") as f:
            for line in f:
                if line.startswith("voluntary_ctxt_switches"):
                    vol = int(line.split()[1])
                elif line.startswith("nonvoluntary_ctxt_switches"):
                    invol = int(line.split()[1])
        return CpuSample(time.monotonic(), utime / _CLK_TCK, stime / _CLK_TCK, vol, invol)

    @staticmethod
    def between(a: CpuSample, b: CpuSample) -> dict[str, float]:
        """CPU use between two samples: percent of one core (user, system, total), switches/s."""
        dt = max(b.wall - a.wall, 1e-9)
        user = (b.user - a.user) / dt * 100.0
        system = (b.system - a.system) / dt * 100.0
        return {
            "cpu_pct": user + system,
            "cpu_user_pct": user,
            "cpu_sys_pct": system,
            "ctxt_vol_per_s": (b.voluntary_ctxt - a.voluntary_ctxt) / dt,
            "ctxt_invol_per_s": (b.involuntary_ctxt - a.involuntary_ctxt) / dt,
        }


def self_cpu_seconds() -> float:
    """CPU seconds (user + system) used so far by this process, from ``resource.getrusage``."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


class Child:
    """A measured child process whose ``@@`` protocol lines are collected as events.

    Runs on :class:`flexlink_ros.child_process.ChildProcess` (the runner tests and the bring-up
    use); other output lines go to :attr:`log` (and to stderr with ``echo``).
    """

    def __init__(self, name: str, argv: list[str], env: dict[str, str], echo: bool = False):
        from flexlink_ros.child_process import ChildProcess

        self.name = name
        self.echo = echo
        self.events: "queue.Queue[dict]" = queue.Queue()
        self.log: list[str] = []
        self.runner = ChildProcess(argv, env=env, replace_env=True, on_line=self._on_line,
                                   keep_lines=False)
        self.proc = self.runner.proc

    def _on_line(self, line: str) -> None:
        if line.startswith(MARK):
            try:
                self.events.put(json.loads(line[len(MARK):]))
                return
            except json.JSONDecodeError:
                pass
        self.log.append(line)
        if self.echo:
            sys.stderr.write(f"[{self.name}] {line}\n")

    def wait_event(self, event: str, timeout: float) -> dict:
        """Block until the child reports ``event``; raise with the child's log if it does not."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"{self.name}: no '{event}' within {timeout:.0f} s; "
                                   f"log tail: {self.log[-10:]}")
            try:
                ev = self.events.get(timeout=min(remaining, 0.2))
            except queue.Empty:
                if self.proc.poll() is not None:
                    self.runner.wait(5.0)       # the reader has taken the last lines
                    if self.events.empty():
                        raise RuntimeError(f"{self.name} exited with {self.proc.returncode} before "
                                           f"'{event}'; log tail: {self.log[-15:]}")
                continue
            if ev.get("event") == event:
                return ev
            if ev.get("event") == "error":
                raise RuntimeError(f"{self.name} reported an error: {ev}")

    @property
    def cpu(self) -> ProcCpu:
        return ProcCpu(self.proc.pid)

    def stop(self, timeout: float = 5.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL after timeouts, like launch does."""
        return self.runner.stop(timeouts=(timeout, timeout))


def start_child(name: str, argv: list[str], env: dict[str, str], echo: bool = False) -> Child:
    """Start ``argv`` with ``env`` (the whole environment), collecting its protocol lines."""
    return Child(name, argv, env, echo)


def paired_checkouts(checkouts: list, code: str, args: list[str], pairs: int) -> tuple[list, list]:
    """Run ``code`` in one warmed worker per checkout and let them take turns.

    Each worker is ``python -c code *args`` in its checkout (its own code on ``PYTHONPATH``,
    BLAS single-threaded, at ``nice 15``); it prints ``ready`` once warm, then one JSON line per
    ``run`` line it reads. Per pair every worker runs once, the order alternating from pair to
    pair, so a load that drifts hits all alike. Returns (per checkout the parsed lines, the
    1-minute load at each pair's start).
    """
    import subprocess
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONPATH=".")
    workers = [subprocess.Popen(["nice", "-n", "15", sys.executable, "-c", code, *args], cwd=d,
                                env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
               for d in checkouts]
    try:
        for d, w in zip(checkouts, workers):
            if w.stdout.readline().strip() != "ready":
                raise SystemExit(f"{d}: the worker did not start (see its error above)")
        results: list[list] = [[] for _ in workers]
        loads = []
        for i in range(pairs):
            loads.append(os.getloadavg()[0])
            for j in (range(len(workers)) if i % 2 == 0 else reversed(range(len(workers)))):
                workers[j].stdin.write("run\n")
                workers[j].stdin.flush()
                results[j].append(json.loads(workers[j].stdout.readline()))
    finally:
        for w in workers:
            w.stdin.close()
            w.wait()
    return results, loads
