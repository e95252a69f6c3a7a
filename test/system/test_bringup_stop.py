"""Runs that start, stop and fail the way people expect: ``flexlink-bringup`` as a real process
with real node children (issue 27, "Must show").

- SIGINT in the middle of a three-experiment sequence stops it there: no further experiment,
  exit 130, each run folder / bag marked.
- SIGKILL of the bring-up leaves no child: each stops by itself (PR_SET_PDEATHSIG and the
  parent pipe, flexlink_ros.node_main) within ORPHAN_EXIT_BOUND_S, the plant's last torque to
  the device being zero.
- A node configuration error fails the bring-up within 10 s, naming the node with its own
  message, and leaves no report.
- A real-time run whose controller is stopped (SIGSTOP) beyond the deadline budget fails (exit 1)
  and its status, bag and report say the run is invalid, and why.

Lock-step where the test is about behaviour (the experiment sequence, the configuration error);
real time only where time is the point (the orphan test, the starved run), with the real-time
set-up (``--rt-priority``, docs/testing.md rule 5). Every wait is on a condition (an output line,
a file's content, /proc); the timeouts only bound a hang.
"""
from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import pytest
import yaml

from support.ros_process import REALTIME_LOOP_ENV, NodeProcess, bag_diagnostics

pytestmark = [pytest.mark.ros, pytest.mark.timeout(400)]

RUN_TIMEOUT_S = 300.0   # bounds a hang; lock-step runs here take 20-60 s on a loaded machine
RT_PRIORITY = REALTIME_LOOP_ENV["FLEXLINK_RT_PRIORITY"]


def _scenario(folder: Path, duration_s: float) -> Path:
    path = folder / "scenario.yaml"
    path.write_text("steps:\n  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.1, q_ref_deg: 3.0}\n"
                    f"duration_s: {duration_s}\n")
    return path


def _started_pids(output: str) -> dict:
    return {name: int(pid) for name, pid in re.findall(r"\[bringup\] started (\w+) \(pid (\d+)\)",
                                                       output)}


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie waiting to be reaped."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _nth_line(run: NodeProcess, text: str, n: int, timeout: float) -> bool:
    """True once the ``n``-th output line containing ``text`` was printed."""
    seen = [0]

    def count(line):
        seen[0] += text in line
        return seen[0] >= n
    return run.wait_for_line(count, timeout) is not None


def _bag_custom(bag: Path) -> dict:
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return info.get("custom_data") or {}


# ------------------------------------------------------------------ stopping a sequence
def test_sigint_mid_sequence_starts_no_further_experiment_and_exits_130(tmp_path):
    """Three lock-step experiments; SIGINT once the second one's plant publishes. The second
    stops (plant first), the third never starts, the command exits 130; the first run is marked
    finished, the second interrupted, in its bag's metadata, and the sequence's status says one
    experiment was not run."""
    experiments = tmp_path / "three.yaml"
    experiments.write_text("experiments:\n"
                           "  - {kind: decay, q_op_deg: 0.0, duration_s: 0.5}\n"
                           "  - {kind: chirp, q_op_deg: 0.0, duration_s: 60.0}\n"
                           "  - {kind: prbs, q_op_deg: 0.0, duration_s: 0.5}\n")
    with NodeProcess(["flexlink-bringup", "--experiment", str(experiments), "--lockstep",
                      "--record", str(tmp_path / "runs"), "--timeout", "240"]) as run:
        assert run.wait_for_output("[bringup] experiment 2/3", RUN_TIMEOUT_S), run.output[-4000:]
        # The second experiment's plant is running (its first sample is the second such line).
        assert _nth_line(run, "publishing the first sample", 2, RUN_TIMEOUT_S), run.output[-4000:]
        assert run.poll() is None, run.output[-4000:]
        run.send_signal(signal.SIGINT)
        code = run.wait(RUN_TIMEOUT_S)
    out = run.output
    assert code == 130, out[-4000:]
    assert "experiment 3/3" not in out
    assert out.count("[bringup] started sim_node") == 2, out[-4000:]
    # In the second run the plant was stopped first (it zeroes its torque), then the excitation.
    second = out[out.index("[bringup] experiment 2/3"):]
    assert "[bringup] stopped (interrupted)" in second
    assert second.index("[sim_node]") < second.index("stopped (interrupted)")
    base = next((tmp_path / "runs").iterdir())
    bags = sorted(p for p in base.iterdir() if p.is_dir())
    assert [b.name for b in bags] == ["00-decay", "01-chirp"]
    assert _bag_custom(bags[0])["flexlink.state"] == "finished"
    assert _bag_custom(bags[1])["flexlink.state"] == "interrupted"
    assert "SIGINT" in _bag_custom(bags[1])["flexlink.reason"]
    status = json.loads((base / "status.json").read_text())
    assert (status["state"], status["valid"], status["exit_status"]) == ("interrupted", False, 130)
    assert status["system"]["experiments_not_run"] == "1"


