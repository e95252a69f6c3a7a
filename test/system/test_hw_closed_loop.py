"""The hardware path end to end: ``flexlink-bringup --plant hw --driver udp --emulate`` (UDP
emulator + hw_bridge_node + estimator + MPC + scenario + recorder, real processes, UDP on
127.0.0.1) completes a shortened Test 1 and its metrics (from the bag, via flexlink-report) are
close to the simulator's offline run of the same scenario. It runs twice: over the Python
emulator, and over the C reference device's host build (``--device c``, docs/firmware.md).

Scenario: Test 1's angles and MPC preset (+15 deg at encoder count 667, then -10 deg) on a shorter
time base: step at 0.5 s, 3.5 s in all (the paper's is 10 s; at 500 Hz the MPC settles within
0.94 s of the step, so this is a complete step response).

Rate: 500 Hz (``--rate 500``), and the offline run it is compared with uses the same 2 ms period.
At 1 kHz the six processes of this path need more than the two cores of the CI machine (measured
with top: recorder 27 %, estimator 53 %, MPC 47 %, bridge 33 %, emulator 20 %, scenario 20 %),
the controller falls behind and the comparison would measure the machine; at 500 Hz the loop
keeps up when the machine is quiet (see the skip below). The same MPC weights at 2 ms give a slower step (rise 0.51 s
instead of 0.29 s at 1 ms): that is the tuning's, and the offline reference has it too.

Unlike the lock-step tests this loop runs in real time, six Python processes on two cores, so it
is *not* expected to give the offline numbers exactly:
- the bridge writes the command answering sample k when it arrives, and the emulator applies it
  in the next period, like the simulator's one-sample delay; a late command (a loaded machine)
  adds a sample of delay, and a missed period repeats the previous torque;
- the scenario's step happens on the wall clock, not on a sample;
- the emulator's clock and the bridge's are different clocks.
Tolerances (see ``test_metrics_close_to_the_offline_run``) are what a few such one-sample
events can change and nothing like what an unstable or badly delayed loop does (measured
while writing this: a starved loop overshoots > 30 % and ends tens of degrees off).

The loop (emulator, bridge, estimator, MPC) runs with the real-time set-up (``--rt-priority``),
as a real-time loop is run. Whether it kept up is decided from the nodes' own diagnostics in the
bag, from the three signs of a stalled process: a watchdog trip of the bridge, samples the bridge
dropped as backlog once it publishes (it publishes only the newest after a stall), and estimates
that reached the MPC more than 3 periods late. Measured on a quiet machine (2026-12-13, five
runs): 0 trips, 10-19 backlog drops in all (while the loop connects, before it publishes: not
counted now), 0-14 late estimates of ~1750 samples; in runs with a stall of some
process: 130-486 drops or late estimates, or watchdog trips. So a run counts as disturbed at any
trip or above 1 % drops or late estimates.

Why a run is disturbed: the loop runs at SCHED_FIFO, so no normal-priority process (CPU hogs,
the other xdist worker) can hold it off; under xdist no other real-time test of this session runs
beside it (conftest.py). What can: a real-time task of another session at the loop's priority or
above (``RealtimeWatch`` names those it sees, once a second), and the VM's host, which takes a
CPU away for up to ~8 ms about 1.5 times a second when both virtual CPUs are busy
(docs/performance.md; the guest's "steal" time in /proc/stat counts it, and each run's account
gives it). Seen once at load ~3 with neither named (2026-12-24): 56/1999 and 161/2000 backlog
drops beside the other xdist worker. So a disturbed run is run again, up to ``MAX_ATTEMPTS``
times, and the metrics are compared on the first undisturbed run; if none is, the comparison is
skipped with every run's account (drops, trips, late estimates, steal time, foreign real-time
tasks), because it would measure the machine, not the code. The safety and plumbing
checks of the first test hold on every run.
"""
from __future__ import annotations

import json
import math
import re
import textwrap
from pathlib import Path

import pytest

from support.ros_process import REALTIME_LOOP_ENV, NodeProcess, bag_diagnostics
from test_hw_support import RealtimeWatch

# pytest.mark.realtime: SCHED_FIFO loops (docs/testing.md rule 5), never beside another real-time
# test under xdist (test/conftest.py)
pytestmark = [pytest.mark.ros, pytest.mark.timeout(300), pytest.mark.realtime]

RUN_TIMEOUT_S = 180.0       # bounds a hang; the run itself takes ~15 s of wall time
MAX_ATTEMPTS = 3            # bring-ups until one runs undisturbed (see the module docstring)
DISTURBED_FRACTION = 0.01   # backlog drops or late estimates above this share of the samples
RATE_HZ = 500.0
RT_PRIORITY = REALTIME_LOOP_ENV["FLEXLINK_RT_PRIORITY"]
DURATION_S = 3.5
STEP_TIME_S = 0.5
TORQUE_LIMIT_NM = 10.0
ENCODER_COUNT_RAD = 2 * math.pi / 16000
Q0_RAD = 667 * ENCODER_COUNT_RAD
Q0_DEG, Q1_DEG = math.degrees(Q0_RAD), -10.0


