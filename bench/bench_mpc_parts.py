"""Where a constrained MPC step's time goes: the whole step against its QP back-end's call.

Runs bench_mpc's trajectory (2000 closed-loop states of a 25 deg move, Test 1 preset) ``--repeats``
times with a fresh controller each, times every step, and, inside it, the back-end's ``solve``
(update + solve + result); prints p50 / p90 / p99 of the constrained steps, the shortcut steps
(unconstrained optimum, no solver call) and the back-end calls. What the constrained step costs
beyond the shortcut path plus the solve is the step's own bookkeeping.

DAQP on its C API (the default with DAQP 0.11.0): the step's one compiled call
(``mpc_step_kernels.daqp_step``: augmented state, QP vectors, DAQP's update and solve,
certificate) is timed instead of a back-end call, and inside it the C solver's own time
(``DAQPResult.solve_time``: the active-set iterations), per number of iterations.
``--daqp-model`` runs DAQP through its Python wrapper ``daqp.Model`` instead (as with another
DAQP release installed) and splits the back-end call into ``Model.update`` and ``Model.solve``
and the latter's C solve: what the wrapper costs beyond the solver's own work.

    .venv/bin/python bench/bench_mpc_parts.py [--backend NAME] [--repeats N] [--daqp-model]

Not a test: numbers, no pass/fail.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from bench_mpc import _trajectory
from flexlink_control import daqp_capi
from flexlink_control import mpc as mpc_module
from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import QP_BACKENDS, MPCSettings
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_common.config_files import config_path


class _TimedDAQPModel:
    """Stands in for a ``daqp.Model``: times its ``update`` and ``solve`` calls and keeps the C
    solver's own time and iteration count of every solve."""

    def __init__(self, model):
        self._model = model
        self.updates, self.solves, self.c_solves, self.iterations = [], [], [], []

    def update(self, **kw):
        if "sense" in kw:     # the warm start after a shortcut step: not part of the split
            return self._model.update(**kw)
        t0 = time.perf_counter_ns()
        flag = self._model.update(**kw)
        self.updates.append(time.perf_counter_ns() - t0)
        return flag

    def solve(self):
        t0 = time.perf_counter_ns()
        out = self._model.solve()
        self.solves.append(time.perf_counter_ns() - t0)
        self.c_solves.append(out[3]["solve_time"] * 1e9)
        self.iterations.append(out[3]["iterations"])
        return out


def _percentiles(label: str, values) -> str:
    v = np.array(values or [np.nan]) / 1e3
    return (f"{label:28s} n {len(values):6d}  p50 {np.median(v):7.2f}  p90 "
            f"{np.percentile(v, 90):7.2f}  p99 {np.percentile(v, 99):7.2f} us")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--backend", choices=QP_BACKENDS, default=None,
                    help="QP back-end (default: the preset's qp_backend)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--daqp-model", action="store_true",
                    help="DAQP through daqp.Model, not its C API")
    args = ap.parse_args()
    if args.daqp_model:
        def refuse():
            raise daqp_capi.DAQPVersionError("--daqp-model")
        daqp_capi.load = refuse
    kernel_calls, kernel_c_solves, kernel_iterations = [], [], []
    compiled_step = mpc_module.daqp_step

    def timed_step(*a):
        t0 = time.perf_counter_ns()
        out = compiled_step(*a)
        elapsed = time.perf_counter_ns() - t0
        if out[1] == 2:     # NEEDS_SOLVE: DAQP was called; its result struct has the C time
            kernel_calls.append(elapsed)
            res = timed_step.workspace.result
            kernel_c_solves.append(res.solve_time * 1e9)
            kernel_iterations.append(res.iter)
        return out

    model = FlexibleLinkModel(LinkParameters())
    settings = MPCSettings.from_yaml(config_path("mpc_test1"))
    if args.backend:
        settings = settings.replace(qp_backend=args.backend)
    d, xs, z0 = _trajectory(model, 2000)
    mpc_module.daqp_step = timed_step
    ref = lambda q: model.outputs(model.equilibrium(q).x)
    constrained, shortcut, solves = [], [], []
    daqp_parts = []
    for _ in range(args.repeats):
        mpc = IncrementalMPC(d, settings, reference=ref)
        mpc.reset(z0)
        fused = mpc._fused is not None
        if fused:
            timed_step.workspace = mpc._solver.workspace
        elif settings.qp_backend == "daqp":
            daqp_parts.append(_TimedDAQPModel(mpc._solver._model))
            mpc._solver._model = daqp_parts[-1]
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
    path = " (C API, one compiled call per step)" if fused else (
        " (daqp.Model)" if settings.qp_backend == "daqp" else "")
    print(f"back-end {settings.qp_backend}{path}, {args.repeats} x {len(xs)} steps:")
    for label, values in (("constrained step", constrained), ("shortcut step", shortcut),
                          ("back-end solve", solves)):
        if values or label != "back-end solve":     # no back-end call on the C API path
            print(_percentiles(label, values))
    if fused:
        print(_percentiles("daqp_step, DAQP called", kernel_calls))
        print(_percentiles("  of it DAQP's C solve", kernel_c_solves))
        iterations, c_solves = np.array(kernel_iterations), np.array(kernel_c_solves)
        for k in np.unique(iterations):
            print(_percentiles(f"    C solve, {k} iteration(s)", list(c_solves[iterations == k])))
    if daqp_parts:
        pool = {key: [v for part in daqp_parts for v in getattr(part, key)]
                for key in ("updates", "solves", "c_solves", "iterations")}
        print(_percentiles("  daqp Model.update", pool["updates"]))
        print(_percentiles("  daqp Model.solve", pool["solves"]))
        print(_percentiles("    of it DAQP's C solve", pool["c_solves"]))
        iterations = np.array(pool["iterations"])
        c_solves = np.array(pool["c_solves"])
        for k in np.unique(iterations):
            print(_percentiles(f"    C solve, {k} iteration(s)", list(c_solves[iterations == k])))


if __name__ == "__main__":
    main()
