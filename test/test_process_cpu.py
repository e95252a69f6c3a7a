"""bench/process_cpu.py: every Python process of a command logs its own CPU, per executable."""
import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "process_cpu.py"

#: A parent that starts two children, one spinning ~0.3 s of CPU, one SIGKILLed (no exit hook).
#: The spin is measured on the child's own clock (process_time), so load only stretches it.
_PARENT = r"""
import subprocess, sys
spin = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass"
subprocess.run([sys.executable, "-c", spin], check=True)
suicide = "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"
killed = subprocess.Popen([sys.executable, "-c", suicide])
killed.wait()
"""


def test_each_python_process_is_logged_once_with_its_own_cpu_and_a_killed_one_is_not(tmp_path):
    out = tmp_path / "r.json"
    log = tmp_path / "p.jsonl"
    run = subprocess.run([sys.executable, str(BENCH), "--log", str(log), "--json", str(out),
                          "--", sys.executable, "-c", _PARENT],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    # the parent and the spinning child; the SIGKILLed child ran no exit hook
    assert len(rows) == 2 and len({r["pid"] for r in rows}) == 2, rows
    spinner = max(rows, key=lambda r: r["cpu_s"])
    # its own 0.3 s of spinning plus an interpreter start; the parent's CPU excludes its children
    assert 0.3 <= spinner["cpu_s"] < 5.0, rows
    result = json.loads(out.read_text())
    assert result["logged_processes"] == 2 and result["exit_status"] == 0
    assert result["executables"] == [{"executable": "-c", "processes": 2,
                                      "cpu_s": round(sum(r["cpu_s"] for r in rows), 2),
                                      "median_cpu_s": round(spinner["cpu_s"], 3),
                                      "max_cpu_s": round(spinner["cpu_s"], 2)}]
    # the whole (every reaped descendant, the killed child too) is at least what was logged
    assert result["whole_cpu_s"] >= result["logged_cpu_s"] - 0.05


def test_a_log_that_exists_is_refused_so_two_runs_are_not_mixed(tmp_path):
    log = tmp_path / "p.jsonl"
    log.write_text("")
    run = subprocess.run([sys.executable, str(BENCH), "--log", str(log), "--", "true"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "exists" in run.stderr


def test_a_command_without_python_logs_nothing_and_a_missing_one_is_refused(tmp_path):
    out = tmp_path / "r.json"
    run = subprocess.run([sys.executable, str(BENCH), "--json", str(out), "--", "true"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert json.loads(out.read_text())["logged_processes"] == 0
    run = subprocess.run([sys.executable, str(BENCH), "--", str(tmp_path / "no-such-command")],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "cannot run" in run.stderr, run.stderr