def test_sigint_of_a_composed_run_exits_130_and_marks_it_interrupted(tmp_path):
    """``--composed`` (every node on one executor in the bring-up's own process), lock-step: a
    SIGINT once the scenario's step (at 0.1 s of sim time: 100 samples recorded) is out stops
    the run in order and the command exits 130 (it exited 0, "finished": the composed
    executor's own signal handler took the signal and returned the orderly-stop code 0). The
    run folder, the bag's metadata and the report say interrupted, by SIGINT."""
    with NodeProcess(["flexlink-bringup", "--composed", "--controller", "lq", "--lockstep",
                      "--scenario", str(_scenario(tmp_path, 120.0)),
                      "--record", str(tmp_path / "runs"), "--timeout", "240"]) as run:
        assert run.wait_for_output("t = 0.100 s: reference", RUN_TIMEOUT_S), run.output[-4000:]
        assert run.poll() is None, run.output[-4000:]
        run.send_signal(signal.SIGINT)
        code = run.wait(RUN_TIMEOUT_S)
    out = run.output
    assert code == 130, out[-4000:]
    assert "[bringup] run INTERRUPTED (not a valid run): interrupted by SIGINT" in out, out[-4000:]
    run_dir = next((tmp_path / "runs").iterdir())
    status = json.loads((run_dir / "status.json").read_text())
    assert (status["state"], status["valid"], status["exit_status"]) == ("interrupted", False, 130)
    custom = _bag_custom(run_dir / "bag")
    assert custom["flexlink.state"] == "interrupted" and "SIGINT" in custom["flexlink.reason"]
    metrics = json.loads((run_dir / "report" / "metrics.json").read_text())
    assert (metrics["run"]["state"], metrics["run"]["valid"]) == ("interrupted", False)
    assert metrics["bag"]["samples"] >= 100     # the samples up to the signal were recorded


# ------------------------------------------------------------------ no orphans
@pytest.mark.realtime
def test_sigkill_of_the_bringup_leaves_no_child_and_the_plant_zeroes_the_torque(tmp_path):
    """A real-time hardware run (the test's own UDP emulator as the device, so it outlives the
    bring-up): once torque is applied, SIGKILL the bring-up. Every child stops by itself
    within ORPHAN_EXIT_BOUND_S (5 s: an orphaned node's orderly stop, then it kills itself) and
    the last command the device received from the bridge is zero torque."""
    from flexlink_ros.node_main import ORPHAN_EXIT_BOUND_S
    from test_hw_support import give_realtime_priority, key_file, start_emulator, stop, wait_for

    log = tmp_path / "device.jsonl"
    device, port = start_emulator(log, "--period", "0.005")
    try:
        give_realtime_priority(device)
        params = tmp_path / "device.yaml"
        params.write_text("hw_bridge_node:\n  ros__parameters:\n"
                          f"    udp.device_host: 127.0.0.1\n    udp.device_port: {port}\n"
                          f"    udp.key_file: {key_file(tmp_path)}\n")
        # The budget off: this test is about the orphans, not about a loaded machine's timing.
        run = NodeProcess(["flexlink-bringup", "--plant", "hw", "--driver", "udp",
                           "--controller", "lq", "--scenario", str(_scenario(tmp_path, 120.0)),
                           "--rate", "200", "--rt-priority", RT_PRIORITY, "--params", str(params),
                           "--deadline-share", "1", "--deadline-gap", "0", "--no-report",
                           "--record", str(tmp_path / "runs")])
        try:
            def torque_applied():
                if not log.exists():
                    return False
                return any(e.get("event") == "command" and e.get("enabled") and e["torque"] != 0.0
                           for e in map(json.loads, log.read_text().splitlines()[-200:]) if e)
            wait_for(lambda: torque_applied() or run.poll() is not None, RUN_TIMEOUT_S,
                     "the device applying a torque", poll=0.2)
            assert run.poll() is None, run.output[-4000:]
            children = _started_pids(run.output)
            assert set(children) == {"recorder_node", "scenario_node", "estimator_node",
                                     "lq_node", "hw_bridge_node"}, run.output[-4000:]
            os.kill(run.pid, signal.SIGKILL)
            killed_at = time.monotonic()
            assert run.wait(30) == -signal.SIGKILL
            # The bound is by construction (each node's self-kill timer); the 1 s on top covers
            # the wake-up of that timer thread and the kernel's teardown on a loaded machine.
            wait_for(lambda: not any(_alive(p) for p in children.values()),
                     ORPHAN_EXIT_BOUND_S + 1.0, f"every child of {children} to exit")
            elapsed = time.monotonic() - killed_at
            print(f"\nall {len(children)} children gone {elapsed:.2f} s after the SIGKILL")
        finally:
            for pid in _started_pids(run.output).values():
                if _alive(pid):
                    os.kill(pid, signal.SIGKILL)
            if run.poll() is None:
                run.kill_group()
        commands = [e for e in map(json.loads, log.read_text().splitlines()) if
                    e.get("event") == "command"]
        assert any(c["torque"] != 0.0 for c in commands)
        assert commands[-1]["torque"] == 0.0, commands[-5:]
    finally:
        stop(device)


