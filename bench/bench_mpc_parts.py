"""Where a constrained MPC step's time goes: the whole step against its QP back-end's call.

Runs bench_mpc's trajectory (2000 closed-loop states of a 25 deg move, Test 1 preset) ``--repeats``
times with a fresh controller each, times every step, and, inside it, the back-end's ``solve``
(update + solve + result); prints p50 / p90 / p99 of the constrained steps, the shortcut steps
(unconstrained optimum, no solver call) and the back-end calls. What the constrained step costs
beyond the shortcut path plus the solve is the step's own bookkeeping.

    .venv/bin/python bench/bench_mpc_parts.py [--backend NAME] [--repeats N]

Not a test: numbers, no pass/fail.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from bench_mpc import _trajectory
from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import QP_BACKENDS, MPCSettings
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_ros.config_files import config_path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--backend", choices=QP_BACKENDS, default=None,
                    help="QP back-end (default: the preset's qp_backend)")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    model = FlexibleLinkModel(LinkParameters())
    settings = MPCSettings.from_yaml(config_path("mpc_test1"))
    if args.backend:
        settings = settings.replace(qp_backend=args.backend)
    d, xs, z0 = _trajectory(model, 2000)
    ref = lambda q: model.outputs(model.equilibrium(q).x)
    constrained, shortcut, solves = [], [], []
    for _ in range(args.repeats):
        mpc = IncrementalMPC(d, settings, reference=ref)
        mpc.reset(z0)
        solve = mpc._solver.solve

        def timed_solve(q, l, u, solve=solve):
            t0 = time.perf_counter_ns()
            result = solve(q, l, u)
            solves.append(time.perf_counter_ns() - t0)
            return result

        mpc._solver.solve = timed_solve
        for x in xs:
            t0 = time.perf_counter_ns()
            result = mpc.step(x, math.radians(-10))
            elapsed = time.perf_counter_ns() - t0
            shortcut_step = result.diagnostics["qp_status"] == "unconstrained_optimum"
            (shortcut if shortcut_step else constrained).append(elapsed)
    print(f"back-end {settings.qp_backend}, {args.repeats} x {len(xs)} steps:")
    for label, values in (("constrained step", constrained), ("shortcut step", shortcut),
                          ("back-end solve", solves)):
        v = np.array(values or [np.nan]) / 1e3
        print(f"{label:18s} n {len(values):6d}  p50 {np.median(v):7.1f}  p90 "
              f"{np.percentile(v, 90):7.1f}  p99 {np.percentile(v, 99):7.1f} us")


if __name__ == "__main__":
    main()
