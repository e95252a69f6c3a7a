"""Real-time set-up of a node's process: SCHED_FIFO priority, CPU affinity, CPU idle latency.

Why the whole process and not only the loop thread: a sample's way through a node runs through
Fast DDS's receive thread (which takes the message off shared memory), then the executor's
thread (the callback, the publish). Either one waiting behind a best-effort process delays the
loop, so every thread of the process gets the policy. Threads are created with their creator's
policy, so threads started later (a node's loop thread, Fast DDS's threads for a new peer)
inherit it.

What it buys on the 2-core test machine: docs/notes/2026-12-13-realtime-performance.md, section 0.

Requested through the environment (so it works the same for every node, composed or not, and
``flexlink-bringup --rt-priority`` only has to set it for its children):

``FLEXLINK_RT_PRIORITY``
    1-99: SCHED_FIFO at that priority; unset, empty or 0: the default (SCHED_OTHER).
``FLEXLINK_CPUS``
    CPU list such as ``1`` or ``0,1`` or ``0-1``: the process runs only on those CPUs.
``FLEXLINK_CPU_DMA_LATENCY_US``
    A limit [us] on how long an idle CPU may take to wake up, written to the kernel's PM QoS
    device ``/dev/cpu_dma_latency`` (as cyclictest does). 0 keeps idle CPUs polling instead of
    halting. Why: each sample crosses three processes, and every crossing wakes an idle CPU;
    on this KVM guest (``haltpoll`` idle driver, polling off) a halted virtual CPU takes tens
    of microseconds to wake, on bare metal a deep C-state as long. The price is CPUs that
    spin while idle (power; on a VM, the host sees both CPUs busy and, here, then stalls one
    for up to 8 ms about 1.5 times a second: docs/performance.md). The kernel drops the request
    when the process exits, however it exits, so a crash cannot leave the machine polling.

Without the privilege (CAP_SYS_NICE, or an RLIMIT_RTPRIO at least the priority) the request is
refused by the kernel; :func:`apply_realtime` then reports it and leaves what was refused as
it was, and the node runs on as a normal process (with a warning, like ros2_control does). A
SCHED_FIFO process that never sleeps would starve the machine; the kernel's real-time
throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps 5 % for everything
else.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from typing import Mapping

__all__ = ["RealtimeRequest", "RealtimeOutcome", "parse_cpu_list", "request_from_environment",
           "apply_realtime", "current_scheduling", "PRIORITY_ENV", "CPUS_ENV", "DMA_LATENCY_ENV"]

PRIORITY_ENV = "FLEXLINK_RT_PRIORITY"
CPUS_ENV = "FLEXLINK_CPUS"
DMA_LATENCY_ENV = "FLEXLINK_CPU_DMA_LATENCY_US"
PM_QOS_DEVICE = "/dev/cpu_dma_latency"
#: This process's PM QoS request as (open file, latency [us]); it holds while the file is open.
_pm_qos: tuple[int, int] | None = None
MAX_DMA_LATENCY_US = 2_000_000_000      # the kernel's PM QoS limit (a signed 32-bit value)


@dataclass(frozen=True)
class RealtimeRequest:
    """What to apply: ``priority`` 0 (leave the policy) or 1-99 (SCHED_FIFO); ``cpus`` None
    (leave the affinity) or the set of CPUs to run on; ``cpu_dma_latency_us`` None (leave it)
    or the idle-CPU wake-up limit [us]."""

    priority: int = 0
    cpus: frozenset[int] | None = None
    cpu_dma_latency_us: int | None = None

    def __post_init__(self):
        if not isinstance(self.priority, int) or not 0 <= self.priority <= 99:
            raise ValueError(f"real-time priority must be an integer 0-99 (0: off), "
                             f"got {self.priority!r}")
        if self.cpus is not None and not self.cpus:
            raise ValueError("the CPU set must not be empty")
        if self.cpu_dma_latency_us is not None and not (
                isinstance(self.cpu_dma_latency_us, int)
                and 0 <= self.cpu_dma_latency_us <= MAX_DMA_LATENCY_US):
            raise ValueError(f"CPU DMA latency must be an integer 0-{MAX_DMA_LATENCY_US} us, got "
                             f"{self.cpu_dma_latency_us!r}")

    @property
    def requested(self) -> bool:
        return self.priority > 0 or self.cpus is not None or self.cpu_dma_latency_us is not None


@dataclass
class RealtimeOutcome:
    """What :func:`apply_realtime` did: the threads changed and the refusals (one line each)."""

    threads: int = 0
    errors: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors


def parse_cpu_list(text: str) -> frozenset[int]:
    """``"0,2-3"`` -> ``{0, 2, 3}`` (the kernel's cpulist format).

    Raises
    ------
    ValueError
        Malformed entries, a descending range, or a CPU this machine does not have.
    """
    available = os.cpu_count() or 1
    cpus: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        try:
            lo, _, hi = part.partition("-")
            first, last = int(lo), int(hi or lo)
        except ValueError:
            raise ValueError(f"CPU list {text!r}: {part!r} is not a CPU number or a range "
                             "like 0-1") from None
        if first > last or first < 0:
            raise ValueError(f"CPU list {text!r}: {part!r} is not an ascending range of CPUs")
        if last >= available:
            raise ValueError(f"CPU list {text!r}: CPU {last} does not exist (this machine has "
                             f"CPUs 0-{available - 1})")
        cpus.update(range(first, last + 1))
    return frozenset(cpus)


def request_from_environment(environ: Mapping[str, str] | None = None) -> RealtimeRequest:
    """Read ``FLEXLINK_RT_PRIORITY``, ``FLEXLINK_CPUS`` and ``FLEXLINK_CPU_DMA_LATENCY_US``; a
    malformed value raises ``ValueError`` naming the variable and what it accepts."""
    environ = os.environ if environ is None else environ
    text = environ.get(PRIORITY_ENV, "").strip()
    if text and not (text.isdigit() and int(text) <= 99):
        raise ValueError(f"{PRIORITY_ENV}={text!r}: expected an integer 1-99 (SCHED_FIFO "
                         "priority) or 0 / empty (off)")
    cpus_text = environ.get(CPUS_ENV, "").strip()
    try:
        cpus = parse_cpu_list(cpus_text) if cpus_text else None
    except ValueError as exc:
        raise ValueError(f"{CPUS_ENV}: {exc}") from None
    latency = environ.get(DMA_LATENCY_ENV, "").strip()
    if latency and not (latency.isdigit() and int(latency) <= MAX_DMA_LATENCY_US):
        raise ValueError(f"{DMA_LATENCY_ENV}={latency!r}: expected an integer 0-"
                         f"{MAX_DMA_LATENCY_US} [us] (0: idle CPUs poll) or empty (unchanged)")
    return RealtimeRequest(priority=int(text or 0), cpus=cpus,
                           cpu_dma_latency_us=int(latency) if latency else None)


def _thread_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:                  # no procfs: the calling thread only
        return [0]


def apply_realtime(request: RealtimeRequest) -> RealtimeOutcome:
    """Apply ``request`` to every thread of this process (see the module docstring).

    Nothing is raised for a refusal (no privilege): it is listed in the outcome, once per kind,
    and the threads keep what the kernel refused (the other kinds are still applied). A thread
    that ended meanwhile is skipped.
    """
    outcome = RealtimeOutcome()
    if request.cpu_dma_latency_us is not None:
        _hold_cpu_dma_latency(request.cpu_dma_latency_us, outcome)
    changes = []
    if request.priority:
        changes.append((f"SCHED_FIFO priority {request.priority}",
                        lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO,
                                                          os.sched_param(request.priority)),
                        "needs CAP_SYS_NICE or an RLIMIT_RTPRIO at least the priority"))
    if request.cpus is not None:
        changes.append((f"CPUs {sorted(request.cpus)}",
                        lambda tid: os.sched_setaffinity(tid, request.cpus),
                        "CPUs outside this process's cgroup cpuset cannot be used"))
    threads = set()
    for what, change, needs in changes:
        for tid in _thread_ids():
            try:
                change(tid)
            except ProcessLookupError:
                continue
            except OSError as exc:
                outcome.errors.append(f"{what} refused: {exc.strerror} ({needs})")
                break
            threads.add(tid)
    outcome.threads = len(threads)
    return outcome


def _hold_cpu_dma_latency(latency_us: int, outcome: RealtimeOutcome) -> None:
    global _pm_qos
    try:
        fd = os.open(PM_QOS_DEVICE, os.O_WRONLY | os.O_CLOEXEC)
        os.write(fd, struct.pack("=i", latency_us))
    except OSError as exc:
        outcome.errors.append(f"CPU DMA latency {latency_us} us refused: {PM_QOS_DEVICE}: "
                              f"{exc.strerror} (needs write access to it, usually root)")
        return
    if _pm_qos is not None:
        os.close(_pm_qos[0])         # the new request replaces this process's old one
    _pm_qos = (fd, latency_us)


_POLICY_NAMES = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO",
                 os.SCHED_RR: "SCHED_RR", os.SCHED_BATCH: "SCHED_BATCH",
                 os.SCHED_IDLE: "SCHED_IDLE"}


def current_scheduling() -> dict[str, str]:
    """The calling thread's policy, priority and CPUs, for diagnostics."""
    policy = os.sched_getscheduler(0)
    cpus = sorted(os.sched_getaffinity(0))
    return {"sched_policy": _POLICY_NAMES.get(policy, str(policy)),
            "sched_priority": str(os.sched_getparam(0).sched_priority),
            "cpus": ",".join(map(str, cpus)),
            "cpu_dma_latency_request_us": "none" if _pm_qos is None else str(_pm_qos[1])}