# ------------------------------------------------------------------ a configuration error
@pytest.mark.parametrize("node, section, message, named_as", [
    # A managed node refuses its configure (the link file is read there) and stays up.
    ("estimator_node", "link_parameters_file: /nonexistent/link.yaml", "/nonexistent/link.yaml",
     "failed to configure: "),
    # An unknown key is refused when the node declares its parameters: exit code 2.
    ("lq_node", "stale_after_period: 3.0", "stale_after_period",
     "exited with code 2 (configuration error) while the system was starting"),
])
def test_a_node_configuration_error_fails_the_bringup_within_10_s_naming_the_node(
        tmp_path, node, section, message, named_as):
    """A bad link file, a typo'd key: the node refuses its configure (the bring-up's lifecycle
    manager asked for it) or exits with code 2, with its own message; the bring-up names that
    node and its message within 10 s of the node's message (what the bring-up controls: the
    node's answer or exit, then one poll; before, it waited 30 s for another node and blamed
    that one), then stops the others, exits 1, writes the run's status and no report. Before
    its message comes the node's own start-up (imports): measured from its start 2-3 s on a
    quiet machine, 8 s at a load of 15 and 12 s at 25 on 2 cores, printed."""
    params = tmp_path / "bad.yaml"
    params.write_text(f"{node}:\n  ros__parameters:\n    {section}\n")
    with NodeProcess(["flexlink-bringup", "--controller", "lq", "--lockstep", "--scenario",
                      str(_scenario(tmp_path, 0.5)), "--params", str(params),
                      "--record", str(tmp_path / "runs")]) as run:
        assert run.wait_for_output(f"[bringup] started {node}", RUN_TIMEOUT_S), run.output
        started = time.monotonic()
        # The node's own message, not any line of the node's with "error" in it: the
        # middleware can log one first (Fast DDS's "[RTPS_TRANSPORT_SHM Error] Failed
        # init_port ..." when participants start at once on a loaded machine).
        assert run.wait_for_line(lambda l: l.startswith(f"[{node}] ") and "error" in l.lower()
                                 and message in l, RUN_TIMEOUT_S), run.output[-4000:]
        said = time.monotonic()
        line = run.wait_for_line(lambda l: l.startswith(f"[bringup] {node} {named_as}"),
                                 RUN_TIMEOUT_S)
        named = time.monotonic()
        code = run.wait(RUN_TIMEOUT_S)
    out = run.output
    assert code == 1, out[-4000:]
    assert line is not None, out[-4000:]
    assert message in line, line
    assert named - said <= 10.0, f"{named - said:.1f} s\n{out[-4000:]}"
    print(f"\n{node}: its message {said - started:.1f} s after its start, named by the bring-up "
          f"{named - said:.1f} s later (load {os.getloadavg()[0]:.1f})")
    assert "[bringup] started sim_node" not in out       # nothing was driven
    run_dir = next((tmp_path / "runs").iterdir())
    status = json.loads((run_dir / "status.json").read_text())
    assert status["state"] == "failed" and node in status["reason"], status
    assert not (run_dir / "report").exists()
    assert "report failed" not in out


