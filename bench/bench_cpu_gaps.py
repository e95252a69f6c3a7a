"""The machine's own floor: how long a running thread is held off its CPU, with nothing else to do.

A thread spins reading the clock for ``--duration`` seconds, pinned to one CPU; every gap
between two readings longer than ``--threshold-us`` is time the thread did not run (an
interrupt, the kernel, or, on a virtual machine, the host not running the virtual CPU). No
loop on this machine can be steadier than this, whatever the middleware does.

Three set-ups, run one after the other:

- ``one_busy``: one spinning thread, the other CPUs idle (halted);
- ``all_busy``: one spinning thread per CPU;
- ``one_busy_idle_polling``: one spinning thread while this process holds
  ``/dev/cpu_dma_latency`` at 0, so the idle CPUs poll instead of halting (needs root; what
  ``FLEXLINK_CPU_DMA_LATENCY_US=0`` does for a node).

Usage::

    .venv/bin/python bench/bench_cpu_gaps.py [--duration 8] [--json]
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import emit_json, machine_info  # noqa: E402


def spin_and_record_gaps(cpu: int, duration_s: float, threshold_ns: int) -> list[float]:
    """Spin on ``cpu`` for ``duration_s``; return the gaps longer than ``threshold_ns`` [ms]."""
    os.sched_setaffinity(0, {cpu})
    gaps = []
    clock = time.perf_counter_ns
    last = clock()
    end = last + int(duration_s * 1e9)
    while last < end:
        now = clock()
        if now - last > threshold_ns:
            gaps.append((now - last) * 1e-6)
        last = now
    return gaps


def _worker(cpu, duration_s, threshold_ns, queue):
    queue.put(spin_and_record_gaps(cpu, duration_s, threshold_ns))


def run_setup(name: str, duration_s: float, threshold_us: float) -> dict:
    cpus = sorted(os.sched_getaffinity(0))
    spinning = cpus if name == "all_busy" else cpus[:1]
    pm_qos = None
    if name == "one_busy_idle_polling":
        try:
            pm_qos = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
            os.write(pm_qos, (0).to_bytes(4, sys.byteorder, signed=True))
        except OSError as exc:
            return {"setup": name, "skipped": f"/dev/cpu_dma_latency: {exc.strerror}"}
    try:
        ctx = mp.get_context("fork")
        queue = ctx.Queue()
        procs = [ctx.Process(target=_worker, args=(c, duration_s, int(threshold_us * 1e3), queue))
                 for c in spinning]
        for p in procs:
            p.start()
        results = [queue.get() for _ in procs]
        for p in procs:
            p.join()
    finally:
        if pm_qos is not None:
            os.close(pm_qos)
    gaps = np.array(results[0])          # the first CPU's thread, comparable across set-ups
    return {"setup": name, "cpu": spinning[0], "spinning_threads": len(spinning),
            "duration_s": duration_s, "threshold_us": threshold_us,
            "gaps_per_s": len(gaps) / duration_s,
            "gaps_over_1ms_per_s": float(np.sum(gaps > 1.0)) / duration_s,
            "gap_max_ms": float(gaps.max()) if gaps.size else 0.0,
            "held_off_pct": 100.0 * float(gaps.sum()) * 1e-3 / duration_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=8.0, help="seconds per set-up (default 8)")
    ap.add_argument("--threshold-us", type=float, default=100.0,
                    help="count gaps longer than this [us] (default 100)")
    ap.add_argument("--json", action="store_true", help="one JSON line per set-up")
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.threshold_us <= 0:
        ap.error("--duration and --threshold-us must be > 0")
    info = machine_info()
    if not args.json:
        print(f"# bench_cpu_gaps {info}")
    for setup in ("one_busy", "all_busy", "one_busy_idle_polling"):
        res = run_setup(setup, args.duration, args.threshold_us)
        res["loadavg_1min_at_start"] = info["loadavg_1min"]
        if args.json:
            emit_json(res)
        else:
            print("  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in res.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
