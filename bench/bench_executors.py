#!/usr/bin/env python3
"""Period jitter of a periodic loop at ``--rate`` Hz (1 kHz default), per way of running it.

Each variant runs in a fresh process (one rclpy context, a node with one subscription so the
wait set is not empty, as in a plant node) for ``--duration`` seconds and records the
CLOCK_MONOTONIC time of every tick:

``single-timer``   an rclpy timer (steady clock) on the SingleThreadedExecutor
``events-timer``   an rclpy timer (steady clock) on the experimental EventsExecutor
``thread-sleep``   a dedicated thread sleeping to absolute deadlines, ``flexlink_plant.pacer.Pacer``
                   with the thread's timer slack lowered (what ``sim_node`` and
                   ``hw_bridge_node`` run), while the main thread spins an EventsExecutor for
                   the subscription
``waitset``        a dedicated loop: one thread waits on the rcl wait set with the time left to
                   the next deadline as timeout (no executor), and ticks when it is due

Reported: the period's p50/p99/max, the share of periods longer than 1.5 T ("late"), the
achieved rate, how far each tick is behind the ideal schedule ``t0 + k T``
(``late_vs_schedule_ms_*``: a loop that loses ticks or restarts late falls behind the wall
clock, which a period statistic does not show), and the process's CPU use (percent of one core,
``resource.getrusage``).

Example
-------
    .venv/bin/python bench/bench_executors.py --rate 1000 --duration 10
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import MARK, bench_env, emit_event, emit_json, machine_info, summarize  # noqa: E402

VARIANTS = ("single-timer", "events-timer", "thread-sleep", "waitset")


def run_variant(variant: str, rate: float, duration: float) -> dict:
    """Child side: run one variant, return its tick statistics."""
    import rclpy
    from rclpy.clock import Clock, ClockType
    from std_msgs.msg import Float64

    from _common import loop_qos, self_cpu_seconds
    from _rclpy_loops import WaitSetLoop, make_executor, spin

    rclpy.init()
    node = rclpy.create_node("bench_jitter", namespace="/bench_jitter_%d" % os.getpid())
    node.create_subscription(Float64, "unused", lambda _m: None, loop_qos())
    period = 1.0 / rate
    n_target = int(duration * rate) + 1
    ticks = np.zeros(n_target + 10, dtype=np.int64)
    count = [0]

    def tick() -> None:
        i = count[0]
        if i < ticks.size:
            ticks[i] = time.perf_counter_ns()
        count[0] = i + 1

    done = lambda: count[0] >= n_target  # noqa: E731
    cpu0, t0 = self_cpu_seconds(), time.monotonic()
    if variant in ("single-timer", "events-timer"):
        node.create_timer(period, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        spin(node, "single" if variant == "single-timer" else "events", until=done, poll_s=0.05)
    elif variant == "thread-sleep":
        from flexlink_plant.pacer import Pacer, lower_timer_slack

        def loop() -> None:
            lower_timer_slack()
            pacer = Pacer(period)
            while not done():
                pacer.wait()
                tick()

        th = threading.Thread(target=loop, daemon=True)
        th.start()
        spin(node, "events", until=done, poll_s=0.05)
        th.join(timeout=1.0)
    elif variant == "waitset":
        ws = WaitSetLoop(node)
        t_next = time.perf_counter()
        while not done():
            now = time.perf_counter()
            if now >= t_next:
                tick()
                t_next = max(t_next + period, now)  # skip missed periods, no burst
                continue
            if not ws.run_once(t_next - now):
                break
    else:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    cpu = 100.0 * (self_cpu_seconds() - cpu0) / (time.monotonic() - t0)
    n = min(count[0], ticks.size)
    periods = np.diff(ticks[:n]) / 1e9
    s = summarize(periods, scale=1e3, prefix="period_ms_")
    behind = (ticks[:n] - ticks[0]) / 1e9 - np.arange(n) * period
    b = summarize(behind, scale=1e3, prefix="late_vs_schedule_ms_")
    node.destroy_node()
    rclpy.try_shutdown()
    return {
        "variant": variant, "rate_hz": rate,
        "achieved_hz": float(1.0 / periods.mean()) if periods.size else float("nan"),
        **{k: s[k] for k in ("period_ms_n", "period_ms_p50", "period_ms_p99", "period_ms_p99.9",
                             "period_ms_max", "period_ms_std")},
        "late_pct": float(100.0 * np.mean(periods > 1.5 * period)) if periods.size else float("nan"),
        **{k: b[k] for k in ("late_vs_schedule_ms_p50", "late_vs_schedule_ms_p99",
                             "late_vs_schedule_ms_max")},
        "cpu_pct": cpu,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variant", default="all", choices=(*VARIANTS, "all"))
    ap.add_argument("--rate", type=float, default=1000.0, help="loop rate [Hz]")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per variant")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="one JSON line per run")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if not (0 < args.rate <= 20000) or args.duration <= 0:
        ap.error("--rate must be in (0, 20000] Hz and --duration > 0 s")
    if args.child:
        emit_event("result", **run_variant(args.variant, args.rate, args.duration))
        return 0
    variants = VARIANTS if args.variant == "all" else (args.variant,)
    info = machine_info()
    if not args.json:
        print(f"# bench_executors {info}")
        print(f"{'variant':14} {'Hz':>8} {'p50 ms':>8} {'p99 ms':>8} {'p99.9':>8} {'max ms':>8} "
              f"{'late%':>6} {'behind p50/p99 ms':>18} {'cpu%':>6}")
    for _ in range(args.repeat):
        for v in variants:
            cp = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", "--variant", v,
                                 "--rate", str(args.rate), "--duration", str(args.duration)],
                                env=bench_env(), capture_output=True, text=True,
                                timeout=args.duration * 5 + 60)
            lines = [ln for ln in cp.stdout.splitlines() if ln.startswith(MARK)]
            if cp.returncode != 0 or not lines:
                print(f"{v}: failed (exit {cp.returncode}): {cp.stderr[-800:]}", file=sys.stderr)
                continue
            import json
            r = json.loads(lines[-1][len(MARK):])
            r.pop("event", None)
            r["loadavg_1min_at_start"] = info["loadavg_1min"]
            if args.json:
                emit_json(r)
            else:
                print(f"{r['variant']:14} {r['achieved_hz']:8.1f} {r['period_ms_p50']:8.3f} "
                      f"{r['period_ms_p99']:8.3f} {r['period_ms_p99.9']:8.3f} "
                      f"{r['period_ms_max']:8.3f} {r['late_pct']:6.2f} "
                      f"{r['late_vs_schedule_ms_p50']:8.3f}/{r['late_vs_schedule_ms_p99']:8.3f} "
                      f"{r['cpu_pct']:6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
