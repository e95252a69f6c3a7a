"""Offline closed-loop runs per second per core: the rate a tuning sweep can expect.

Runs the offline experiments (simulated rig + Kalman observer + MPC, no ROS) one after another in
this process, on one core, and reports per scenario the wall time and the CPU time of a run
(``time.process_time``: on a loaded machine the CPU time is the figure that does not depend on
the other processes) and the runs per second both give; plus where a run's time goes (the
controller's share from the per-step solve times the run records).

    .venv/bin/python bench/bench_offline.py [--runs N] [--backend NAME] [--scenarios test1 ...]
                                            [--json] [--profile N]

``--profile N`` also runs each scenario once under cProfile and prints the N functions with the
most time of their own (where a run's time goes, by function; cProfile's own overhead inflates
the small ones).

Not a test: numbers, no pass/fail.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from flexlink_control.mpc_settings import QP_BACKENDS
from flexlink_control.construction import load_controller_settings
from flexlink_sim.experiment import run_closed_loop
from flexlink_control.scenarios import PRESETS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5, help="runs per scenario (after one warm-up)")
    ap.add_argument("--backend", choices=QP_BACKENDS, default=None,
                    help="MPC QP back-end (default: the scenario preset's qp_backend)")
    ap.add_argument("--scenarios", nargs="+", default=["test1"], choices=sorted(PRESETS))
    ap.add_argument("--json", action="store_true", help="one JSON line per scenario")
    ap.add_argument("--profile", type=int, default=0, metavar="N",
                    help="also profile one run per scenario and print its N costliest functions")
    args = ap.parse_args()
    run_closed_loop(PRESETS["test1"], "mpc", duration_s=0.2)   # imports, numba cache load
    for name in args.scenarios:
        scenario = PRESETS[name]
        settings = load_controller_settings("mpc", scenario.settings_for("mpc"))
        if args.backend:
            settings = settings.replace(qp_backend=args.backend)
        walls, cpus, loops, ctrl, failures = [], [], [], [], 0
        for _ in range(args.runs):
            w0, c0 = time.perf_counter(), time.process_time()
            res = run_closed_loop(scenario, "mpc", settings=settings)
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
            loops.append(res.wall_time_s)
            ctrl.append(float(np.sum(res.solve_time_s)))
            failures += res.metrics["qp_failures"]
        walls, cpus, loops, ctrl = map(np.array, (walls, cpus, loops, ctrl))
        out = {
            "scenario": name, "backend": settings.qp_backend, "runs": args.runs,
            "simulated_s": scenario.duration_s,
            "run_wall_s_median": round(float(np.median(walls)), 3),
            "run_cpu_s_median": round(float(np.median(cpus)), 3),
            "loop_wall_s_median": round(float(np.median(loops)), 3),
            "controller_share_of_loop": round(float(np.median(ctrl / loops)), 3),
            "runs_per_s_per_core_wall": round(1.0 / float(np.median(walls)), 3),
            "runs_per_s_per_core_cpu": round(1.0 / float(np.median(cpus)), 3),
            "qp_failures": int(failures),
        }
        if args.json:
            print(json.dumps(out), flush=True)
        else:
            print(f"{name} ({scenario.duration_s:g} s simulated, {settings.qp_backend}, {args.runs} runs): "
                  f"run median {out['run_wall_s_median']:.3f} s wall, {out['run_cpu_s_median']:.3f} s CPU "
                  f"-> {out['runs_per_s_per_core_wall']:.2f} runs/s per core (wall), "
                  f"{out['runs_per_s_per_core_cpu']:.2f} (CPU); loop {out['loop_wall_s_median']:.3f} s, "
                  f"controller {100 * out['controller_share_of_loop']:.0f} % of it; "
                  f"QP failures {failures}")
        if args.profile:
            _profile(scenario, settings, args.profile)


def _profile(scenario, settings, count: int) -> None:
    """One run of ``scenario`` under cProfile: the ``count`` functions with most own time."""
    import cProfile
    import pstats

    profiler = cProfile.Profile()
    profiler.runcall(run_closed_loop, scenario, "mpc", settings=settings)
    print(f"profile of one {scenario.name} run (own time, cumulative time per function):")
    pstats.Stats(profiler).sort_stats("tottime").print_stats(count)


if __name__ == "__main__":
    main()
