#!/usr/bin/env python3
"""The transport floor: an rclpy ping-pong between two processes on this machine.

A *ping* process publishes a sample (``std_msgs/Float64``, or a ``sensor_msgs/JointState`` like
``joint_states``) at ``--rate`` Hz (0: the next one as soon as the answer is back); a *pong* process
answers each with a ``std_msgs/Float64`` carrying the sample's sequence number, like the
``torque_command`` that answers a sample. The ping side measures the round trip (publish of the
sample to arrival of the answer, both on CLOCK_MONOTONIC) for each sample. Both processes use the
same executor kind (see ``_rclpy_loops``) and the loop's QoS (reliable, keep-last 10, volatile).

The harness also reads the CPU use of both processes from /proc over the measured window.

Examples
--------
    .venv/bin/python bench/bench_transport.py                          # all executors, 1 kHz
    .venv/bin/python bench/bench_transport.py --executor events --msg jointstate --rate 0 --json

The function :func:`measure_rtt` is used by ``bench_loop.py`` to measure the floor in the same run.
"""
from __future__ import annotations

import argparse
import os
import sys
import threading
import time
import uuid

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import (ProcCpu, bench_env, emit_event, emit_json, machine_info,  # noqa: E402
                     start_child, summarize)

MSG_KINDS = ("float64", "jointstate")
PACERS = ("timer", "thread")
EXECUTORS = ("single", "events", "waitset")


# ----------------------------------------------------------------------------------- child roles
def _make_sample_factory(msg_kind: str):
    """Return (message type, function seq -> message) for the ping direction."""
    if msg_kind == "float64":
        from std_msgs.msg import Float64

        def make(seq: int):
            return Float64(data=float(seq))

        return Float64, make
    from sensor_msgs.msg import JointState

    def make(seq: int):
        # Same shape as the plant's joint_states: one joint, position/velocity/effort.
        m = JointState()
        m.name = ["hub"]
        m.position = [float(seq)]
        m.velocity = [0.0]
        m.effort = [0.0]
        return m

    return JointState, make


def _seq_of(msg) -> int:
    return int(msg.position[0]) if hasattr(msg, "position") else int(msg.data)