def _last_status(bag_dir, node_suffix):
    """Key/values of the node's last diagnostics status in the bag ({} if none)."""
    statuses = bag_diagnostics(bag_dir, node_suffix)
    return {kv.key: kv.value for kv in statuses[-1].values} if statuses else {}


def _steal_s() -> float:
    """CPU time the VM's host has taken from this guest, all CPUs [s] (/proc/stat, field 8 of
    the "cpu" line, in USER_HZ ticks)."""
    import os
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0


def _bringup(folder: Path, scenario_file: Path, device: str) -> dict:
    # The loop (emulator, bridge, estimator, MPC) with the real-time set-up, as a real-time
    # loop is run (docs/testing.md, rule 5): at normal priority beside two busy processes the
    # bridge sampled every 4 ms instead of 2 and the estimator rightly refused to run.
    steal_before = _steal_s()
    with RealtimeWatch(int(RT_PRIORITY)) as watch, NodeProcess(
            ["flexlink-bringup", "--plant", "hw", "--driver", "udp", "--emulate",
             "--device", device, "--rt-priority", RT_PRIORITY, "--rate", str(RATE_HZ), "--scenario", str(scenario_file), "--record", str(folder / "runs"),
             "--timeout", str(RUN_TIMEOUT_S - 30)]) as bringup:
        rc = bringup.wait(RUN_TIMEOUT_S)
    out = bringup.output
    bag = re.search(r"\[bringup\] bag: (\S+)", out)
    report = re.search(r"\[bringup\] report: (\S+)", out)
    # A loop that did not keep up beyond the deadline budget ends as an invalid run (exit 1,
    # the plant stopped at zero torque): a disturbed run, told apart from a failure.
    invalid = re.search(r"\[bringup\] run INVALID \(not a valid run\): (.*)", out)
    return {"rc": rc, "output": out, "scenario_file": scenario_file,
            "foreign_realtime": sorted(watch.seen), "steal_s": _steal_s() - steal_before,
            "bag": bag.group(1) if bag else None, "report": report.group(1) if report else None,
            "invalid": invalid.group(1) if invalid else None}


def _loop_health(run: dict) -> tuple[bool, str]:
    """(disturbed, a one-line account) from the bridge's and the MPC's diagnostics.

    The bridge's drops count from its last status before it published a sample: drops while
    it measures the strain bias and waits for its subscribers (start-up, discovery: 90-280 of
    them beside two busy processes, 2026-12-19) happen before the scenario's clock starts and
    say nothing about the run.
    """
    statuses = [{kv.key: kv.value for kv in s.values}
                for s in bag_diagnostics(run["bag"], "hw_bridge_node")]
    bridge = statuses[-1]
    start = next((s for s in reversed(statuses) if s["samples_published"] == "0"),
                 {"driver.samples": "0", "driver.skipped_backlog": "0"})
    mpc = _last_status(run["bag"], "mpc_node")
    trips = int(bridge["safety.watchdog_trips"])
    stale = int(mpc.get("stale_estimates", "0"))
    samples = int(bridge["driver.samples"]) - int(start["driver.samples"])
    skipped = int(bridge["driver.skipped_backlog"]) - int(start["driver.skipped_backlog"])
    text = (f"watchdog trips {trips}, samples dropped as backlog {skipped}/{samples} (since "
            f"the start-up's {start['driver.skipped_backlog']}), "
            f"estimates the MPC got too late to answer {stale}, torque resyncs "
            f"{mpc.get('torque_resyncs', '0')}, bridge period p99 "
            f"{float(bridge['period.p99']) * 1e3:.2f} ms, MPC solve p99 "
            f"{float(mpc.get('solve_time.p99', 'nan')) * 1e3:.2f} ms")
    limit = DISTURBED_FRACTION * samples
    # No bridge status from after the start in the bag (seen at load ~25: "0/0"): nothing
    # says the loop kept up, so it is not taken as undisturbed (that run ended 1.8 deg off).
    return samples == 0 or trips > 0 or skipped > limit or stale > limit, text


