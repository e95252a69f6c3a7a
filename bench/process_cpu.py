#!/usr/bin/env python3
"""CPU of every Python process a command starts, summed per executable (by default the suite).

Where the test suite's CPU goes once it is spread over hundreds of processes: the tests' own
worker processes, and every node, bring-up, device emulator and tool they start. The per-test
CPU log (``FLEXLINK_TEST_CPU_LOG``, ``test/support/cpu_report.py``) says which test costs what,
children included; this says which executables that CPU went to, and how much each start-up
costs, so a cut can be aimed at the process kind that pays it.

How: a ``sitecustomize`` module on the command's ``PYTHONPATH`` (a temporary folder, nothing in
the venv changes) registers, in every Python process the command starts, an exit hook that
appends one JSON line: the executable's name, its own user + system CPU (``os.times``, its
children excluded), and the test that was running when it was started (``PYTEST_CURRENT_TEST``,
inherited). A process that ends without running exit hooks (SIGKILL, ``os._exit``) is not in the
log; the total of the logged processes is printed beside the command's whole CPU (its reaped
children, ``RUSAGE_CHILDREN``), so the share left out is known.

Example
-------
    .venv/bin/python bench/process_cpu.py --json bench/results/suite_process_cpu.json -- make test
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import machine_info  # noqa: E402

#: The hook every Python process of the command imports at start (``site`` imports
#: ``sitecustomize`` when it finds one on ``sys.path``). Standard library only, and nothing
#: imported that a start-up test could count as numerics.
_SITECUSTOMIZE = r'''
import atexit, json, os, sys

def _flexlink_process_cpu():
    t = os.times()
    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "?"
    if name in ("-c", "-m") and len(sys.argv) > 1:
        name = name + " " + sys.argv[1][:40]
    line = json.dumps({"executable": name, "pid": os.getpid(), "cpu_s": t.user + t.system,
                       "test": os.environ.get("PYTEST_CURRENT_TEST", "")})
    try:
        with open(os.environ["FLEXLINK_PROCESS_CPU_LOG"], "a") as log:
            log.write(line + "\n")
    except OSError:
        pass  # e.g. a child run as another user, who cannot write the log

if os.environ.get("FLEXLINK_PROCESS_CPU_LOG"):
    atexit.register(_flexlink_process_cpu)
'''


def summarize_log(rows: list[dict]) -> list[dict]:
    """Per executable: processes, CPU in all [s], median CPU per process [s], largest [s];
    costliest first."""
    by_name = collections.defaultdict(list)
    for row in rows:
        by_name[row["executable"]].append(row["cpu_s"])
    table = []
    for name, cpu in by_name.items():
        cpu.sort()
        table.append({"executable": name, "processes": len(cpu), "cpu_s": round(sum(cpu), 2),
                      "median_cpu_s": round(cpu[len(cpu) // 2], 3), "max_cpu_s": round(cpu[-1], 2)})
    table.sort(key=lambda r: -r["cpu_s"])
    return table


def _commit() -> str | None:
    """The checkout's commit, to say what the numbers are of (None outside a git checkout)."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", help="keep the per-process log here (default: a temporary file)")
    ap.add_argument("--top", type=int, default=25, help="rows printed (0: all)")
    ap.add_argument("--json", help="write the table, the totals and the machine to this file")
    ap.add_argument("command", nargs=argparse.REMAINDER,
                    help="after '--': the command to run (default: make test)")
    args = ap.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    command = command or ["make", "test"]
    if args.top < 0:
        ap.error(f"--top must be >= 0, got {args.top}")

    with tempfile.TemporaryDirectory(prefix="flexlink-process-cpu-") as hook_dir:
        os.chmod(hook_dir, 0o755)  # readable by a child that runs as another user
        with open(os.path.join(hook_dir, "sitecustomize.py"), "w") as f:
            f.write(_SITECUSTOMIZE)
        log = args.log or os.path.join(hook_dir, "processes.jsonl")
        if os.path.exists(log):
            ap.error(f"--log {log} exists: give a new file, so two runs are not mixed")
        env = dict(os.environ, FLEXLINK_PROCESS_CPU_LOG=os.path.abspath(log))
        env["PYTHONPATH"] = os.pathsep.join(p for p in (hook_dir, env.get("PYTHONPATH")) if p)
        machine = machine_info()  # the load before the command
        start = time.monotonic()
        try:
            code = subprocess.call(command, env=env)
        except OSError as exc:
            ap.error(f"cannot run {command[0]!r}: {exc.strerror}")
        wall = time.monotonic() - start
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        try:
            with open(log) as f:
                rows = [json.loads(line) for line in f if line.strip()]
        except FileNotFoundError:
            rows = []  # the command started no Python process

    table = summarize_log(rows)
    logged = sum(r["cpu_s"] for r in rows)
    whole = children.ru_utime + children.ru_stime
    shown = table if args.top == 0 else table[:args.top]
    print(f"\n{'cpu_s':>8} {'procs':>6} {'median':>7} {'max':>7}  executable")
    for r in shown:
        print(f"{r['cpu_s']:8.1f} {r['processes']:6d} {r['median_cpu_s']:7.2f} "
              f"{r['max_cpu_s']:7.2f}  {r['executable']}")
    print(f"logged: {len(rows)} processes, {logged:.1f} CPU s; the command's whole CPU "
          f"{whole:.1f} s (the rest: processes that ended without exit hooks, and non-Python "
          f"ones); wall {wall:.1f} s; exit status {code}")
    if args.json:
        invocation = argv if argv is not None else sys.argv[1:]
        result = {"command": " ".join(["bench/process_cpu.py", *invocation]),
                  "measured_command": command, "commit": _commit(), "exit_status": code,
                  "wall_s": round(wall, 1), "whole_cpu_s": round(whole, 1),
                  "logged_cpu_s": round(logged, 1), "logged_processes": len(rows),
                  "machine": machine, "executables": table}
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
            f.write("\n")
    return code


if __name__ == "__main__":
    sys.exit(main())
