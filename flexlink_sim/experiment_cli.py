"""``flexlink-experiment``: run a scenario closed loop offline, write metrics JSON and plots.

Example::

    flexlink-experiment --scenario test1 --json out/test1.json --plot out/test1.png
    flexlink-experiment --scenario lq-vs-mpc --json out/cmp.json --plot out/cmp.png --tune-lq
    flexlink-experiment --scenario test1 --params my_link.yaml --model-params nominal.yaml
    flexlink-experiment --scenario test1 --monte-carlo 20 --uncertainty unc.yaml --json mc.json
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from flexlink_control.construction import CONTROLLERS, ESTIMATORS
from flexlink_control.metrics import DETECTION_BAND_VOLTS, oscillation_headline
from flexlink_control.scenarios import PRESETS, get_scenario
from flexlink_model import FlexibleLinkModel
from flexlink_model.parameters import link_parameters

from flexlink_control.run_data import RunData

from .experiment import OfflineLoopError, load_lq_settings, run_closed_loop, tune_lq_rise_time
from .rig import SimulationDiverged

__all__ = ["main", "plot_runs"]


def plot_runs(runs: dict[str, RunData], path: str | Path, title: str, gauge_gain: float) -> None:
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
        axes[0].plot(r.t, np.degrees(r.q_true), color=c, label=f"{name.upper()} hub angle")
        axes[1].plot(r.t, r.strain * gauge_gain, color=c, alpha=0.35, lw=0.7,
                     label=f"{name.upper()} measured")
        est = (r.strain_estimate - r.strain_estimate[0]) * gauge_gain  # same bias removal as the gauge
        axes[1].plot(r.t, est, color=c, lw=1.2, label=f"{name.upper()} estimated")
        axes[2].plot(r.t, r.torque, color=c, label=f"{name.upper()} torque")
    for sign in (-1, 1):
        axes[1].axhline(sign * DETECTION_BAND_VOLTS, color="grey", ls=":", lw=1,
                        label=f"vibration band ±{DETECTION_BAND_VOLTS * 1e3:g} mV"
                        if sign > 0 else None)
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
    """``value`` with non-finite floats as None, through the lists and dicts of ``steps``."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _animate(runs: dict[str, RunData], path: Path, title: str) -> None:
    """One animation per run, of its true states (flexlink_bringup.animation)."""
    from .link_animation import AnimationInput, write_animation
    from flexlink_model import LinkParameters
    for name, r in runs.items():
        out = path if len(runs) == 1 else path.with_name(f"{path.stem}_{name}{path.suffix}")
        changes = np.flatnonzero(np.diff(r.q_ref)) + 1
        ref_idx = np.concatenate([[0], changes])
        data = AnimationInput(r.t, r.states, r.t, r.position, r.t[ref_idx], r.q_ref[ref_idx],
                              title=title.format(controller=name))
        info = write_animation(out, LinkParameters(), data)
        print(f"{name}: animation {info['path']}: {info['frames']} frames, deflection "
              f"x{info['magnification']:g}, {info['bytes'] / 1e6:.1f} MB", file=sys.stderr)


def _settings_dest(controller: str) -> str:
    """The argparse destination of ``--<controller>-settings`` (and its report key)."""
    return f"{controller.replace('-', '_')}_settings"


