"""``flexlink-experiment``: run a scenario closed loop offline, write metrics JSON and plots.

Example::

    flexlink-experiment --scenario test1 --json out/test1.json --plot out/test1.png
    flexlink-experiment --scenario lq-vs-mpc --json out/cmp.json --plot out/cmp.png --tune-lq
    flexlink-experiment --scenario test1 --monte-carlo 20 --uncertainty unc.yaml --json mc.json
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from .experiment import DETECTION_BAND_VOLTS, RunResult, load_lq_settings, run_closed_loop, tune_lq_rise_time
from .scenarios import PRESETS, get_scenario

__all__ = ["main", "plot_runs"]


def plot_runs(runs: dict[str, RunResult], path: str | Path, title: str, gauge_gain: float) -> None:
    """Hub angle, strain (measured and estimated) and torque, one colour per controller."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    colours = {"mpc": "tab:blue", "lq": "tab:red"}
    first = next(iter(runs.values()))
    axes[0].plot(first.t, np.degrees(first.q_ref), "k--", lw=1, label="reference")
    for name, r in runs.items():
        c = colours.get(name, None)
        axes[0].plot(r.t, np.degrees(r.q), color=c, label=f"{name.upper()} hub angle")
        axes[1].plot(r.t, r.strain_measured * gauge_gain, color=c, alpha=0.35, lw=0.7,
                     label=f"{name.upper()} measured")
        est = (r.strain_estimate - r.strain_estimate[0]) * gauge_gain  # same bias removal as the gauge
        axes[1].plot(r.t, est, color=c, lw=1.2, label=f"{name.upper()} estimated")
        axes[2].plot(r.t, r.torque, color=c, label=f"{name.upper()} torque")
    for sign in (-1, 1):
        axes[1].axhline(sign * DETECTION_BAND_VOLTS + 0 * 1, color="grey", ls=":", lw=1)
    axes[0].set_ylabel("q [deg]")
    axes[1].set_ylabel("strain gauge [V]\n(bias removed)")
    axes[2].set_ylabel("torque [N m]")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0].set_title(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _jsonable(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="flexlink-experiment", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", required=True,
                        help=f"preset ({', '.join(sorted(PRESETS))}) or a .yaml/.json steps file")
    parser.add_argument("--json", dest="json_path", help="write the metrics JSON here")
    parser.add_argument("--plot", help="write the PNG plot here")
    parser.add_argument("--controllers", nargs="+", choices=["mpc", "lq"],
                        help="override the scenario's controllers")
    parser.add_argument("--estimator", choices=["steady", "ekf"], default="steady")
    parser.add_argument("--mpc-settings", help="MPC preset name in config/ or YAML path")
    parser.add_argument("--lq-settings", help="LQ preset name in config/ or YAML path")
    parser.add_argument("--duration", type=float, help="override the scenario duration [s]")
    parser.add_argument("--tune-lq", action="store_true",
                        help="search the LQ weights for the MPC's rise time (lq-vs-mpc)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    # -- Monte Carlo robustness check (flexlink_sim.sweeps) --
    mc = parser.add_argument_group("Monte Carlo robustness check")
    mc.add_argument("--monte-carlo", type=int, metavar="N",
                    help="run N closed loops per controller on links drawn from --uncertainty")
    mc.add_argument("--uncertainty", metavar="FILE",
                    help="YAML of relative intervals per link parameter (see docs/your-rig.md)")
    mc.add_argument("--scheduler", metavar="ADDRESS",
                    help="run the sweep on this Dask scheduler (tcp://host:8786) instead of a "
                         "local process pool")
    mc.add_argument("--workers", type=int, help="processes of the local pool (default: CPUs)")
    mc.add_argument("--seed", type=int, default=0, help="seed of the parameter draws and noise")
    args = parser.parse_args(argv)
    if args.monte_carlo is not None or args.uncertainty or args.scheduler or args.workers:
        return _monte_carlo(args)
    try:
        scenario = get_scenario(args.scenario)
        controllers = args.controllers or list(scenario.controllers)
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > scenario.steps[-1][0]):
            raise ValueError(f"--duration must be > the last step time {scenario.steps[-1][0]} s")
        common = dict(estimator=args.estimator, duration_s=args.duration, progress=not args.no_progress)
        runs: dict[str, RunResult] = {}
        if "mpc" in controllers:
            runs["mpc"] = run_closed_loop(scenario, "mpc", mpc_settings=args.mpc_settings, **common)
        if "lq" in controllers:
            lq = load_lq_settings(args.lq_settings)
            if args.tune_lq and "mpc" in runs and runs["mpc"].metrics["rise_time_s"]:
                lq, rise = tune_lq_rise_time(runs["mpc"].metrics["rise_time_s"], scenario, lq,
                                             estimator=args.estimator, duration_s=args.duration)
                print(f"LQ tuned to rise time {rise:.3f} s: {lq.to_dict()}", file=sys.stderr)
            runs["lq"] = run_closed_loop(scenario, "lq", lq_settings=lq, **common)
    except ValueError as exc:
        print(f"flexlink-experiment: error: {exc}", file=sys.stderr)
        return 2
    metrics = {name: {k: _jsonable(v) for k, v in r.metrics.items()} for name, r in runs.items()}
    text = json.dumps(metrics, indent=2)
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(text + "\n", encoding="utf-8")
    else:
        print(text)
    if args.plot:
        from flexlink_model import LinkParameters
        plot_runs(runs, args.plot, f"scenario {scenario.name}", LinkParameters().strain_gauge_gain)
    for name, r in runs.items():
        m = r.metrics
        print(f"{name}: rise {m['rise_time_s']} s, overshoot {m['overshoot_pct']:.2f} %, settling "
              f"{m['settling_time_s']} s, sse {m['steady_state_error_deg']:.4f} deg, vibration settled "
              f"{m['vibration_settling_time_s']} s, wall {r.wall_time_s:.2f} s", file=sys.stderr)
    return 0


def _monte_carlo(args) -> int:
    """--monte-carlo N --uncertainty FILE: N seeded runs per controller, summary JSON."""
    from flexlink_model import link_parameters

    from .sweeps import RunSpec, load_uncertainty, run_sweep, sample_parameters, summarize
    try:
        if args.monte_carlo is None or args.uncertainty is None:
            raise ValueError("--monte-carlo N and --uncertainty FILE go together (and "
                             "--scheduler, --workers, --seed only with them)")
        if args.monte_carlo < 1:
            raise ValueError(f"--monte-carlo must be >= 1, got {args.monte_carlo}")
        if args.tune_lq:
            raise ValueError("--tune-lq cannot be combined with --monte-carlo")
        if args.plot:
            raise ValueError("--plot cannot be combined with --monte-carlo (one plot per run "
                             "would be thousands); use --json for the summary")
        scenario = get_scenario(args.scenario)
        if args.estimator != "steady":
            raise ValueError("--monte-carlo runs the steady-state observer only")
        nominal = link_parameters(getattr(args, "params", None))
        links = sample_parameters(nominal, load_uncertainty(args.uncertainty), args.monte_carlo,
                                  seed=args.seed)
        controllers = args.controllers or list(scenario.controllers)
        specs = [RunSpec(scenario, c, link=p.to_dict(), mpc_settings=args.mpc_settings,
                         lq_settings=args.lq_settings, seed=args.seed + i,
                         duration_s=args.duration, tag={"sample": i})
                 for c in controllers for i, p in enumerate(links)]
        result = run_sweep(specs, scheduler=args.scheduler, workers=args.workers,
                           progress=not args.no_progress, label="monte-carlo")
    except (ValueError, OSError) as exc:
        print(f"flexlink-experiment: error: {exc}", file=sys.stderr)
        return 2
    report = {"engine": result.engine, "runs_per_second": result.runs_per_second,
              "wall_time_s": result.wall_time_s, "seed": args.seed, "samples": args.monte_carlo}
    for c in controllers:
        outs = [o for o, s in zip(result.outcomes, specs) if s.controller == c]
        report[c] = summarize(outs)
        report[c]["runs_detail"] = [{"sample": o.tag.get("sample"), "error": o.error,
                                     **{k: _jsonable(v) for k, v in o.metrics.items()}}
                                    for o in outs]
    text = json.dumps(report, indent=2, default=_jsonable)
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(text + "\n", encoding="utf-8")
    else:
        print(text)
    for c in controllers:
        r = report[c]
        print(f"{c}: {r['runs']} runs, {r['failed_runs']} failed; overshoot max "
              f"{r['overshoot_pct']['max']} %, settling max {r['settling_time_s']['max']} s "
              f"({r['settling_time_s']['unmet']} unsettled), QP failures max "
              f"{r['qp_failures']['max']}", file=sys.stderr)
    print(f"{len(specs)} runs on {result.engine} in {result.wall_time_s:.1f} s: "
          f"{result.runs_per_second:.2f} runs/s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
