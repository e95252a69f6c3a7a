"""A plant sampling at another period than the estimator and controller were built for is
refused, not run: the issue's misconfiguration (a params file setting only the simulator's
``control_period`` to 2 ms) ends with a non-zero exit of the bring-up and an ERROR that says
why, instead of an exit 0 with a loop that overshoots and never settles."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from ros_process import (START_TIMEOUT_S, NodeProcess, RosProbe, executable, header_stamp,
                         throttled)

pytestmark = pytest.mark.ros

SCENARIO = "steps:\n  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.1, q_ref_deg: 3.0}\nduration_s: 0.6\n"


@pytest.mark.timeout(300)
def test_bringup_refuses_a_plant_at_another_period(tmp_path):
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SCENARIO)
    params = tmp_path / "sim_2ms.yaml"
    params.write_text("sim_node:\n  ros__parameters:\n    control_period: 0.002\n")
    with NodeProcess(["flexlink-bringup", "--controller", "lq", "--lockstep",
                      "--scenario", str(scenario), "--params", str(params),
                      "--no-report", "--timeout", "240"]) as run:
        code = run.wait(240)
    assert code != 0, run.output[-3000:]
    # In lock-step the stamps are exact: the estimator judges the first interval.
    assert "the plant samples every 2 ms" in run.output, run.output[-3000:]
    assert "control_period is 1 ms" in run.output


# ------------------------------------------------------------- a starved loop is not refused
STARVED_CPU = (os.cpu_count() or 1) - 1
BUSY = f"import os\nos.sched_setaffinity(0, {{{STARVED_CPU}}})\nwhile True: pass"


@pytest.mark.timeout(300)
def test_a_cpu_starved_loop_with_equal_periods_is_not_refused():
    """Every period 1 ms; the real-time simulator starved of CPU: pinned to one CPU at nice 10
    beside two CPU-bound processes pinned there too. Its host-clock stamps then come in bursts
    and gaps (measured: 9-41 % of the intervals one period long, the rest 0.2 ms catch-ups and
    4-7 ms waits; at load ~10 in a bring-up the median was 1.8 ms and the estimator exited 2).
    The estimator and the LQ controller judge three windows of it and refuse nothing: overload
    is not a period. Judged on what happened: the plant's stamps as the test received them show
    the starvation; the nodes' own counters show how many samples passed their check."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_control.sample_period_check import REALTIME_PERIOD_WINDOW
    from flexlink_ros import diagnostics_keys as keys
    from flexlink_ros import qos
    from flexlink_common import topics
    from flexlink_plant.loop_statistics import ERROR
    from flexlink_ros.diagnostics_tap import DiagnosticsTap

    fast_status = ["-p", "diagnostic_updater.period:=0.1"]
    busy = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2)]
    sim = NodeProcess(["nice", "-n", "10", executable("sim_node"), "--ros-args",
                       "-p", "watchdog_timeout:=1.0", *fast_status,
                       # the probe too has matched before the first sample: it sees them all
                       "-p", "start_min_subscribers:=2"],
                      env={"FLEXLINK_CPUS": str(STARVED_CPU)})
    loop = {name: NodeProcess([name, "--ros-args", *fast_status])
            for name in ("estimator_node", "lq_node")}
    judged = 3 * REALTIME_PERIOD_WINDOW
    stamps = []
    try:
        with RosProbe("starved_probe") as probe:
            # A history that holds the whole run (docs/testing.md rule 3).
            probe.node.create_subscription(
                JointState, topics.JOINT_STATES, lambda m: stamps.append(header_stamp(m)),
                QoSProfile(depth=100_000, history=HistoryPolicy.KEEP_LAST,
                           reliability=ReliabilityPolicy.RELIABLE))
            reference = probe.node.create_publisher(Float64, topics.REFERENCE, qos.REFERENCE)
            taps = {name: DiagnosticsTap(probe.node, name) for name in loop}
            counter = {"estimator_node": keys.EstimatorNode.RECEIVE_LATENCY_COUNT,
                       "lq_node": keys.LqNode.RECEIVE_LATENCY_COUNT}

            def passed(name):   # samples / estimates that passed the period check, so far
                return taps[name].count(counter[name]) if counter[name] in taps[name] else 0

            def all_judged():
                reference.publish(Float64(data=0.0))          # volatile: sent until it counts
                return (all(passed(n) >= judged for n in loop) and len(stamps) > judged) or any(
                    p.proc.poll() is not None for p in loop.values())

            assert probe.spin_until(throttled(all_judged), START_TIMEOUT_S * 2), \
                {n: p.output[-2000:] for n, p in loop.items()}
            exits = {n: p.proc.poll() for n, p in loop.items()}
            levels = {n: taps[n].level for n in loop}
            periods = {n: (taps[n].get(keys.EstimatorNode.PLANT_PERIOD_S),
                           taps[n].get(keys.EstimatorNode.PLANT_PERIOD_OVERLOADED_WINDOWS))
                       for n in loop}
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
        for proc in (sim, *loop.values()):
            proc.stop()
    assert exits == {n: None for n in loop}, {n: p.output[-2000:] for n, p in loop.items()}
    assert all(level != ERROR for level in levels.values()), levels
    # The loop was starved: most intervals were not one period (a loop that kept up has
    # 79-97 % of them within 25 % of 1 ms, docs in flexlink_control/sample_period_check.py).
    intervals = [b - a for a, b in zip(stamps, stamps[1:])][:judged]
    one_period = sum(abs(d - 1e-3) <= 0.25e-3 for d in intervals) / len(intervals)
    assert len(intervals) == judged and one_period < 0.5, (len(intervals), one_period)
    # Each node either confirmed 1 ms (a window whose median was one period) or counted the
    # windows that showed overload; none took the plant for another period.
    for name, (period, overloaded) in periods.items():
        assert period == "unknown" or abs(float(period) - 1e-3) <= 0.25e-3, (name, period)
        assert period != "unknown" or int(overloaded) >= 1, (name, overloaded)
    print(f"starved plant: {one_period:.0%} of {judged} intervals one period long; "
          f"the nodes' verdicts (plant_period_s, overloaded windows): {periods}")
