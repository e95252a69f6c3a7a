"""``flexlink-tune``: search MPC (or LQ) weights for a spec on a link, robust over uncertainty.

Example::

    flexlink-tune --params my_link.yaml --spec spec.yaml --output my_mpc.yaml \\
        --uncertainty config/uncertainty_default.yaml --samples 4 --plot tradeoff.png
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from .tune import CANDIDATE_GRIDS

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="flexlink-tune", description=__doc__.splitlines()[0])
    parser.add_argument("--params", help="link file of the plant; the links drawn with "
                        "--uncertainty are around it (default: Table I)")
    parser.add_argument("--model-params", help="link file of the observer's and controller's "
                        "model, when it differs from --params (default: --params); the drawn "
                        "plants always differ from it")
    parser.add_argument("--spec", required=True, help="YAML of bounds: rise_time_s_max, "
                        "overshoot_pct_max, settling_time_s_max, vibration_settling_time_s_max")
    parser.add_argument("--output", required=True, help="write the chosen preset YAML here")
    parser.add_argument("--controller", choices=sorted(CANDIDATE_GRIDS), default="mpc")
    parser.add_argument("--base", help="preset the search starts from (default: the controller's "
                        "default preset: mpc_robust / lq)")
    parser.add_argument("--scenario", default="lq-vs-mpc", help="scenario preset or file")
    parser.add_argument("--duration", type=float, help="override the scenario duration [s]")
    parser.add_argument("--angle-scales", type=float, nargs="+", default=[0.5, 1.0, 2.0],
                        help="factors on the angle weight (LQ: and on the integral weight)")
    parser.add_argument("--vibration-scales", type=float, nargs="+", default=[0.5, 1.0, 2.0],
                        help="factors on the base preset's Q(u_mid) (LQ: 0 drops it)")
    parser.add_argument("--horizons", type=int, nargs="+", default=[200, 400],
                        help="MPC prediction horizons Hp to try")
    parser.add_argument("--uncertainty", help="uncertainty YAML (as for --monte-carlo)")
    parser.add_argument("--samples", type=int, default=0, help="uncertain links per candidate")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scheduler", help="Dask scheduler address (default: local pool)")
    parser.add_argument("--workers", type=int, help="processes of the local pool")
    parser.add_argument("--plot", help="PNG of the trade-off and its Pareto front")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    from flexlink_model import ParameterError, link_parameters

    from flexlink_control.construction import load_controller_settings
    from flexlink_control.scenarios import get_scenario
    from .sweeps import load_uncertainty
    from .tune import candidates, load_spec, plot_tradeoff, tune
    try:
        link = link_parameters(args.params)
        model = link_parameters(args.model_params) if args.model_params else None
        spec = load_spec(args.spec)
        scenario = get_scenario(args.scenario)
        base = load_controller_settings(args.controller, args.base).to_dict()
        cands = candidates(args.controller, base, args.angle_scales, args.vibration_scales,
                           args.horizons)
        unc = load_uncertainty(args.uncertainty) if args.uncertainty else None
        result = tune(args.controller, link, spec, scenario, cands, uncertainty=unc,
                      samples=args.samples, seed=args.seed, scheduler=args.scheduler,
                      workers=args.workers, duration_s=args.duration,
                      progress=not args.no_progress, model=model)
    except (ValueError, ParameterError, OSError) as exc:
        print(f"flexlink-tune: error: {exc}", file=sys.stderr)
        return 2
    for i, (c, w, b) in enumerate(zip(result.candidates, result.worst, result.broken)):
        mark = "*" if i == result.chosen else ("P" if i in result.front else " ")
        knobs = {k: c[k] for k in ("q_weights", "prediction_horizon", "integral_weight") if k in c}
        print(f"{mark} {i:3d} {knobs}: settling {w.get('settling_time_s')}, vibration "
              f"{w.get('vibration_settling_time_s')}, overshoot {w.get('overshoot_pct')} "
              f"{'meets the spec' if not b else '; '.join(b)}", file=sys.stderr)
    print(f"{len(result.candidates)} candidates on {result.engine}: "
          f"{result.runs_per_second:.2f} runs/s", file=sys.stderr)
    if args.plot:
        plot_tradeoff(result, args.plot, f"scenario {scenario.name}: controller "
                      f"{args.controller}, plant {args.params or 'Table I'} (simulated)"
                      + (f", {args.samples} uncertain links" if args.samples else ""), spec)
    if result.chosen is None:
        print("flexlink-tune: no candidate meets the spec in its worst case; no preset written",
              file=sys.stderr)
        return 1
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(yaml.safe_dump(result.candidates[result.chosen], sort_keys=False))
    print(f"wrote {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