# ------------------------------------------------------------------ a run that cannot keep up
@pytest.mark.realtime
def test_a_starved_real_time_run_fails_and_its_report_says_it_is_invalid(tmp_path):
    """Real time at 200 Hz with the real-time set-up; once the plant applies commands, the
    controller is stopped (SIGSTOP) until the plant ends the run: more than the 0.25 s gap
    budget by construction. The plant stops at zero torque with exit code 3, the bring-up exits
    1, and the status, the bag (metadata and the plant's final ERROR diagnostics) and the
    report say the run is invalid because the loop did not keep up."""
    run = NodeProcess(["flexlink-bringup", "--controller", "lq", "--scenario",
                       str(_scenario(tmp_path, 120.0)), "--rate", "200", "--rt-priority",
                       RT_PRIORITY, "--deadline-share", "1", "--deadline-gap", "0.25",
                       "--record", str(tmp_path / "runs")])
    stopped_pid = None
    try:
        assert run.wait_for_output("commands arriving: applying them", RUN_TIMEOUT_S), \
            run.output[-4000:]
        assert run.poll() is None, run.output[-4000:]
        stopped_pid = _started_pids(run.output)["lq_node"]
        os.kill(stopped_pid, signal.SIGSTOP)
        assert run.wait_for_output("[bringup] sim_node exited with code 3", RUN_TIMEOUT_S), \
            run.output[-4000:]
        os.kill(stopped_pid, signal.SIGCONT)
        code = run.wait(RUN_TIMEOUT_S)
    finally:
        if stopped_pid is not None and _alive(stopped_pid):
            os.kill(stopped_pid, signal.SIGCONT)
        if run.poll() is None:
            run.stop()
    out = run.output
    assert code == 1, out[-4000:]
    run_dir = next((tmp_path / "runs").iterdir())
    status = json.loads((run_dir / "status.json").read_text())
    assert (status["state"], status["valid"]) == ("invalid", False), status
    assert "did not keep up" in status["reason"] and "without a fresh command" in status["reason"]
    assert _bag_custom(run_dir / "bag")["flexlink.state"] == "invalid"
    final = bag_diagnostics(run_dir / "bag", "sim_node")[-1]
    assert final.level == b"\x02" or final.level == 2, final       # ERROR
    assert "did not keep up" in final.message
    metrics = json.loads((run_dir / "report" / "metrics.json").read_text())
    assert metrics["run"]["valid"] is False and metrics["run"]["state"] == "invalid"
    assert "did not keep up" in metrics["run"]["reason"]
    assert "[bringup] run INVALID (not a valid run)" in out


# ------------------------------------------------------------------ from Python
def test_a_system_starts_from_python_with_a_description_and_reports_its_run(tmp_path, capsys):
    """run_system(SystemDescription(...)) in this process: the same lock-step run as the CLI,
    its result naming the run folder, whose status, bag and report say it finished."""
    from flexlink_bringup.runner import run_system
    from flexlink_bringup.system import SystemDescription
    system = SystemDescription(controller="lq", lockstep=True, scenario=str(_scenario(tmp_path, 0.5)),
                               record=tmp_path / "runs", timeout=240.0)
    result = run_system(system)
    out = capsys.readouterr().out
    assert result.exit_status == 0, out[-4000:]
    assert result.status.state == "finished" and result.status.valid
    assert result.run_dir.parent == tmp_path / "runs"
    assert json.loads((result.run_dir / "status.json").read_text())["state"] == "finished"
    assert _bag_custom(result.run_dir / "bag")["flexlink.controller"] == "lq"
    assert {p.name for p in result.report} >= {"metrics.json", "response.png"}
    metrics = json.loads((result.run_dir / "report" / "metrics.json").read_text())
    assert metrics["run"]["system"] == {"scenario": "scenario", "controller": "lq",
                                        "estimator": "kalman", "plant": "sim"}
    # A description that cannot run is refused before anything starts, with the reason.
    refused = run_system(SystemDescription(plant="hw", lockstep=True))
    assert refused.exit_status == 2 and "--lockstep is a simulator mode" in refused.message


# ------------------------------------------------------------------ Ctrl-C in a sweep
@pytest.mark.timeout(300)
def test_ctrl_c_in_a_monte_carlo_sweep_keeps_the_completed_runs_and_exits_130(tmp_path):
    """A terminal's Ctrl-C (SIGINT to the whole process group: the command and its pool
    workers) once at least one run completed: no traceback, exit 130, and the summary JSON
    holds the completed runs, marked interrupted."""
    out = tmp_path / "mc.json"
    total = 200          # far more than complete before the signal (each run takes ~1 s)
    with NodeProcess(["flexlink-experiment", "--scenario", "test1", "--controllers", "lq",
                      "--duration", "1.0", "--monte-carlo", str(total), "--workers", "1",
                      "--uncertainty", str(Path(__file__).resolve().parents[2] / "config"
                                           / "uncertainty_default.yaml"),
                      "--json", str(out)]) as run:
        # tqdm redraws its bar with '\r', which the reader takes as a line end.
        assert run.wait_for_line(lambda l: re.search(rf"monte-carlo:.*\b[1-9]\d*/{total}\b", l),
                                 240), run.output[-3000:]
        os.killpg(run.pid, signal.SIGINT)
        code = run.wait(120)
    assert code == 130, run.output[-3000:]
    assert "Traceback" not in run.output, run.output[-3000:]
    summary = json.loads(out.read_text())
    assert summary["interrupted"] is True
    assert 1 <= summary["runs_completed"] < total
    assert summary["lq"]["runs"] == summary["runs_completed"]
    assert len(summary["lq"]["runs_detail"]) == summary["runs_completed"]
