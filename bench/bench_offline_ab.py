"""Offline Test 1 runs of two (or more) checkouts, paired: the CPU ratio on a loaded machine.

Each checkout gets one worker process (its own code on ``PYTHONPATH``, the same venv), warmed up
once (imports, numba cache), then the workers run one offline Test 1 (MPC, 10 s simulated, the
scenario's settings) each in turn, the order alternating from pair to pair, and report the
run's CPU time (``time.process_time``). Pairs a second apart see about the same load, so the
median of the per-pair ratios is what a loaded machine can still compare, where separate
``bench/bench_offline.py`` rounds minutes apart drift with the load.

    .venv/bin/python bench/bench_offline_ab.py [--pairs N] [--json OUT] CHECKOUT [CHECKOUT ...]

The first checkout is the reference. A checkout is a source tree (``git worktree add`` or
``git archive REV | tar -x -C DIR``) whose ``flexlink_sim.experiment.run_closed_loop(scenario,
"mpc")`` and ``flexlink_control.scenarios.PRESETS`` exist (main 940645b on). BLAS runs
single-threaded (else its worker threads' CPU counts too) and the workers at ``nice 15``
(``_common.paired_checkouts``).

Not a test: numbers, no pass/fail.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import paired_checkouts  # noqa: E402

#: What each worker runs: one warm-up, then one timed offline Test 1 per line on stdin.
WORKER = """
import sys, time
from flexlink_sim.experiment import run_closed_loop
from flexlink_control.scenarios import PRESETS
scenario = PRESETS["test1"]
run_closed_loop(scenario, "mpc", duration_s=0.2)
print("ready", flush=True)
for _ in sys.stdin:
    c = time.process_time()
    run_closed_loop(scenario, "mpc")
    print(time.process_time() - c, flush=True)
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkouts", nargs="+", type=Path, help="source trees; the first is the reference")
    ap.add_argument("--pairs", type=int, default=10, help="timed runs per checkout")
    ap.add_argument("--json", dest="json_path", help="write the runs and the summary here")
    args = ap.parse_args()
    # Each worker prints its run's CPU seconds, one JSON number per line.
    cpu, loads = paired_checkouts(args.checkouts, WORKER, [], args.pairs)
    summary = {}
    for d, times in zip(args.checkouts, cpu):
        ratios = [t / r for t, r in zip(times, cpu[0])]
        summary[str(d)] = {"cpu_s_median": round(statistics.median(times), 4),
                           "cpu_s_min": round(min(times), 4),
                           "cpu_ratio_median_of_pairs": round(statistics.median(ratios), 3)}
        print(f"{d}: CPU per run median {statistics.median(times):.3f} s (min {min(times):.3f}); "
              f"vs {args.checkouts[0]}: {statistics.median(ratios):.3f}x (median of {len(ratios)} pairs)")
    if args.json_path:
        Path(args.json_path).write_text(json.dumps({
            "command": " ".join([Path(sys.executable).name, *sys.argv]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "load_1min_per_pair": [round(x, 2) for x in loads],
            "cpu_s_per_run": {str(d): t for d, t in zip(args.checkouts, cpu)},
            "summary": summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