def _settings_given(args) -> dict:
    """Each registered controller's ``--<name>-settings`` (None where not given)."""
    return {name: getattr(args, _settings_dest(name)) for name in CONTROLLERS}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="flexlink-experiment", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", required=True,
                        help=f"preset ({', '.join(sorted(PRESETS))}) or a .yaml/.json steps file")
    parser.add_argument("--json", dest="json_path", help="write the metrics JSON here")
    parser.add_argument("--plot", help="write the PNG plot here")
    parser.add_argument("--controllers", nargs="+", choices=sorted(CONTROLLERS),
                        help="override the scenario's controllers")
    parser.add_argument("--estimator", choices=sorted(ESTIMATORS), default="kalman",
                        help="; ".join(f"{k}: {v.description}" for k, v in ESTIMATORS.items()))
    # One settings flag per registered controller (--mpc-settings, --lq-settings, ...): a new
    # entry in CONTROLLERS gets its flag without an edit here.
    for name, kind in CONTROLLERS.items():
        parser.add_argument(f"--{name}-settings", dest=_settings_dest(name),
                            help=f"{name} settings: a preset name in config/ or a YAML path "
                            f"(default: the scenario's, else {kind.default_settings or 'the defaults'})")
    parser.add_argument("--duration", type=float, help="override the scenario duration [s]")
    parser.add_argument("--params", help="link parameter YAML of the plant, and (unless "
                        "--model-params is given) of the observer's and controllers' model "
                        "(default: Table I, config/link_table1.yaml)")
    parser.add_argument("--model-params", help="link parameter YAML of the observer's and "
                        "controllers' model only, when it differs from the plant (model mismatch)")
    parser.add_argument("--tune-lq", action="store_true",
                        help="scale the LQ's weights Q_y and Q_w by one common factor (R and the "
                        "ratios between them fixed: a zero weight stays zero) until its rise "
                        "time equals the MPC's")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--animate", metavar="FILE",
                        help="write an animation of each run (FILE.gif, or .mp4 with ffmpeg; "
                             "with several controllers the name gets _mpc / _lq)")
    # -- Monte Carlo robustness check (flexlink_sim.sweeps) --
    mc = parser.add_argument_group("Monte Carlo robustness check")
    mc.add_argument("--monte-carlo", type=int, metavar="N",
                    help="run N closed loops per controller on plants drawn from --uncertainty "
                         "around --params; the observer's and controllers' model stays at "
                         "--model-params (default: the --params link itself), so each run has "
                         "model error. Exit code 1 when a run diverges or oscillates")
    mc.add_argument("--uncertainty", metavar="FILE",
                    help="YAML of relative intervals per link parameter (see docs/your-rig.md)")
    mc.add_argument("--corners", action="store_true",
                    help="also run the 2^k corners of the --uncertainty intervals")
    mc.add_argument("--scheduler", metavar="ADDRESS",
                    help="run the sweep on this Dask scheduler (tcp://host:8786) instead of a "
                         "local process pool")
    mc.add_argument("--workers", type=int, help="processes of the local pool (default: CPUs)")
    mc.add_argument("--seed", type=int, default=0, help="seed of the parameter draws and noise")
    args = parser.parse_args(argv)
    if (args.monte_carlo is not None or args.uncertainty or args.scheduler or args.workers
            or args.corners):
        return _monte_carlo(args, argv)
    try:
        scenario = get_scenario(args.scenario)
        controllers = args.controllers or list(scenario.controllers)
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > scenario.steps[-1][0]):
            raise ValueError(f"--duration must be > the last step time {scenario.steps[-1][0]} s")
        if args.tune_lq and not {"mpc", "lq"} <= set(controllers):
            raise ValueError(f"--tune-lq tunes the LQ to the MPC's rise time: it needs both mpc "
                             f"and lq in the controllers, got {controllers}")
        plant_params = link_parameters(args.params)
        plant = FlexibleLinkModel(plant_params)
        controller_model = (FlexibleLinkModel(link_parameters(args.model_params))
                            if args.model_params else None)
        common = dict(estimator=args.estimator, duration_s=args.duration, progress=not args.no_progress,
                      model=plant, controller_model=controller_model)
        given = _settings_given(args)
        runs: dict[str, RunData] = {}
        # A controller's run that fails (the plant diverged, the loop could not answer) is
        # that controller's result: the others' runs go on and are kept.
        failed: dict[str, str] = {}
        # --tune-lq tunes the LQ to the MPC's rise time: the MPC runs first then.
        for name in sorted(controllers, key=lambda c: args.tune_lq and c == "lq"):
            settings = given.get(name)
            try:
                if args.tune_lq and name == "lq":
                    if "mpc" in failed:
                        failed[name] = ("not run: --tune-lq tunes the LQ to the MPC's rise time, "
                                        "and the MPC's run failed")
                        continue
                    if runs["mpc"].metrics["rise_time_s"] is None:
                        raise ValueError("--tune-lq: the MPC's response has no rise time to tune "
                                         "to (a step is zero or never reached 90 %)")
                    settings, rise = tune_lq_rise_time(
                        runs["mpc"].metrics["rise_time_s"], scenario, load_lq_settings(settings),
                        estimator=args.estimator, duration_s=args.duration, model=plant,
                        controller_model=controller_model)
                    print(f"LQ tuned to rise time {rise:.3f} s: {settings.to_dict()}",
                          file=sys.stderr)
                runs[name] = run_closed_loop(scenario, name, settings=settings, **common)
            except (SimulationDiverged, OfflineLoopError, FloatingPointError) as exc:
                failed[name] = f"{type(exc).__name__}: {exc}"
                print(f"{name}: FAILED: {failed[name]}", file=sys.stderr)
    except (ValueError, OSError) as exc:
        print(f"flexlink-experiment: error: {exc}", file=sys.stderr)
        return 2
    metrics = {name: ({"failed": True, "error": failed[name]} if name in failed
                      else {"failed": False, **_jsonable(runs[name].metrics)})
               for name in controllers}
    text = json.dumps(metrics, indent=2)
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(text + "\n", encoding="utf-8")
    else:
        print(text)
    what = f"estimator {args.estimator}, plant simulated offline"
    if args.plot and runs:
        plot_runs(runs, args.plot, f"scenario {scenario.name}: controller "
                  f"{', '.join(runs)}, {what}", plant_params.strain_gauge_gain)
    if args.animate and runs:
        try:
            _animate(runs, Path(args.animate), f"scenario {scenario.name}: controller "
                     f"{{controller}}, {what}")
        except ValueError as exc:
            print(f"flexlink-experiment: error: {exc}", file=sys.stderr)
            return 2
    for name, r in runs.items():
        m = r.metrics
        print(f"{name}: rise {m['rise_time_s']} s, overshoot {m['overshoot_pct']:.2f} %, settling "
              f"{m['settling_time_s']} s, sse {m['steady_state_error_deg']:.4f} deg measured / "
              f"{m['steady_state_error_true_deg']:.4f} deg true (encoder floor "
              f"{m['encoder_resolution_floor_deg']:.5f} deg), vibration settled "
              f"{m['vibration_settling_time_s']} s measured / {m['vibration_settling_time_true_s']} s "
              f"noise-free, {len(m['steps'])} step(s)"
              f"{', LEFT THE HUB RANGE' if m['range_exceeded'] else ''}, wall {r.wall_time_s:.2f} s",
              file=sys.stderr)
        if m["oscillating"]:
            print(f"{name}: {oscillation_headline(m)}", file=sys.stderr)
    if failed:
        print(f"flexlink-experiment: {len(failed)} of {len(controllers)} controller run(s) "
              f"failed: {', '.join(sorted(failed))} (the JSON has each one's reason)",
              file=sys.stderr)
    return 1 if failed or any(r.metrics["oscillating"] for r in runs.values()) else 0


