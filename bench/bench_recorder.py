#!/usr/bin/env python3
"""Recorder throughput: messages per second that ``recorder_node`` writes to the bag with no loss.

For each rate in ``--rates`` a fresh ``recorder_node`` (the real node, sqlite3 or mcap) records
its namespace while a publisher process sends ``--duration`` seconds of ``joint_states``
(JointState, the rig's sample, reliable keep-last 1000 as the plant publishes it) at that rate
(in bursts of rate/1000 messages per millisecond; ``0`` = back-to-back as fast as rclpy
publishes). The recorder is then stopped with SIGINT, the bag is read back with ``rosbags``, and
the messages in it are counted and checked (every sequence number present, none twice).

Reported per rate: messages sent, achieved send rate, messages in the bag, lost, duplicates,
and the recorder's CPU use. The throughput is the highest rate with no loss.

Example
-------
    .venv/bin/python bench/bench_recorder.py --rates 1000 2000 5000 0 --duration 5
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import uuid

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import ProcCpu, bench_env, emit_event, emit_json, machine_info, start_child  # noqa: E402


def run_publisher(args) -> int:
    import rclpy
    from sensor_msgs.msg import JointState

    from flexlink_ros import qos
    from flexlink_common import topics

    rclpy.init()
    node = rclpy.create_node("bench_recorder_source", namespace=args.namespace)
    pub = node.create_publisher(JointState, topics.JOINT_STATES, qos.publisher_profile(qos.SAMPLES))
    t0 = time.monotonic()
    while pub.get_subscription_count() < 1:
        if time.monotonic() - t0 > 30:
            emit_event("error", what="recorder did not subscribe to joint_states within 30 s")
            return 2
        time.sleep(0.02)
    time.sleep(1.0)  # both sides matched (a volatile reader drops what came before it matched)
    msg = JointState()
    msg.name = ["hub"]
    msg.velocity = [0.0]
    msg.effort = [0.0]
    n_total = int(args.rate * args.duration) if args.rate > 0 else None
    sent = 0
    emit_event("start")
    t_start = time.perf_counter()
    t_end = t_start + args.duration
    if args.rate > 0:
        burst = max(1, int(round(args.rate / 1000.0)))
        tick = burst / args.rate
        t_next = t_start
        while sent < n_total:
            for _ in range(min(burst, n_total - sent)):
                msg.position = [float(sent)]
                pub.publish(msg)
                sent += 1
            t_next += tick
            dt = t_next - time.perf_counter()
            if dt > 0:
                time.sleep(dt)
    else:
        while time.perf_counter() < t_end:
            msg.position = [float(sent)]
            pub.publish(msg)
            sent += 1
    elapsed = time.perf_counter() - t_start
    emit_event("sent", sent=sent, elapsed_s=elapsed)
    time.sleep(args.linger)  # keep the writer alive so reliable resends can complete
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def count_bag(bag_dir: str, topic: str) -> tuple[int, int, int]:
    """(messages on ``topic``, distinct sequence numbers, highest sequence + 1) from the bag."""
    from rosbags.highlevel import AnyReader
    from pathlib import Path

    seen = set()
    n = 0
    with AnyReader([Path(bag_dir)]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            seen.add(int(msg.position[0]))
            n += 1
    return n, len(seen), (max(seen) + 1) if seen else 0


def measure(rate: float, duration: float, storage: str, workdir: str, echo: bool = False) -> dict:
    env = bench_env()
    ns = "/bench_" + uuid.uuid4().hex[:8]
    bag = os.path.join(workdir, f"bag_{storage}_{int(rate)}_{uuid.uuid4().hex[:4]}")
    bindir = os.path.dirname(sys.executable)
    rec = start_child("recorder", [os.path.join(bindir, "recorder_node"), bag, "--storage", storage,
                                   "--ros-args", "-r", f"__ns:={ns}"], env, echo)
    src = None
    try:
        src = start_child("source", [sys.executable, os.path.abspath(__file__), "--role", "source",
                                     "--namespace", ns, "--rate", str(rate),
                                     "--duration", str(duration)], env, echo)
        src.wait_event("start", timeout=60)
        c0 = rec.cpu.mark()
        sent = src.wait_event("sent", timeout=duration * 10 + 60)
        time.sleep(1.0)  # let the recorder drain its queue
        c1 = rec.cpu.mark()
    finally:
        rc = rec.stop(timeout=15)
        if src is not None:
            src.stop()
    n, distinct, _ = count_bag(bag, f"{ns}/joint_states")
    cpu = ProcCpu.between(c0, c1)
    return {"storage": storage, "rate_hz": rate, "sent": sent["sent"],
            "send_rate_hz": sent["sent"] / sent["elapsed_s"], "in_bag": n,
            "lost": sent["sent"] - distinct, "duplicates": n - distinct,
            "recorder_cpu_pct": cpu["cpu_pct"], "recorder_exit": rc}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--role", default="harness", choices=("harness", "source"), help=argparse.SUPPRESS)
    ap.add_argument("--namespace", default="/bench", help=argparse.SUPPRESS)
    ap.add_argument("--rate", type=float, default=1000.0, help=argparse.SUPPRESS)
    ap.add_argument("--linger", type=float, default=2.0, help=argparse.SUPPRESS)
    ap.add_argument("--rates", type=float, nargs="+", default=[1000.0, 2000.0, 5000.0, 0.0],
                    help="publish rates [msg/s] to try; 0 = as fast as possible")
    ap.add_argument("--duration", type=float, default=5.0, help="seconds of publishing per rate")
    ap.add_argument("--storage", default="sqlite3", choices=("sqlite3", "mcap"))
    ap.add_argument("--keep", action="store_true", help="keep the bags (path printed)")
    ap.add_argument("--json", action="store_true", help="one JSON line per rate")
    ap.add_argument("--echo", action="store_true")
    args = ap.parse_args(argv)
    if args.role == "source":
        return run_publisher(args)
    if args.duration <= 0 or any(r < 0 for r in args.rates):
        ap.error("--duration must be > 0 s and every rate >= 0 msg/s")
    info = machine_info()
    workdir = tempfile.mkdtemp(prefix="bench_recorder_")
    if not args.json:
        print(f"# bench_recorder {info} bags in {workdir}")
        print(f"{'storage':8} {'rate':>7} {'sent':>7} {'sent/s':>8} {'in bag':>7} {'lost':>6} "
              f"{'dup':>4} {'rec cpu%':>8}")
    for rate in args.rates:
        r = measure(rate, args.duration, args.storage, workdir, args.echo)
        r["loadavg_1min_at_start"] = info["loadavg_1min"]
        if args.json:
            emit_json(r)
        else:
            print(f"{r['storage']:8} {r['rate_hz']:7.0f} {r['sent']:7d} {r['send_rate_hz']:8.0f} "
                  f"{r['in_bag']:7d} {r['lost']:6d} {r['duplicates']:4d} {r['recorder_cpu_pct']:8.1f}")
    if not args.keep:
        import shutil
        shutil.rmtree(workdir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
