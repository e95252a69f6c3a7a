"""``flexlink-tune``: search MPC (or LQ) weights for a spec on a link, robust over uncertainty.

Every candidate runs every move (``--scenario``; default Test 1, a -20 -> +20 deg step and a
0 -> 2 deg step) and is judged by its worst step. With ``--uncertainty`` the plants are drawn
from the set while the model stays at ``--model-params``, and the linear check must pass on the
nominal link, every corner and ``--linear-draws`` draws.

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


def _num(value, unit: str) -> str:
    return "never" if value is None else f"{value:.3g} {unit}"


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
    parser.add_argument("--controller", default="mpc",
                        help=f"{', '.join(sorted(CANDIDATE_GRIDS))}, or a controller from outside "
                        "the package with a candidate grid: an entry point of "
                        "flexlink.controllers or package.module:ATTRIBUTE (docs/extending.md)")
    parser.add_argument("--base", help="preset the search starts from (default: the controller's "
                        "default preset: mpc_robust / lq)")
    parser.add_argument("--scenario", nargs="+", metavar="SCENARIO",
                        help="the moves to judge on: scenario presets or files, each run by "
                        "every candidate on every plant; a candidate is as good as its worst "
                        "step (default: test1, a -20 -> +20 deg and a 0 -> 2 deg step)")
    parser.add_argument("--duration", type=float, help="override every move's duration [s]")
    parser.add_argument("--angle-scales", type=float, nargs="+", default=[0.5, 1.0, 2.0],
                        help="factors on the angle weight (LQ: and on the integral weight)")
    parser.add_argument("--vibration-scales", type=float, nargs="+", default=[0.5, 1.0, 2.0],
                        help="factors on the base preset's Q(u_mid) (LQ: 0 drops it)")
    parser.add_argument("--horizons", type=int, nargs="+", default=[200, 400],
                        help="MPC prediction horizons Hp to try")
    parser.add_argument("--uncertainty", help="uncertainty YAML (as for --monte-carlo)")
    parser.add_argument("--samples", type=int, default=0, help="uncertain links per candidate "
                        "(simulated on every move)")
    parser.add_argument("--corners", action="store_true", help="also simulate the 2^k corners "
                        "of --uncertainty (the linear check covers them always)")
    parser.add_argument("--linear-draws", type=int, default=100, help="drawn plants of the "
                        "linear check with --uncertainty (the first --samples of them are also "
                        "simulated; default 100)")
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
        moves = [get_scenario(name) for name in args.scenario] if args.scenario else None
        base = load_controller_settings(args.controller, args.base).to_dict()
        cands = candidates(args.controller, base, args.angle_scales, args.vibration_scales,
                           args.horizons)
        unc = load_uncertainty(args.uncertainty) if args.uncertainty else None
        result = tune(args.controller, link, spec, moves, cands, uncertainty=unc,
                      samples=args.samples, seed=args.seed, scheduler=args.scheduler,
                      workers=args.workers, duration_s=args.duration,
                      progress=not args.no_progress, model=model, corners=args.corners,
                      linear_draws=args.linear_draws if unc else 0)
    except (ValueError, ParameterError, OSError) as exc:
        print(f"flexlink-tune: error: {exc}", file=sys.stderr)
        return 2
    from flexlink_control.robustness import LINEAR_FORMS
    from .tune import NO_LINEAR_CHECK
    linear = (f"linear check on {result.linear_plants} plants" if args.controller in LINEAR_FORMS
              else NO_LINEAR_CHECK.format(controller=args.controller))
    print(f"worst step of each candidate over the moves {', '.join(result.moves)} and every "
          f"simulated plant; {linear}", file=sys.stderr)
    for i, (c, w, b) in enumerate(zip(result.candidates, result.worst, result.broken)):
        mark = "*" if i == result.chosen else ("P" if i in result.front else " ")
        knobs = {k: c[k] for k in ("q_weights", "prediction_horizon", "integral_weight") if k in c}
        print(f"{mark} {i:3d} {knobs}: rise {_num(w.get('rise_time_s'), 's')}, overshoot "
              f"{_num(w.get('overshoot_pct'), '%')}, settling "
              f"{_num(w.get('settling_time_s'), 's')}, vibration "
              f"{_num(w.get('vibration_settling_time_s'), 's')}: "
              f"{'meets the spec' if not b else '; '.join(b)}", file=sys.stderr)
    print(f"{len(result.candidates)} candidates on {result.engine}: "
          f"{result.runs_per_second:.2f} runs/s", file=sys.stderr)
    if args.plot:
        plot_tradeoff(result, args.plot, f"moves {', '.join(result.moves)}: controller "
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