def run_pong(args) -> int:
    import rclpy
    from std_msgs.msg import Float64

    from _common import loop_qos
    from _rclpy_loops import spin

    rclpy.init()
    node = rclpy.create_node("bench_pong", namespace=args.namespace)
    qos = loop_qos(reliable=args.qos == "reliable")
    msg_type, _ = _make_sample_factory(args.msg)
    pub = node.create_publisher(Float64, "bench_pong", qos)
    answer = Float64()

    def on_ping(msg) -> None:
        answer.data = float(_seq_of(msg))
        pub.publish(answer)

    node.create_subscription(msg_type, "bench_ping", on_ping, qos)
    emit_event("ready", pid=os.getpid())
    spin(node, args.executor, until=lambda: False)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def run_ping(args) -> int:
    import rclpy
    from std_msgs.msg import Float64

    from _common import loop_qos, self_cpu_seconds
    from _rclpy_loops import WaitSetLoop, spin

    rclpy.init()
    node = rclpy.create_node("bench_ping", namespace=args.namespace)
    qos = loop_qos(reliable=args.qos == "reliable")
    msg_type, make = _make_sample_factory(args.msg)
    pub = node.create_publisher(msg_type, "bench_ping", qos)
    total = args.warmup + args.samples
    t_send = np.full(total, -1, dtype=np.int64)
    t_recv = np.full(total, -1, dtype=np.int64)
    state = {"sent": 0, "received": 0, "window_cpu": None, "window_t": None, "dupes": 0}
    msgs = [make(i) for i in range(total)]  # built up front so building them is not measured
    lock = threading.Lock()

    def send_next() -> None:
        i = state["sent"]
        if i >= total:
            return
        state["sent"] = i + 1
        t_send[i] = time.perf_counter_ns()
        pub.publish(msgs[i])
        if i == total - 1:
            # The CPU window closes with the last send, not after the tail wait for answers.
            state["end_cpu"] = self_cpu_seconds()
            state["end_t"] = time.monotonic()
            emit_event("window_end")

    def on_pong(msg) -> None:
        now = time.perf_counter_ns()
        seq = int(msg.data)
        if 0 <= seq < total:
            if t_recv[seq] >= 0:
                state["dupes"] += 1
            else:
                t_recv[seq] = now
                state["received"] += 1
                if state["received"] == args.warmup:
                    state["window_cpu"] = self_cpu_seconds()
                    state["window_t"] = time.monotonic()
                    emit_event("window_start")
        if args.rate == 0:
            send_next()

    node.create_subscription(Float64, "bench_pong", on_pong, qos)

    # Discovery: wait until the pong's subscription and publisher are both matched.
    t0 = time.monotonic()
    sub = next(iter(node.subscriptions))
    while pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1:
        if time.monotonic() - t0 > args.discovery_timeout:
            emit_event("error", what="discovery timeout: pong not matched")
            return 2
        if args.executor == "waitset":
            time.sleep(0.02)
        else:
            rclpy.spin_once(node, timeout_sec=0.02)
    time.sleep(0.2)  # let the reliable writer-reader handshake settle before timing

    deadline = time.monotonic() + args.timeout
    period = 1.0 / args.rate if args.rate > 0 else 0.0
    def finished() -> bool:
        # Done when every sample is answered, or 0.5 s after the last one was sent: with
        # keep-last QoS a stalled reader drops the oldest samples (even when reliable), and
        # those answers never come; they are counted as lost.
        if state["received"] >= total or time.monotonic() > deadline:
            return True
        return state["sent"] >= total and time.perf_counter_ns() - t_send[total - 1] > 5e8

    if args.rate == 0:
        send_next()
        spin(node, args.executor, until=finished)
    elif args.executor == "waitset":
        # Dedicated loop: the wait set's timeout is the pacing, one thread does everything.
        loop = WaitSetLoop(node)
        t_next = time.perf_counter()
        while not finished():
            now = time.perf_counter()
            if now >= t_next:
                send_next()
                # Missed periods are skipped, not caught up with a burst (a burst overflows the
                # reader's keep-last queue and is not what a real-time loop should do either).
                t_next = max(t_next + period, now)
                continue
            if not loop.run_once(t_next - now):
                break
    elif args.pacer == "timer":
        node.create_timer(period, send_next)
        spin(node, args.executor, until=finished)
    else:
        # Dedicated pacing thread (absolute deadlines, time.sleep) + executor for the answers.
        def pacer() -> None:
            t_next = time.perf_counter()
            while not finished() and state["sent"] < total:
                t_next = max(t_next + period, time.perf_counter())  # skip missed periods
                dt = t_next - time.perf_counter()
                if dt > 0:
                    time.sleep(dt)
                with lock:
                    send_next()

        th = threading.Thread(target=pacer, daemon=True)
        th.start()
        spin(node, args.executor, until=finished)
        th.join(timeout=1.0)

    if "end_t" not in state:  # timed out before the last send
        state["end_cpu"], state["end_t"] = self_cpu_seconds(), time.monotonic()
        emit_event("window_end")
    cpu_s = state["end_cpu"] - (state["window_cpu"] or state["end_cpu"])
    wall = state["end_t"] - (state["window_t"] or state["end_t"])
    ok = (t_send >= 0) & (t_recv >= 0)
    ok[: args.warmup] = False
    rtt_us = (t_recv[ok] - t_send[ok]) / 1e3
    sends = t_send[args.warmup:][t_send[args.warmup:] >= 0]
    emit_event(
        "result",
        rtt_us=[round(float(v), 1) for v in rtt_us],
        send_interval_us=[round(float(v), 1) for v in np.diff(sends) / 1e3],
        lost=int(np.count_nonzero(t_recv[args.warmup:] < 0)),
        duplicates=state["dupes"],
        self_cpu_pct=100.0 * cpu_s / wall if wall > 0 else float("nan"),
    )
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ---------------------------------------------------------------------------------------- harness
def measure_rtt(executor: str = "events", msg: str = "jointstate", rate: float = 1000.0,
                samples: int = 5000, warmup: int = 500, qos: str = "reliable",
                pacer: str = "timer", env_extra: dict | None = None, echo: bool = False,
                timeout: float = 120.0) -> dict:
    """Run one ping-pong between two fresh processes and return its statistics.

    Returns a dict with the settings, ``rtt_*`` statistics in milliseconds, the ping-side send
    interval statistics in milliseconds, ``lost``, and the CPU use of each process.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if msg not in MSG_KINDS:
        raise ValueError(f"msg must be one of {MSG_KINDS}, got {msg!r}")
    if pacer not in PACERS:
        raise ValueError(f"pacer must be one of {PACERS}, got {pacer!r}")
    if rate < 0:
        raise ValueError(f"rate must be >= 0 Hz (0 = back-to-back), got {rate}")
    env = bench_env(extra=env_extra)
    ns = "/bench_" + uuid.uuid4().hex[:8]
    common = ["--executor", executor, "--msg", msg, "--qos", qos, "--namespace", ns]
    me = os.path.abspath(__file__)
    pong = start_child("pong", [sys.executable, me, "--role", "pong", *common], env, echo)
    ping = None
    try:
        pong.wait_event("ready", timeout=30)
        ping = start_child("ping", [sys.executable, me, "--role", "ping", *common,
                                    "--rate", str(rate), "--samples", str(samples),
                                    "--warmup", str(warmup), "--pacer", pacer,
                                    "--timeout", str(timeout)], env, echo)
        ping.wait_event("window_start", timeout=60)
        c0 = {"ping": ping.cpu.mark(), "pong": pong.cpu.mark()}
        ping.wait_event("window_end", timeout=timeout + 30)
        c1 = {"ping": ping.cpu.mark(), "pong": pong.cpu.mark()}
        res = ping.wait_event("result", timeout=30)
    finally:
        if ping is not None:
            try:
                ping.proc.wait(timeout=10)  # it exits by itself after its result
            except Exception:  # noqa: BLE001 - stop() below escalates
                pass
            ping.stop()
        pong.stop()
    rtt = np.asarray(res["rtt_us"]) / 1e3
    out = {
        "executor": executor, "msg": msg, "rate_hz": rate, "qos": qos,
        "pacer": pacer if rate > 0 and executor != "waitset" else ("waitset" if rate > 0 else "none"),
        **summarize(rtt, prefix="rtt_ms_"),
        "lost": res["lost"], "duplicates": res["duplicates"],
    }
    if rate > 0:
        iv = np.asarray(res["send_interval_us"]) / 1e3
        s = summarize(iv, prefix="send_interval_ms_")
        out.update({k: s[k] for k in ("send_interval_ms_p50", "send_interval_ms_p99",
                                      "send_interval_ms_max")})
        out["send_late_pct"] = float(100.0 * np.mean(iv > 1.5e3 / rate)) if iv.size else float("nan")
    for who in ("ping", "pong"):
        cpu = ProcCpu.between(c0[who], c1[who])
        out[f"{who}_cpu_pct"] = cpu["cpu_pct"]
        out[f"{who}_ctxt_per_s"] = cpu["ctxt_vol_per_s"] + cpu["ctxt_invol_per_s"]
    return out


def _print_table(rows: list[dict]) -> None:
    hdr = (f"{'executor':8} {'pacer':7} {'msg':10} {'qos':11} {'rate':>6} {'n':>6} {'p50':>7} "
           f"{'p90':>7} {'p99':>7} {'max':>7} {'lost':>4} {'cpu ping':>8} {'cpu pong':>8}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        print(f"{r['executor']:8} {r['pacer']:7} {r['msg']:10} {r['qos']:11} {r['rate_hz']:6.0f} "
              f"{r['rtt_ms_n']:6d} {r['rtt_ms_p50']:7.3f} {r['rtt_ms_p90']:7.3f} "
              f"{r['rtt_ms_p99']:7.3f} {r['rtt_ms_max']:7.3f} {r['lost']:4d} "
              f"{r['ping_cpu_pct']:7.1f}% {r['pong_cpu_pct']:7.1f}%")
    print("(round-trip times in ms; CPU in % of one core over the measured window)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--role", choices=("harness", "ping", "pong"), default="harness",
                    help=argparse.SUPPRESS)
    ap.add_argument("--namespace", default="/bench", help=argparse.SUPPRESS)
    ap.add_argument("--executor", default="all", choices=(*EXECUTORS, "all"),
                    help="executor kind used by both processes (default: all, one run each)")
    ap.add_argument("--msg", default="jointstate", choices=MSG_KINDS,
                    help="message sent by ping (the answer is always Float64)")
    ap.add_argument("--rate", type=float, default=1000.0,
                    help="ping rate in Hz; 0 = next ping as soon as the answer arrives")
    ap.add_argument("--samples", type=int, default=5000, help="measured round trips per run")
    ap.add_argument("--warmup", type=int, default=500, help="round trips discarded at the start")
    ap.add_argument("--qos", default="reliable", choices=("reliable", "best_effort"))
    ap.add_argument("--pacer", default="timer", choices=PACERS,
                    help="how ping is paced with an executor: an rclpy timer, or a dedicated "
                         "thread sleeping to absolute deadlines")
    ap.add_argument("--repeat", type=int, default=1, help="runs per configuration")
    ap.add_argument("--timeout", type=float, default=120.0, help=argparse.SUPPRESS)
    ap.add_argument("--discovery-timeout", type=float, default=30.0, help=argparse.SUPPRESS)
    ap.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                    help="extra environment for both processes, e.g. "
                         "RMW_FASTRTPS_PUBLICATION_MODE=ASYNCHRONOUS (repeatable)")
    ap.add_argument("--json", action="store_true", help="print one JSON line per run")
    ap.add_argument("--echo", action="store_true", help="show the children's log output")
    args = ap.parse_args(argv)

    if args.role == "pong":
        return run_pong(args)
    if args.role == "ping":
        return run_ping(args)
    if args.samples < 1 or args.warmup < 0 or args.repeat < 1:
        ap.error("--samples and --repeat must be >= 1, --warmup >= 0")

    executors = EXECUTORS if args.executor == "all" else (args.executor,)
    info = machine_info()
    if not args.json:
        print(f"# bench_transport {info}")
    rows = []
    for _ in range(args.repeat):
        for ex in executors:
            r = measure_rtt(ex, args.msg, args.rate, args.samples, args.warmup, args.qos,
                            args.pacer, env_extra=dict(kv.split("=", 1) for kv in args.env) or None,
                            echo=args.echo, timeout=args.timeout)
            if args.env:
                r["env"] = dict(kv.split("=", 1) for kv in args.env)
            r["loadavg_1min_at_start"] = info["loadavg_1min"]
            rows.append(r)
            if args.json:
                emit_json(r)
    if not args.json:
        _print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