@pytest.fixture(scope="module", params=["python", "c"])
def hw_runs(request, tmp_path_factory):
    """The bring-up, run until one run is undisturbed (at most MAX_ATTEMPTS); every run. Once
    over the Python emulator, once over the C reference device (``--device c``, built here with
    ``make firmware``: the same metrics are asked of both)."""
    if request.param == "c":
        import shutil
        import subprocess
        from flexlink_hw import udp_protocol
        if shutil.which("gcc") is None:
            pytest.skip("gcc is not installed: the C reference device cannot be built")
        if udp_protocol.VERSION < 3:
            pytest.skip("the C reference device speaks protocol v3; this bridge speaks "
                        f"v{udp_protocol.VERSION} (the proto branch brings v3)")
        subprocess.run(["make", "firmware"], cwd=Path(__file__).resolve().parents[2], check=True,
                       capture_output=True, timeout=300)
    folder = tmp_path_factory.mktemp(f"hw_closed_loop_{request.param}")
    scenario_file = folder / "short_test1.yaml"
    scenario_file.write_text(textwrap.dedent(f"""\
        duration_s: {DURATION_S}
        mpc_preset: mpc_test1
        steps:
          - {{t: 0.0, q_ref_deg: {Q0_DEG!r}}}
          - {{t: {STEP_TIME_S}, q_ref_deg: {Q1_DEG}}}
        """))
    runs = []
    for attempt in range(MAX_ATTEMPTS):
        run = _bringup(folder / f"attempt{attempt}", scenario_file, request.param)
        runs.append(run)
        if run["invalid"] and run["report"] is not None:
            run["disturbed"], run["health"] = True, f"invalid run: {run['invalid']}"
        elif run["rc"] != 0 or run["report"] is None:
            break                        # a failure, not a disturbance: the first test shows it
        else:
            run["disturbed"], run["health"] = _loop_health(run)
        run["health"] += (f"; CPU time the VM's host took (steal) {run['steal_s']:.2f} s; "
                          f"real-time tasks of other sessions at priority >= {RT_PRIORITY}: "
                          f"{run['foreign_realtime'] or 'none'}")
        print(f"\nattempt {attempt + 1}: {run['health']}")
        if not run["disturbed"]:
            break
    return runs


def test_bringup_runs_the_hardware_path_and_stays_safe(hw_runs):
    for hw_run in hw_runs:               # every bring-up, disturbed or not
        _check_plumbing_and_safety(hw_run)


def _check_plumbing_and_safety(hw_run: dict) -> None:
    out = hw_run["output"]
    assert hw_run["rc"] == 0 or (hw_run["rc"] == 1 and hw_run["invalid"]), out[-4000:]
    # The emulator picked a free loopback port and the bridge was pointed at exactly it, from the
    # scenario's start angle on both sides (the encoder is incremental). The port is the one of
    # the emulator's ready file, as the supervisor reports it on reading it.
    port = re.search(r"\[bringup\] udp_emulator ready \(pid \d+\): host=127\.0\.0\.1, port=(\d+)",
                     out)
    assert port, out[-4000:]
    bridge_cmd = re.search(r"started hw_bridge_node \(pid \d+\): (.*)", out).group(1)
    emulator_cmd = re.search(r"started udp_emulator \(pid \d+\): (.*)", out).group(1)
    assert f"udp.device_port:={port.group(1)}" in bridge_cmd
    start = re.search(r"--initial-position (\S+)", emulator_cmd).group(1)
    assert f"initial_angle:={start}" in bridge_cmd and float(start) == pytest.approx(Q0_RAD)
    # Real time: the scenario's clock starts with the plant's first sample, i.e. after the
    # bridge has measured the strain bias (it publishes nothing before).
    assert out.index("strain bias") < out.index("first plant sample: scenario clock started")
    if not hw_run["invalid"]:            # an invalid run may have stopped before the step
        assert out.index("first plant sample") < out.index("reference -0.17453 rad")
    assert hw_run["report"], out[-4000:]
    metrics = json.loads((Path(hw_run["report"]) / "metrics.json").read_text())
    counts = metrics["bag"]["message_counts"]
    # How many of the 1750 periods (3.5 s at 500 Hz) made it depends on the machine's load (the bridge drops
    # backlogged samples rather than publish stale ones), so only "the loop ran" is asserted.
    assert counts["/joint_states"] > 0 and counts["/estimated_state"] > 0, counts
    assert counts["/torque_command"] > 0 and counts["/reference_trajectory"] == 2, counts
    # The torque the bridge reports as applied never exceeds the limit, whatever the loop did.
    assert metrics["peak_torque_nm"] <= TORQUE_LIMIT_NM + 1e-9
    assert metrics["torque_limit_exceeded"] is False
    bridge = _last_status(hw_run["bag"], "hw_bridge_node")
    assert bridge["driver.malformed"] == "0" and bridge["driver.foreign"] == "0", bridge
    print("\nbridge diagnostics:", {k: v for k, v in bridge.items()
                                    if k.startswith(("period.", "compute.", "safety.", "driver."))})