def _monte_carlo(args, argv) -> int:
    """--monte-carlo N --uncertainty FILE: N seeded runs per controller, summary JSON."""
    from flexlink_model import link_parameters

    from .sweeps import (RunSpec, corner_parameters, load_uncertainty, relative_change,
                         run_sweep, sample_parameters, summarize)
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
        if args.estimator != "kalman":
            raise ValueError("--monte-carlo runs the stationary Kalman filter only "
                             "(--estimator kalman)")
        nominal = link_parameters(args.params)
        # The plant is drawn; the controllers' model is fixed: the runs test model error.
        model = link_parameters(args.model_params) if args.model_params else nominal
        uncertainty = load_uncertainty(args.uncertainty)
        links = sample_parameters(nominal, uncertainty, args.monte_carlo, seed=args.seed)
        labels = list(range(len(links)))
        if args.corners:
            corners = corner_parameters(nominal, uncertainty)
            links += corners
            labels += [f"corner-{j}" for j in range(len(corners))]
        controllers = args.controllers or list(scenario.controllers)
        given = _settings_given(args)
        specs = [RunSpec(scenario, c, link=p.to_dict(), model_link=model.to_dict(),
                         settings=given.get(c), seed=args.seed + i, duration_s=args.duration,
                         tag={"sample": labels[i],
                              "draw": relative_change(nominal, p, sorted(uncertainty))})
                 for c in controllers for i, p in enumerate(links)]
        # The corners first (each keeps its seed): the worst cases come first, so a sweep cut
        # short (Ctrl-C keeps what completed) has them.
        specs.sort(key=lambda s: not str(s.tag["sample"]).startswith("corner"))
        done, started = [], time.perf_counter()
        # Ctrl-C ends the sweep even when this process inherited SIGINT ignored (a background
        # job of a script): as the bring-up and the nodes, it handles SIGINT itself.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            result = run_sweep(specs, scheduler=args.scheduler, workers=args.workers,
                               progress=not args.no_progress, label="monte-carlo",
                               on_outcome=done.append)
            interrupted = False
        except KeyboardInterrupt:     # Ctrl-C: keep (and write) the runs that completed
            from .sweeps import SweepResult
            result = SweepResult(sorted(done, key=lambda o: o.index),
                                 time.perf_counter() - started, "dask" if args.scheduler else "local")
            interrupted = True
    except (ValueError, OSError) as exc:
        print(f"flexlink-experiment: error: {exc}", file=sys.stderr)
        return 2
    report = {"engine": result.engine, "runs_per_second": result.runs_per_second,
              "wall_time_s": result.wall_time_s, "seed": args.seed, "samples": args.monte_carlo,
              "plant_nominal": args.params or "Table I",
              "model": args.model_params or args.params or "Table I",
              # what every run's observer and controller were built on (the plants are drawn)
              "model_link": model.to_dict(),
              **{_settings_dest(name): (_settings_given(args)[name] or scenario.settings_for(name)
                                        or kind.default_settings)
                 for name, kind in CONTROLLERS.items()},
              "command": "flexlink-experiment " + " ".join(sys.argv[1:] if argv is None else argv),
              "interrupted": interrupted, "runs_completed": len(result.outcomes)}
    for c in controllers:
        outs = [o for o in result.outcomes if specs[o.index].controller == c]
        report[c] = summarize(outs)
        report[c]["runs_detail"] = [{"sample": o.tag.get("sample"), "draw": o.tag.get("draw"),
                                     "plant_link": specs[o.index].link,
                                     "error": o.error, "digest": o.digest,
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
        print(f"{c}: {r['runs']} runs, {r['failure_count']} failed ({r['failed_runs']} "
              f"diverged, {r['oscillating_runs']} oscillating); overshoot max "
              f"{r['overshoot_pct']['max']} %, settling max {r['settling_time_s']['max']} s "
              f"({r['settling_time_s']['unmet']} unsettled), QP failures max "
              f"{r['qp_failures']['max']}", file=sys.stderr)
        for f in r["failures"]:
            draw = ", ".join(f"{k} {v:+.1%}" for k, v in f["draw"].items())
            print(f"  FAILED sample {f['sample']} ({draw}): {f['reason']}", file=sys.stderr)
    if interrupted:
        print(f"interrupted: {len(result.outcomes)} of {len(specs)} runs completed, kept in the "
              "summary", file=sys.stderr)
        return 130
    print(f"{len(specs)} runs on {result.engine} in {result.wall_time_s:.1f} s: "
          f"{result.runs_per_second:.2f} runs/s", file=sys.stderr)
    return 1 if any(report[c]["failure_count"] for c in controllers) else 0


if __name__ == "__main__":
    sys.exit(main())
