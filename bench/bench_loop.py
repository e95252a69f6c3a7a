#!/usr/bin/env python3
"""The closed loop through ROS 2: sim (real time) -> estimator -> controller -> sim, as processes.

Starts ``sim_node`` in real-time mode at ``--rate`` Hz plus either the real ``estimator_node`` and
``mpc_node`` (``--chain nodes``, the default) or two stand-in relays that do no computation
(``--chain relay``: joint_states -> a zero estimate -> a zero torque; the pure cost of the
three-process chain). The harness publishes the reference (0 rad, the rest position) and reads
the nodes' ``diagnostics``; the loop numbers come from the sim node, which knows when it
published sample k and when the first command after it arrived.

Before the loop, the transport floor is measured in the same run (``bench_transport``: a
JointState/Float64 ping-pong between two fresh processes with the same executor and QoS), so the
loop latency can be given as a ratio to the middleware's own round trip.

Output (``--json``: one line) includes ``loop_rate_hz``, ``overrun_pct`` (the plant's deadline
account, :func:`deadline_overrun_pct`: the share of the nominal periods that got no command in
time or never ran; 0..100 by construction), ``lost_periods_pct`` (the plant's schedule restarted
after a stall), ``latency_p50_ms`` / ``latency_p99_ms`` (sample published ->
answering command published), ``transport_rtt_p50_ms`` and CPU per node (percent of one core,
from /proc).

Where the latency comes from: ``torque_command`` is a bare Float64, so the plant cannot tell
which sample a command answers; its own ``latency.*`` is "first command after the sample", and a
late answer to sample k-1 arriving in period k passes for k's answer (reported here as
``plant_*``, biased low once answers are late: at 1 kHz it showed p99 0.85 ms while 17 % of the
answers were in fact later than a period). The controller knows the stamp of the sample it
answers, so ``mpc_node``'s ``answer_latency.*`` (stamp -> command published, real time only) is
exact per sample and is what ``latency_*`` and ``controller_overrun_pct`` (answers later than a
period, from the controller's view) report for ``--chain nodes``. It
ends at the publication: the command's delivery to the plant, one hop (about half of
``transport_rtt_p50_ms``), is not in it. The relay chain has no controller diagnostics and
reports the plant's view.

How the percentiles are pooled: the nodes publish, about once a second, p50/p99/max over their
last 1000 values (a sliding window, one second at 1 kHz). The bench reports the median over
the run of the windows' p50 and p99, and the worst window's p99 and max; the counts (samples,
answered, latencies above one period) are exact, from the nodes' cumulative counters.

Example
-------
    .venv/bin/python bench/bench_loop.py --rate 1000 --duration 60 --json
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
from _common import ProcCpu, bench_env, emit_event, emit_json, machine_info, start_child  # noqa: E402
from flexlink_ros import diagnostics_keys as keys  # noqa: E402
from flexlink_ros.diagnostics_keys import stat  # noqa: E402

S, E, C = keys.SimNode, keys.EstimatorNode, keys.ControllerNode

CHAINS = ("nodes", "relay", "composed")
EXECUTORS = ("single", "events")


# ------------------------------------------------------------------------------ stand-in relays
def run_relay(args) -> int:
    """A zero-computation stand-in for the estimator or the controller (same topics, same QoS)."""
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from _rclpy_loops import spin
    from flexlink_ros import qos, state_msg
    from flexlink_common import topics

    rclpy.init()
    node = rclpy.create_node(f"relay_{args.role}", namespace=args.namespace)
    if args.role == "estimator":
        names = state_msg.state_names(12)
        zeros = np.zeros(len(names))
        pub = node.create_publisher(state_msg.LinkState, topics.ESTIMATED_STATE, qos.ESTIMATE)

        def on_sample(msg: JointState) -> None:
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            pub.publish(state_msg.encode_state(stamp, zeros, names))

        node.create_subscription(JointState, topics.JOINT_STATES, on_sample, qos.SAMPLES)
    else:
        pub = node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        zero = Float64(data=0.0)
        node.create_subscription(state_msg.LinkState, topics.ESTIMATED_STATE,
                                 lambda _msg: pub.publish(zero), qos.ESTIMATE)
    emit_event("ready")
    spin(node, args.executor, until=lambda: False)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def run_composed_chain(args) -> int:
    """sim_node + estimator_node + mpc_node in this one process on one executor (bring-up's
    ``--composed`` mode), each node with its own command-line arguments."""
    from flexlink_bringup.node_executables import node_class
    from flexlink_ros.node_main import run_composed

    common = ["--ros-args", "-r", f"__ns:={args.namespace}", "-p", f"control_period:={args.period!r}"]
    factories = [
        (node_class("sim_node"), {"cli_args": common + ["-p", "lockstep:=false"]}),
        (node_class("estimator_node"), {"cli_args": common}),
        (node_class("mpc_node"), {"cli_args": common}),
    ]
    return run_composed(factories, args=["bench_loop"], executor=args.executor)


# ------------------------------------------------------------------------------------- harness
class DiagnosticsListener:
    """Harness-side node: publishes the reference and keeps every diagnostics status of the loop
    nodes (:class:`flexlink_ros.diagnostics_tap.DiagnosticsTap`, with history)."""

    NODES = ("sim_node", "estimator_node", "mpc_node")

    def __init__(self, namespace: str, env: dict):
        os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
        import rclpy
        from std_msgs.msg import Float64

        from flexlink_ros import qos, reference_msg
        from flexlink_common import topics
        from flexlink_ros.diagnostics_tap import DiagnosticsTap
        from trajectory_msgs.msg import JointTrajectory

        self._rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node("bench_loop_harness", namespace=namespace)
        self.reference_pub = self.node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY,
                                                         qos.REFERENCE_TRAJECTORY)
        self.reference_pub.publish(reference_msg.constant_message(0.0))
        self.taps = {name: DiagnosticsTap(self.node, name, history=True) for name in self.NODES}
        self._executor = rclpy.executors.SingleThreadedExecutor()
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while self._rclpy.ok():
                self._executor.spin_once(timeout_sec=0.1)
        except Exception:  # noqa: BLE001 - shutdown races end the thread
            pass

    def latest(self, name: str) -> dict | None:
        tap = self.taps.get(name)
        return tap.values if tap is not None and tap.received else None

    def between(self, name: str, t0: float, t1: float) -> list[tuple[float, dict]]:
        tap = self.taps.get(name)
        if tap is None:
            return []
        return [(t, v) for t, _level, _message, v in tap.history if t0 <= t <= t1]

    def close(self) -> None:
        self._rclpy.try_shutdown()
        self._thread.join(timeout=2.0)


def deadline_overrun_pct(first: dict, last: dict) -> float:
    """Overrun share [%] between two sim_node statuses: the periods, out of the nominal periods
    of the window, that went without an answer in time or never ran (the plant's deadline
    account, flexlink_plant.deadline_budget, one entry per nominal period). Both counts come from
    the same counter pair of the same node, so the result is in 0..100 by construction (the
    ratio of counters from different nodes and windows that gave 908 % is gone)."""
    periods = _f(last, S.DEADLINE_PERIODS) - _f(first, S.DEADLINE_PERIODS)
    missed = _f(last, S.DEADLINE_MISSED) - _f(first, S.DEADLINE_MISSED)
    if not periods > 0:
        raise ValueError(f"no periods in the window (deadline.periods {periods})")
    return 100.0 * missed / periods


def _f(values: dict, key: str) -> float:
    try:
        return float(values[key])
    except (KeyError, TypeError, ValueError):
        return float("nan")


def _windows_ms(windows: list, key: str) -> np.ndarray:
    """``key`` [s] of every 1-s diagnostics window but the first (its second precedes the measured
    window; it only serves as the baseline of the counts), in ms."""
    return np.array([_f(v, key) for _, v in windows[1:]]) * 1e3


def start_profilers(children: dict, profile_dir: str | None, seconds: float) -> list:
    """py-spy (sampling, 200 Hz, non-blocking) on every node for ``seconds``; raw stacks files."""
    if not profile_dir:
        return []
    import subprocess

    os.makedirs(profile_dir, exist_ok=True)
    pyspy = os.path.join(os.path.dirname(sys.executable), "py-spy")
    return [subprocess.Popen([pyspy, "record", "--nonblocking", "-r", "200", "-d", str(int(seconds)),
                              "-f", "raw", "-o", os.path.join(profile_dir, f"{name}.txt"),
                              "--pid", str(ch.proc.pid)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for name, ch in children.items()]


def summarize_profile(path: str, top: int = 8) -> dict:
    """Share of samples per innermost Python function (self time) from a py-spy raw file."""
    from collections import Counter

    self_time: Counter = Counter()
    total = 0
    try:
        with open(path) as f:
            for line in f:
                stack, _, count = line.rstrip().rpartition(" ")
                if not stack:
                    continue
                n = int(count)
                total += n
                self_time[stack.split(";")[-1]] += n
    except FileNotFoundError:
        return {}
    return {frame: round(100.0 * n / total, 1) for frame, n in self_time.most_common(top)}


def run_loop(rate: float, duration: float, chain: str = "nodes", executor: str = "events",
             floor_samples: int = 3000, settle_s: float = 3.0, echo: bool = False,
             profile_dir: str | None = None, env_extra: dict | None = None,
             cpus: dict | None = None, extra_children=None, sim_args: tuple = ()) -> dict:
    """Run the closed loop once and return its numbers (see the module docstring).

    ``extra_children(ros_args)`` may return more ``(name, argv)`` processes to run beside the
    loop in its namespace (``bench_visualizer``); ``sim_args`` are appended to sim_node's."""
    if rate <= 0 or rate > 10000:
        raise ValueError(f"rate must be in (0, 10000] Hz, got {rate}")
    if duration <= 0:
        raise ValueError(f"duration must be > 0 s, got {duration}")
    if chain not in CHAINS:
        raise ValueError(f"chain must be one of {CHAINS}, got {chain!r}")
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    period = 1.0 / rate
    out: dict = {"rate_hz": rate, "duration_s": duration, "chain": chain, "executor": executor}

    # 1. The floor, measured now, before the loop starts (running it alongside would load it).
    if floor_samples > 0:
        from bench_transport import measure_rtt

        floor = measure_rtt(executor=executor, msg="jointstate", rate=rate,
                            samples=floor_samples, warmup=min(500, floor_samples // 5),
                            env_extra=env_extra)
        out.update({"transport_rtt_p50_ms": floor["rtt_ms_p50"],
                    "transport_rtt_p99_ms": floor["rtt_ms_p99"],
                    "transport_lost": floor["lost"]})

    # 2. The loop.
    env = bench_env(extra={"FLEXLINK_EXECUTOR": executor, **(env_extra or {})})
    if env_extra:
        out["env"] = dict(env_extra)
    if cpus:
        out["cpus"] = dict(cpus)
    ns = "/bench_" + uuid.uuid4().hex[:8]
    ros_common = ["--ros-args", "-r", f"__ns:={ns}", "-p", f"control_period:={period!r}"]
    bindir = os.path.dirname(sys.executable)
    me = os.path.abspath(__file__)
    if chain == "composed":
        specs = [("composed", [sys.executable, me, "--role", "composed", "--namespace", ns,
                               "--executor", executor, "--period", repr(period)])]
    elif chain == "nodes":
        specs = [("estimator", [os.path.join(bindir, "estimator_node"), *ros_common]),
                 ("mpc", [os.path.join(bindir, "mpc_node"), *ros_common])]
    else:
        specs = [(role, [sys.executable, me, "--role", role, "--namespace", ns,
                         "--executor", executor]) for role in ("estimator", "controller")]
    if extra_children is not None:
        specs += list(extra_children(["--ros-args", "-r", f"__ns:={ns}"]))
    if chain != "composed":
        specs.append(("sim", [os.path.join(bindir, "sim_node"), *ros_common,
                              "-p", "lockstep:=false", "-p", "sensor_noise:=true",
                              *sim_args]))
    unknown = set(cpus or ()) - {name for name, _ in specs}
    if unknown:
        raise ValueError(f"--cpus names {sorted(unknown)}; the {chain} chain's processes are "
                         f"{[name for name, _ in specs]}")
    harness = DiagnosticsListener(ns, env)
    children = {}
    try:
        for name, argv in specs:
            child_env = {**env, "FLEXLINK_CPUS": cpus[name]} if cpus and name in cpus else env
            children[name] = start_child(name, argv, child_env, echo)
        sim_name = "sim_node"
        # Wait for the loop to close: the sim reports commands and its watchdog released.
        deadline = time.monotonic() + 180.0  # start-up takes minutes when the machine is swamped
        while True:
            v = harness.latest(sim_name)
            if v is not None and int(_f(v, S.COMMANDS) or 0) > 0 and v.get(S.WATCHDOG_TRIPPED) == "False":
                break
            for name, ch in children.items():
                if ch.proc.poll() is not None:
                    raise RuntimeError(f"{name} exited with {ch.proc.returncode} during start-up; "
                                       f"log tail: {ch.log[-15:]}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"loop did not close within 180 s; sim diagnostics: {v}; "
                                   + "; ".join(f"{n}: {c.log[-5:]}" for n, c in children.items()))
            time.sleep(0.2)
        time.sleep(settle_s)  # let start-up transients (JIT-free but cache/alloc warm-up) pass
        t0 = time.monotonic()
        cpu0 = {n: c.cpu.mark() for n, c in children.items()}
        profilers = start_profilers(children, profile_dir, min(duration, 10.0))
        time.sleep(duration)
        t1 = time.monotonic()
        cpu1 = {n: c.cpu.mark() for n, c in children.items()}
        time.sleep(1.5)  # the diagnostics covering the end of the window
        windows = harness.between(sim_name, t0, t1 + 1.2)
        mpc_windows = harness.between("mpc_node" if chain != "relay" else "-", t0, t1 + 1.2)
        est_windows = harness.between("estimator_node" if chain != "relay" else "-", t0, t1 + 1.2)
        for prof in profilers:
            prof.wait(timeout=60)
    finally:
        for ch in children.values():
            ch.stop()
        harness.close()
    if profile_dir:
        for name in children:
            out[f"profile_{name}_top"] = summarize_profile(os.path.join(profile_dir, f"{name}.txt"))
    if len(windows) < 2:
        raise RuntimeError(f"too few sim diagnostics in the window ({len(windows)})")
    first, last = windows[0][1], windows[-1][1]
    dt_wall = windows[-1][0] - windows[0][0]
    d_periods = _f(last, S.PERIOD_COUNT) - _f(first, S.PERIOD_COUNT)
    d_unanswered = _f(last, S.UNANSWERED_SAMPLES) - _f(first, S.UNANSWERED_SAMPLES)
    d_lat = _f(last, stat(S.LATENCY, "count")) - _f(first, stat(S.LATENCY, "count"))
    d_lat_over = _f(last, stat(S.LATENCY, "overruns")) - _f(first, stat(S.LATENCY, "overruns"))
    d_per_over = _f(last, S.PERIOD_OVERRUNS) - _f(first, S.PERIOD_OVERRUNS)
    d_sim_t = _f(last, S.SIM_TIME_S) - _f(first, S.SIM_TIME_S)
    # Periods the plant never ran (its schedule restarted after a stall): they overran too, so
    # every overrun figure below is over the nominal periods, run + lost.
    d_lost = _f(last, S.LOST_PERIODS) - _f(first, S.LOST_PERIODS)
    run_share = d_periods / max(d_periods + d_lost, 1.0)
    deadline_pct = deadline_overrun_pct(first, last)
    lat_p50, lat_p99, lat_max, per_p99, per_max = (
        _windows_ms(windows, key) for key in
        (stat(S.LATENCY, "p50"), stat(S.LATENCY, "p99"), stat(S.LATENCY, "max"),
         stat(S.PERIOD, "p99"), stat(S.PERIOD, "max")))
    out.update({
        "loop_rate_hz": d_periods / dt_wall,
        "real_time_factor": d_sim_t / dt_wall,
        # The plant's own view (a Float64 command carries no stamp, so the plant can only time
        # the first command after each sample): a late answer to sample k-1 arriving in period
        # k is taken for k's answer, so these are biased low once answers come late.
        "plant_unanswered_pct": 100.0 * d_unanswered / max(d_periods, 1.0),
        "plant_first_command_latency_p50_ms": float(np.nanmedian(lat_p50)),
        "plant_first_command_latency_p99_ms": float(np.nanmedian(lat_p99)),
        "plant_first_command_latency_max_ms": float(np.nanmax(lat_max)),
        "plant_first_command_latency_over_period_pct": 100.0 * d_lat_over / max(d_lat, 1.0),
        "period_p99_ms": float(np.nanmedian(per_p99)),
        "period_max_ms": float(np.nanmax(per_max)),
        # Periods over 1.5 T (sim_node's missed ticks; until 2026-12-13 it counted every period
        # over T, so jitter of a few us made half of them "overruns").
        "period_missed_tick_pct": 100.0 * d_per_over / max(d_periods, 1.0),
        "lost_periods_pct": 100.0 * (1.0 - run_share),
        "samples": int(d_periods),
        "diagnostic_windows": len(windows) - 1,
    })
    if mpc_windows:
        out["mpc_solve_p50_ms"] = float(np.nanmedian([_f(v, stat(C.SOLVE_TIME, "p50")) for _, v in mpc_windows])) * 1e3
        out["mpc_solve_p99_ms"] = float(np.nanmedian([_f(v, stat(C.SOLVE_TIME, "p99")) for _, v in mpc_windows])) * 1e3
        # The headline numbers: exact per sample, from the controller, which knows the stamp
        # (the plant's clock as it published) of the sample each command answers. They end at
        # the command's publication; its delivery to the plant (one hop, ~transport_rtt/2) is
        # not included. A period overran when its sample got no answer within one period
        # (answered late, or not at all: an estimate skipped as stale), or when the plant
        # never ran it (run_share).
        # The controller's counters span its own diagnostics windows, not the plant's: its
        # answers per second are compared with the plant's samples per second.
        m_first, m_last = mpc_windows[0][1], mpc_windows[-1][1]
        d_ans = _f(m_last, C.ANSWER_LATENCY_COUNT) - _f(m_first, C.ANSWER_LATENCY_COUNT)
        d_ans_over = _f(m_last, stat(C.ANSWER_LATENCY, "overruns")) - _f(m_first, stat(C.ANSWER_LATENCY, "overruns"))
        d_stale = _f(m_last, C.STALE_ESTIMATES) - _f(m_first, C.STALE_ESTIMATES)
        answered = (d_ans / max(mpc_windows[-1][0] - mpc_windows[0][0], 1e-9)) / out["loop_rate_hz"]
        answered = min(answered, 1.0)    # the two window spans differ by a fraction of a sample
        on_time = answered * (1.0 - d_ans_over / max(d_ans, 1.0))
        ans = lambda key: _windows_ms(mpc_windows, key)
        out.update({
            "latency_source": "controller: sample stamp -> answering command published",
            "overrun_pct": deadline_pct,
            "controller_overrun_pct": 100.0 * (1.0 - on_time * run_share),
            "answered_pct": 100.0 * answered,
            "answered_late_pct": 100.0 * d_ans_over / max(d_ans, 1.0),
            # Estimates older than stale_after_periods on arrival (observed, never answered),
            # out of every estimate the controller took (answered + stale): 0..100 % (it was
            # per answered estimate, and went to 5349 % once nearly none were answered).
            "stale_pct": 100.0 * d_stale / max(d_ans + d_stale, 1.0),
            "latency_p50_ms": float(np.nanmedian(ans(stat(C.ANSWER_LATENCY, "p50")))),
            "latency_p99_ms": float(np.nanmedian(ans(stat(C.ANSWER_LATENCY, "p99")))),
            "latency_p99_worst_window_ms": float(np.nanmax(ans(stat(C.ANSWER_LATENCY, "p99")))),
            "latency_max_ms": float(np.nanmax(ans(stat(C.ANSWER_LATENCY, "max")))),
            # Where the latency goes (medians of the 1-s windows' p50 / p99): the sample's stamp
            # -> the estimator's callback (plant publish + one hop), -> the controller's
            # callback (+ estimator + one hop); the rest of latency_* is the controller.
            "controller_receive_p50_ms": float(np.nanmedian(ans(stat(C.RECEIVE_LATENCY, "p50")))),
            "controller_receive_p99_ms": float(np.nanmedian(ans(stat(C.RECEIVE_LATENCY, "p99")))),
        })
        if est_windows:
            est = lambda key: _windows_ms(est_windows, key)
            out["estimator_receive_p50_ms"] = float(np.nanmedian(est(stat(E.RECEIVE_LATENCY, "p50"))))
            out["estimator_receive_p99_ms"] = float(np.nanmedian(est(stat(E.RECEIVE_LATENCY, "p99"))))
    else:  # relay chain: no controller diagnostics, only the plant's (biased) view
        out.update({
            "latency_source": "plant: first command after the sample (biased low when late)",
            "overrun_pct": deadline_pct,
            "latency_p50_ms": out["plant_first_command_latency_p50_ms"],
            "latency_p99_ms": out["plant_first_command_latency_p99_ms"],
            "latency_max_ms": out["plant_first_command_latency_max_ms"],
        })
    # How each node ran (from its diagnostics): scheduling, and the garbage collector's cost.
    for short, windows_of in (("sim", windows), ("estimator", est_windows), ("mpc", mpc_windows)):
        if windows_of:
            last_status = windows_of[-1][1]
            out[f"sched_{short}"] = (f"{last_status.get(keys.Common.SCHED_POLICY)} "
                                     f"{last_status.get(keys.Common.SCHED_PRIORITY)} cpus "
                                     f"{last_status.get(keys.Common.CPUS)} dma_latency "
                                     f"{last_status.get(keys.Common.CPU_DMA_LATENCY_REQUEST_US)}")
            out[f"gc_pause_max_{short}_ms"] = _f(last_status, keys.Common.GC_PAUSE_MAX_MS)
    if out.get("transport_rtt_p50_ms"):
        out["latency_p50_over_rtt"] = out["latency_p50_ms"] / out["transport_rtt_p50_ms"]
    for name in children:
        c = ProcCpu.between(cpu0[name], cpu1[name])
        out[f"cpu_{name}_pct"] = c["cpu_pct"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--role", default="harness",
                    choices=("harness", "estimator", "controller", "composed"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--namespace", default="/bench", help=argparse.SUPPRESS)
    ap.add_argument("--period", type=float, default=1e-3, help=argparse.SUPPRESS)
    ap.add_argument("--rate", type=float, default=1000.0, help="loop rate [Hz] (default 1000)")
    ap.add_argument("--duration", type=float, default=60.0, help="measured time [s] (default 60)")
    ap.add_argument("--chain", default="nodes", choices=CHAINS,
                    help="nodes: the real sim/estimator/mpc nodes as 3 processes; relay: "
                         "zero-computation stand-ins for estimator and MPC; composed: the 3 real "
                         "nodes in one process on one executor")
    ap.add_argument("--executor", default="events", choices=EXECUTORS,
                    help="executor of every process (FLEXLINK_EXECUTOR for the nodes)")
    ap.add_argument("--floor-samples", type=int, default=3000,
                    help="ping-pong round trips for the transport floor (0: skip)")
    ap.add_argument("--profile", metavar="DIR",
                    help="also profile every node with py-spy (10 s of the window) into DIR")
    ap.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                    help="extra environment for every process, e.g. "
                         "RMW_FASTRTPS_PUBLICATION_MODE=ASYNCHRONOUS (repeatable)")
    ap.add_argument("--cpus", action="append", default=[], metavar="PROCESS=CPULIST",
                    help="pin one process (sim, estimator, mpc, controller or composed) to CPUs, "
                         "e.g. sim=0 (FLEXLINK_CPUS; repeatable)")
    ap.add_argument("--json", action="store_true", help="print one JSON line")
    ap.add_argument("--echo", action="store_true", help="show the nodes' log output")
    args = ap.parse_args(argv)
    if args.role == "composed":
        return run_composed_chain(args)
    if args.role != "harness":
        return run_relay(args)
    cpus = dict(kv.split("=", 1) for kv in args.cpus)
    info = machine_info()
    res = run_loop(args.rate, args.duration, args.chain, args.executor, args.floor_samples,
                   echo=args.echo, profile_dir=args.profile,
                   env_extra=dict(kv.split("=", 1) for kv in args.env) or None, cpus=cpus or None)
    res["loadavg_1min_at_start"] = info["loadavg_1min"]
    if args.json:
        emit_json(res)
    else:
        print(f"# bench_loop {info}")
        for k, v in res.items():
            print(f"{k:32} {v:.4g}" if isinstance(v, float) else f"{k:32} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
