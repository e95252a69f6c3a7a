"""One MPC step (gradient update + QP solve + certificate) for Hp = 400, Hc = 10 with torque, rate
and output constraints, per QP back-end, next to the unconstrained closed form (the floor, same
run) and cvxpy on the same QP; and the wall time of the 10 s offline Test 1 (plant + observer +
MPC), over several runs.

    .venv/bin/python bench/bench_mpc.py [--backend NAME | --all-backends] [--json]
                                        [--steps N] [--repeats N] [--offline-runs N] [--sweep]
                                        [--daqp-model]
    .venv/bin/python bench/bench_mpc.py --presets mpc_test1 mpc_robust [--repeats N] [--out F]

DAQP runs on its C API (one compiled call per step, `flexlink_control.daqp_capi`) when DAQP
0.11.0 is installed; ``--daqp-model`` runs it through its Python wrapper ``daqp.Model`` instead
(as with another DAQP release), for an A/B of the two. The JSON's ``daqp_path`` says which.

"Constrained steps" are the steps whose unconstrained optimum breaks a bound, so the back-end is
called; their percentiles are pooled over all repeats. ``--json`` prints one JSON line per back-end
(``backend``, ``constrained_step_p50_us``, ``constrained_step_p99_us``,
``unconstrained_step_p99_us``, ``qp_failures``, ...) instead of the text. Not a test: numbers, no
pass/fail.
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import MPCSettings
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_model.integrator import FixedStepIntegrator
from flexlink_sim.experiment import run_closed_loop
from flexlink_common.config_files import config_path
from flexlink_control.scenarios import PRESETS


def _trajectory(model, steps, preset="mpc_test1"):
    """Closed-loop states of a 25 deg move under ``preset`` (so the bench sees saturated and
    quiet phases, the ones that preset's own loop visits)."""
    d = model.linearize(0.0).discretize(1e-3)
    mpc = IncrementalMPC(d, MPCSettings.from_yaml(config_path(preset)),
                         reference=lambda q: model.outputs(model.equilibrium(q).x))
    eq = model.equilibrium(math.radians(15))
    x, integ, xs = eq.x.copy(), FixedStepIntegrator(model, 1e-3), []
    mpc.reset(eq.torque)
    for _ in range(steps):
        xs.append(x.copy())
        x = integ.step(x, mpc.step(x, math.radians(-10)).torque)
    return d, xs, eq.torque


def time_steps(d, settings, ref, xs, z0, repeats: int, fn: str = "step") -> dict:
    """Time ``mpc.<fn>`` over the trajectory ``repeats`` times, each with a fresh controller.

    A per-run p99 is the 20th-slowest of 2000 steps, so one preemption by another process moves
    it; the median over runs of the per-run figures is what the docs report, the worst run next
    to it.
    """
    medians, p99s, iterations, shortcut, osqp_times, osqp_cpu, all_cpu = [], [], [], 0, [], [], []
    failures = uncertified = 0
    for _ in range(repeats):
        mpc = IncrementalMPC(d, settings, reference=ref)
        mpc.reset(z0)
        times = []
        for x in xs:
            c0 = time.thread_time_ns()
            t0 = time.perf_counter()
            result = getattr(mpc, fn)(x, math.radians(-10))
            times.append(time.perf_counter() - t0)
            all_cpu.append(time.thread_time_ns() - c0)
            iterations.append(result.iterations)
            status = result.diagnostics.get("qp_status")
            if status == "unconstrained_optimum":
                shortcut += 1
            elif status is not None:
                osqp_times.append(times[-1])
                osqp_cpu.append(all_cpu[-1])
        failures += result.diagnostics.get("qp_failures_total", 0)
        uncertified += result.diagnostics.get("uncertified_total", 0)
        t = np.array(times) * 1e6
        medians.append(np.median(t))
        p99s.append(np.percentile(t, 99))
    osqp = np.array(osqp_times or [np.nan]) * 1e6
    return {"median_us": float(np.median(medians)), "p99_us": float(np.median(p99s)),
            "worst_median_us": float(max(medians)), "worst_p99_us": float(max(p99s)),
            "iterations": np.array(iterations), "shortcut_pct": 100.0 * shortcut / len(iterations),
            "osqp_median_us": float(np.median(osqp)), "osqp_p99_us": float(np.percentile(osqp, 99)),
            "osqp_max_us": float(np.max(osqp)), "qp_failures": int(failures),
            "uncertified": int(uncertified), "constrained_steps": len(osqp_times),
            # CPU time of this thread per step: not inflated by preemption on a loaded machine
            "cpu_p50_us": float(np.percentile(all_cpu, 50)) / 1e3,
            "cpu_p99_us": float(np.percentile(all_cpu, 99)) / 1e3,
            "cpu_max_us": float(np.max(all_cpu)) / 1e3,
            "osqp_cpu_p50_us": float(np.percentile(osqp_cpu or [np.nan], 50)) / 1e3,
            "osqp_cpu_p99_us": float(np.percentile(osqp_cpu or [np.nan], 99)) / 1e3}


def sweep(d, settings, ref, xs, z0, repeats: int) -> None:
    """Step cost vs Hp (100-500) and Hc (5-20), with and without the output constraints."""
    print(f"sweep over Hp and Hc (same trajectory, {repeats} runs each; median / p99 per step):")
    print(f"{'Hp':>4} {'Hc':>3} {'output bounds':>13} {'median us':>10} {'p99 us':>8} "
          f"{'its p99':>8} {'no-OSQP %':>9}")
    for hp in (100, 200, 300, 400, 500):
        for hc in (5, 10, 20):
            for outputs in (True, False):
                s = settings.replace(prediction_horizon=hp, control_horizon=hc,
                                     output_constraints=outputs)
                r = time_steps(d, s, ref, xs, z0, repeats)
                print(f"{hp:4d} {hc:3d} {'yes' if outputs else 'no':>13} {r['median_us']:10.1f} "
                      f"{r['p99_us']:8.1f} {np.percentile(r['iterations'], 99):8.0f} "
                      f"{r['shortcut_pct']:9.1f}")


def compare_presets(presets, steps: int, rounds: int, offline_runs: int) -> dict:
    """Step cost of each preset on the states of its own 25 deg move, in rounds that take the
    presets in turn (so a change of the machine's load reaches every preset alike), and the
    wall time of its offline Test 1. Per preset: medians over the rounds of each round's
    figures (median and p99 of every step, of the constrained steps, and of CPU time)."""
    model = FlexibleLinkModel(LinkParameters())
    ref = lambda q: model.outputs(model.equilibrium(q).x)
    loops = {p: _trajectory(model, steps, p) for p in presets}
    settings = {p: MPCSettings.from_yaml(config_path(p)) for p in presets}
    per_round = {p: [] for p in presets}
    walls = {p: [] for p in presets}
    run_closed_loop(PRESETS["test1"], "mpc", settings=presets[0], duration_s=0.2)   # warm-up
    for _ in range(rounds):
        for p in presets:
            d, xs, z0 = loops[p]
            per_round[p].append(time_steps(d, settings[p], ref, xs, z0, 1, "step"))
    for _ in range(offline_runs):
        for p in presets:
            walls[p].append(run_closed_loop(PRESETS["test1"], "mpc", settings=p).wall_time_s)
    out = {}
    for p in presets:
        r = per_round[p]
        med = lambda key: round(float(np.median([x[key] for x in r])), 2)
        out[p] = {"prediction_horizon": settings[p].prediction_horizon,
                  "control_horizon": settings[p].control_horizon, "states": steps,
                  "rounds": rounds, "step_p50_us": med("median_us"), "step_p99_us": med("p99_us"),
                  "step_cpu_p50_us": med("cpu_p50_us"), "step_cpu_p99_us": med("cpu_p99_us"),
                  "constrained_steps_per_round": int(np.median([x["constrained_steps"] for x in r])),
                  "constrained_step_p50_us": med("osqp_median_us"),
                  "constrained_step_p99_us": med("osqp_p99_us"),
                  "constrained_step_cpu_p99_us": med("osqp_cpu_p99_us"),
                  "constrained_step_max_us": round(max(x["osqp_max_us"] for x in r), 1),
                  "step_cpu_max_us": round(max(x["cpu_max_us"] for x in r), 1),
                  "iterations_p99": float(np.percentile(np.concatenate(
                      [x["iterations"] for x in r]), 99)),
                  "iterations_max": int(max(x["iterations"].max() for x in r)),
                  "qp_failures": sum(x["qp_failures"] for x in r),
                  "uncertified": sum(x["uncertified"] for x in r),
                  "offline_test1_wall_s_median": (round(float(np.median(walls[p])), 3)
                                                  if walls[p] else None)}
    base = presets[0]
    for p in presets[1:]:
        out[p]["step_p50_over_" + base] = round(out[p]["step_p50_us"] / out[base]["step_p50_us"], 2)
        out[p]["step_p99_over_" + base] = round(out[p]["step_p99_us"] / out[base]["step_p99_us"], 2)
    return out


def offline_test1(runs: int, settings) -> np.ndarray:
    """Wall time [s] of ``runs`` 10 s offline Test 1 runs (after one short warm-up run)."""
    run_closed_loop(PRESETS["test1"], "mpc", settings=settings, duration_s=0.2)
    return np.array([run_closed_loop(PRESETS["test1"], "mpc", settings=settings).wall_time_s
                     for _ in range(runs)])


def main() -> None:
    from flexlink_control.qp_backends import BACKENDS

    ap = argparse.ArgumentParser()
    ap.add_argument("--backend", choices=sorted(BACKENDS), default=None,
                    help="QP back-end (default: the preset's qp_backend)")
    ap.add_argument("--all-backends", action="store_true", help="every back-end, one after another")
    ap.add_argument("--json", action="store_true",
                    help="one JSON line per back-end instead of the text report")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5,
                    help="runs of the step trajectory (median of the per-run median and p99 reported)")
    ap.add_argument("--cvxpy-steps", type=int, default=100)
    ap.add_argument("--sweep", action="store_true",
                    help="also the step cost vs Hp (100-500) and Hc (5-20), with and without output bounds")
    ap.add_argument("--sweep-repeats", type=int, default=3)
    ap.add_argument("--offline-runs", type=int, default=7,
                    help="repetitions of the 10 s offline Test 1 (median, min, max reported)")
    ap.add_argument("--daqp-model", action="store_true",
                    help="DAQP through daqp.Model, not its C API")
    ap.add_argument("--presets", nargs="+", metavar="PRESET",
                    help="compare these MPC presets instead (e.g. mpc_test1 mpc_robust): each on "
                         "its own move, in interleaved rounds (--repeats), ratios to the first")
    ap.add_argument("--out", help="with --presets: also write the comparison JSON here")
    args = ap.parse_args()
    if args.presets:
        import os
        import sys
        result = {"command": "bench/bench_mpc.py " + " ".join(sys.argv[1:]),
                  "load_average_1min_before": os.getloadavg()[0],
                  **compare_presets(args.presets, args.steps, args.repeats, args.offline_runs)}
        result["load_average_1min_after"] = os.getloadavg()[0]
        text = json.dumps(result, indent=2)
        print(text)
        if args.out:
            with open(args.out, "w") as f:
                f.write(text + "\n")
        return
    if args.daqp_model:
        from flexlink_control import daqp_capi

        def refuse():
            raise daqp_capi.DAQPVersionError("--daqp-model")
        daqp_capi.load = refuse
    model = FlexibleLinkModel(LinkParameters())
    preset = MPCSettings.from_yaml(config_path("mpc_test1"))
    backends = sorted(BACKENDS) if args.all_backends else [args.backend or preset.qp_backend]
    d, xs, z0 = _trajectory(model, args.steps)
    ref = lambda q: model.outputs(model.equilibrium(q).x)
    for backend in backends:
        settings = preset.replace(qp_backend=backend)
        con = time_steps(d, settings, ref, xs, z0, args.repeats, "step")
        unc = time_steps(d, settings, ref, xs, z0, args.repeats, "step_unconstrained")
        walls = offline_test1(args.offline_runs, settings) if args.offline_runs > 0 else np.array([np.nan])
        its = con["iterations"][con["iterations"] > 0]
        its = its if its.size else np.zeros(1)
        if args.json:
            print(json.dumps({
                "backend": backend, "states": len(xs), "repeats": args.repeats,
                **({"daqp_path": "model" if args.daqp_model else "c_api"}
                   if backend == "daqp" else {}),
                "constrained_steps": con["constrained_steps"],
                "constrained_step_p50_us": round(con["osqp_median_us"], 2),
                "constrained_step_p99_us": round(con["osqp_p99_us"], 2),
                "constrained_step_max_us": round(con["osqp_max_us"], 2),
                "step_p50_us": round(con["median_us"], 2), "step_p99_us": round(con["p99_us"], 2),
                "unconstrained_step_p50_us": round(unc["median_us"], 2),
                "unconstrained_step_p99_us": round(unc["p99_us"], 2),
                "constrained_p99_over_unconstrained_p99": round(con["osqp_p99_us"] / unc["p99_us"], 2),
                "constrained_step_cpu_p50_us": round(con["osqp_cpu_p50_us"], 2),
                "constrained_step_cpu_p99_us": round(con["osqp_cpu_p99_us"], 2),
                "unconstrained_step_cpu_p99_us": round(unc["cpu_p99_us"], 2),
                "cpu_ratio_p99": round(con["osqp_cpu_p99_us"] / unc["cpu_p99_us"], 2),
                "shortcut_pct": round(con["shortcut_pct"], 1),
                "iterations_p50": float(np.percentile(its, 50)),
                "iterations_p99": float(np.percentile(its, 99)), "iterations_max": int(its.max()),
                "qp_failures": con["qp_failures"], "uncertified": con["uncertified"],
                "offline_test1_wall_s_median": round(float(np.median(walls)), 3),
                "offline_test1_wall_s_max": round(float(np.max(walls)), 3),
            }), flush=True)
            continue
        print(f"back-end {backend}: Hp={settings.prediction_horizon} Hc={settings.control_horizon} "
              f"output constraints every {settings.output_constraint_stride} steps, "
              f"max_iter={settings.solver_max_iter} eps={settings.solver_eps_abs}, states {len(xs)}")
        for label, r in (("constrained MPC step", con), ("unconstrained closed form", unc)):
            print(f"{label:28s} median {r['median_us']:8.1f} us   p99 {r['p99_us']:8.1f} us "
                  f"(median of {args.repeats} runs; worst run: median {r['worst_median_us']:.1f}, "
                  f"p99 {r['worst_p99_us']:.1f})")
        print(f"{'':28s} iterations p50 {np.percentile(its, 50):.0f} p99 {np.percentile(its, 99):.0f} "
              f"max {its.max()}; no solver call in {con['shortcut_pct']:.1f} % of the steps\n"
              f"{'':28s} steps that called the solver: median {con['osqp_median_us']:.1f} us, "
              f"p99 {con['osqp_p99_us']:.1f} us, max {con['osqp_max_us']:.1f} us; failures "
              f"{con['qp_failures']}, uncertified {con['uncertified']}")
        print(f"offline Test 1, 10 s at 1 ms (rig + observer + MPC), {args.offline_runs} runs: "
              f"median {np.median(walls):.2f} s, min {walls.min():.2f} s, max {walls.max():.2f} s wall")
        if args.sweep:
            sweep(d, settings, ref, xs, z0, args.sweep_repeats)
    if args.json:
        return
    try:
        import cvxpy as cp
        settings = preset
        mpc = IncrementalMPC(d, settings, reference=ref)
        mpc.reset(z0)
        s, hc = settings, settings.control_horizon
        v = cp.Variable(hc + 2)
        qp, lp, up = cp.Parameter(hc + 2), cp.Parameter(mpc._A_con.shape[0]), cp.Parameter(mpc._A_con.shape[0])
        P = mpc._P
        big = 1e9
        prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(v, cp.psd_wrap(P)) + qp @ v),
                          [mpc._A_con @ v >= lp, mpc._A_con @ v <= up])
        times = []
        for x in xs[: args.cvxpy_steps]:
            t0 = time.perf_counter()
            mpc.step(x, math.radians(-10))  # fills the same q, l, u
            qp.value = mpc._q; lp.value = np.maximum(mpc._l, -big); up.value = np.minimum(mpc._u, big)
            prob.solve(solver=cp.OSQP, warm_start=True)
            times.append(time.perf_counter() - t0)
        t = np.array(times) * 1e6
        print(f"{'cvxpy (OSQP backend)':28s} median {np.median(t):8.1f} us   p99 {np.percentile(t, 99):8.1f} us"
              f"   ({args.cvxpy_steps} steps, includes our step)")
    except Exception as exc:  # cvxpy missing or failing: say so, the rest still counts
        print(f"cvxpy: not measured ({exc})")


if __name__ == "__main__":
    main()