def test_metrics_close_to_the_offline_run(hw_runs):
    from flexlink_sim import RigConfig
    from flexlink_sim.experiment import run_closed_loop
    from flexlink_control.scenarios import load_scenario

    hw_run = hw_runs[-1]
    if (hw_run["rc"] != 0 and not hw_run["invalid"]) or hw_run["report"] is None:
        pytest.fail(f"bring-up exit code {hw_run['rc']}: " + hw_run["output"][-3000:])
    accounts = "; ".join(f"run {i + 1}: {r['health']}" for i, r in enumerate(hw_runs))
    if hw_run["disturbed"]:
        pytest.skip(f"the real-time loop was disturbed in all {len(hw_runs)} runs ({accounts}): "
                    f"the metrics would measure the machine, not the code")
    print("\nloop health:", hw_run["health"])
    mpc = _last_status(hw_run["bag"], "mpc_node")
    print("MPC statuses:", {k: v for k, v in mpc.items() if k.startswith(("status.", "qp_status."))})
    metrics = json.loads((Path(hw_run["report"]) / "metrics.json").read_text())
    offline = run_closed_loop(load_scenario(hw_run["scenario_file"]), "mpc",
                              rig_config=RigConfig(dt=1.0 / RATE_HZ)).metrics
    print("hardware path:", {k: metrics[k] for k in offline if k in metrics and k != "bag"})
    print("offline:      ", offline)
    # Rise time: a few one-sample delays and the wall-clock step time shift it by a few 2 ms
    # samples; 30 ms (15 samples) is 6 % of the 0.51 s rise, where a starved loop is off by far
    # more (measured: a loop that fell behind rose in 1.7 s or went unstable).
    assert metrics["rise_time_s"] == pytest.approx(offline["rise_time_s"], abs=0.03)
    # Overshoot: offline ~0 % at 500 Hz (4.5 % at 1 kHz); an extra sample of delay adds a
    # fraction of a percent; 3 points is generous but far below a destabilised loop (> 30 %).
    assert metrics["overshoot_pct"] == pytest.approx(offline["overshoot_pct"], abs=3.0)
    # Settling into the 2 % band: the same few samples of timing, plus the encoder's
    # quantisation near the band edge; 0.1 s is 11 % of the offline 0.94 s.
    assert metrics["settling_time_s"] == pytest.approx(offline["settling_time_s"], abs=0.1)
    # No steady-state error in either: within 4 encoder counts (0.09 deg) of the offline value.
    assert abs(metrics["steady_state_error_deg"] - offline["steady_state_error_deg"]) \
        <= 4 * math.degrees(ENCODER_COUNT_RAD)
    assert metrics["torque_limit_exceeded"] is False
    # QP failures: 0 offline, and 0 in most real-time runs; but in 2 of ~10 undisturbed runs
    # OSQP hit its 1000-iteration budget 2-3 times in the saturated steps right after the
    # set-point jump (where it needs 400-640 iterations even offline, ~1 ms each at this rate),
    # and the previous-plan policy took those steps, with the response matching as asserted
    # above. Up to 0.5 % of the steps (~9 of 1750) is that; a controller that fails routinely
    # is far beyond it.
    steps = sum(int(v) for k, v in mpc.items() if k.startswith("status."))
    assert metrics["qp_failures"] <= 0.005 * steps, (metrics["qp_failures"], steps)


def test_without_emulate_only_the_configured_device_is_used(capsys):
    """No stand-in is ever started silently: the plan has no emulator, and the bridge keeps its
    configured device address (no port or host is injected)."""
    from flexlink_bringup.bringup import main
    assert main(["--plant", "hw", "--driver", "udp", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "udp_emulator" not in out
    bridge = next(line for line in out.splitlines() if "hw_bridge_node" in line)
    assert "udp.device_port" not in bridge and "udp.device_host" not in bridge
    assert "driver:=udp" in bridge and "initial_angle:=" in bridge


@pytest.mark.parametrize("argv, message", [
    (["--driver", "nidaqmx"], "pip install nidaqmx"),
    (["--driver", "nidaqmx", "--emulate"], "cannot stand in for --driver nidaqmx"),
    (["--lockstep"], "runs in real time"),
    (["--driver", "udp", "--emulate", "--composed"], "--emulate with --composed"),
    (["--driver", "udp", "--device", "c"], "it needs --emulate"),
])
def test_impossible_hardware_options_fail_before_starting_anything(argv, message, capsys,
                                                                   monkeypatch):
    import sys as _sys
    from flexlink_bringup.bringup import main
    # As on a machine without NI's package (it is not installed here either; this makes sure).
    monkeypatch.setitem(_sys.modules, "nidaqmx", None)
    assert main(["--plant", "hw", *argv]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and "started" not in captured.out
