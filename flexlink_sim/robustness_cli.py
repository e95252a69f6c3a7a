"""``flexlink-robustness``: the linear robustness check of a controller preset, no simulation.

With no constraint active, the controller and its Kalman observer are one LTI controller; this
closes it around the linearisation of plant links that differ from its model and prints the
closed-loop eigenvalues (spectral radius, least-damped mode) and the gain, phase and disk
margins at the plant input (the loop broken at the torque). What it cannot see (saturation,
quantisation, active constraints) is in docs/control.md, "Linear robustness check".

Examples::

    flexlink-robustness --controller mpc --settings mpc_robust \\
        --uncertainty config/uncertainty_default.yaml --draws 200
    flexlink-robustness --controller mpc --settings mpc_test1 --params plant.yaml

Exit code 0 when every plant gives a stable loop with a positive disk margin, 1 when one does
not, 2 on bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

__all__ = ["main", "analyze_set"]


def analyze_set(controller: str, settings, model_params, plants, *, kalman_settings=None,
                period: float = 1e-3, linearization_angle: float = 0.0,
                plant_angles=(0.0,)) -> list[dict]:
    """Analysis of one controller (built on ``model_params``) on each ``(label, LinkParameters)``
    of ``plants``, linearised at each angle [rad] of ``plant_angles``; one row per pair."""
    from flexlink_control.robustness import analyze_loop, controller_system, link_plant
    from flexlink_model import FlexibleLinkModel
    K = controller_system(controller, FlexibleLinkModel(model_params), settings, kalman_settings,
                          period, linearization_angle)
    rows = []
    for label, params in plants:
        for angle in plant_angles:
            a = analyze_loop(link_plant(params, period, angle), K)
            rows.append({"plant": label, "plant_angle_deg": math.degrees(angle), **a.to_dict()})
    return rows


#: Short names of the usual uncertain parameters, for the plant labels.
_SHORT = {"flexural_stiffness": "EJ", "hub_inertia": "Jh", "rayleigh_alpha": "alpha",
          "rayleigh_beta": "beta"}


def _fmt(v, spec=".3g"):
    return "-" if v is None else format(v, spec)


def _summary(rows: list[dict]) -> dict:
    def worst(key, fn):
        vals = [r for r in rows if r[key] is not None]
        return fn(vals, key=lambda r: r[key]) if vals else None
    radius = worst("spectral_radius", max)
    disk = worst("disk_margin", min)
    out = {"plants": len(rows), "unstable": [r["plant"] for r in rows if not r["stable"]],
           "max_spectral_radius": radius["spectral_radius"], "at": radius["plant"],
           "min_disk_margin": disk["disk_margin"], "min_disk_margin_at": disk["plant"]}
    for key, fn in (("gain_margin_upper", min), ("gain_margin_lower", max),
                    ("phase_margin_deg", min)):
        r = worst(key, fn)
        out[key] = None if r is None else r[key]
        out[key + "_at"] = None if r is None else r["plant"]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="flexlink-robustness",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--controller", choices=["mpc", "lq"], default="mpc")
    parser.add_argument("--settings", help="controller preset in config/ or a YAML path "
                        "(default: the controller's default preset)")
    parser.add_argument("--kalman-settings", help="observer preset or YAML path (default: kalman)")
    parser.add_argument("--model-params", help="link file of the observer's and controller's "
                        "model (default: Table I)")
    parser.add_argument("--params", nargs="+", default=[], metavar="PLANT",
                        help="link files of plants to check (the model itself is always checked)")
    parser.add_argument("--uncertainty", help="uncertainty YAML: its corners and --draws random "
                        "plants around the model, the model held at its nominal")
    parser.add_argument("--draws", type=int, default=200, help="random plants (with --uncertainty)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the draws")
    parser.add_argument("--period", type=float, default=1e-3, help="control period [s]")
    parser.add_argument("--linearization-angle", type=float, default=0.0,
                        help="angle [deg] the controller's model is linearised at")
    parser.add_argument("--plant-angles", type=float, nargs="+", default=[0.0], metavar="DEG",
                        help="hub angles [deg] the plants are linearised at (gravity changes "
                             "the loop with the angle; default 0)")
    parser.add_argument("--json", dest="json_path", help="write every row and the summary here")
    parser.add_argument("--all", action="store_true", help="print every plant, not only the "
                        "model, the plants given, the unstable ones and the worst")
    args = parser.parse_args(argv)
    from flexlink_model import ParameterError, link_parameters

    from .sweeps import corner_parameters, load_uncertainty, relative_change, sample_parameters
    try:
        if args.draws < 0:
            raise ValueError(f"--draws must be >= 0, got {args.draws}")
        if (args.draws != 200 or args.seed != 0) and not args.uncertainty:
            raise ValueError("--draws and --seed need --uncertainty")
        if not (math.isfinite(args.period) and 0 < args.period <= 0.1):
            raise ValueError(f"--period must be in (0, 0.1] s, got {args.period}")
        model = link_parameters(args.model_params)
        plants = [("model", model)] + [(p, link_parameters(p)) for p in args.params]
        if args.uncertainty:
            unc = load_uncertainty(args.uncertainty)
            names = sorted(unc)

            def label(kind, p):
                change = relative_change(model, p, names).items()
                return kind + " (" + ", ".join(f"{_SHORT.get(k, k)} {v:+.1%}"
                                               for k, v in change) + ")"
            plants += [(label(f"corner-{j}", p), p)
                       for j, p in enumerate(corner_parameters(model, unc))]
            if args.draws:
                plants += [(label(f"draw-{i}", p), p) for i, p in
                           enumerate(sample_parameters(model, unc, args.draws, seed=args.seed))]
        rows = analyze_set(args.controller, args.settings, model, plants,
                           kalman_settings=args.kalman_settings, period=args.period,
                           linearization_angle=math.radians(args.linearization_angle),
                           plant_angles=[math.radians(a) for a in args.plant_angles])
    except (ValueError, ParameterError, OSError) as exc:
        print(f"flexlink-robustness: error: {exc}", file=sys.stderr)
        return 2
    summary = _summary(rows)
    given = {"model", *args.params}
    shown = [r for r in rows if args.all or r["plant"] in given or not r["stable"]
             or r["plant"] in (summary["at"], summary["min_disk_margin_at"])]
    print(f"{args.controller} {args.settings or '(default preset)'} on model "
          f"{args.model_params or 'Table I'}:")
    print(f"{'plant':58s} {'angle':>6s} {'stable':>6s} {'radius':>8s} {'least damped':>17s} "
          f"{'GM up':>6s} {'GM low':>6s} {'PM deg':>6s} {'disk':>6s} {'disk GM':>7s} {'disk PM':>7s}")
    for r in shown:
        print(f"{r['plant'][:58]:58s} {r['plant_angle_deg']:6.1f} {str(r['stable']):>6s} "
              f"{r['spectral_radius']:8.5f} {r['least_damped_hz']:6.1f} Hz z {r['least_damped_ratio']:6.4f} "
              f"{_fmt(r['gain_margin_upper'])!s:>6s} {_fmt(r['gain_margin_lower'])!s:>6s} "
              f"{_fmt(r['phase_margin_deg'], '.1f')!s:>6s} {r['disk_margin']:6.3f} "
              f"{_fmt(r['disk_gain_margin'])!s:>7s} {r['disk_phase_margin_deg']:7.1f}")
    print(f"{summary['plants']} plant(s): {len(summary['unstable'])} unstable; max spectral radius "
          f"{summary['max_spectral_radius']:.5f}; min disk margin {summary['min_disk_margin']:.3f} "
          f"({summary['min_disk_margin_at']}); min upper gain margin "
          f"{_fmt(summary['gain_margin_upper'])}; max lower gain margin "
          f"{_fmt(summary['gain_margin_lower'])}; min phase margin "
          f"{_fmt(summary['phase_margin_deg'], '.1f')} deg")
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps(
            {"command": "flexlink-robustness " + " ".join(sys.argv[1:] if argv is None else argv),
             "summary": summary, "rows": rows}, indent=2) + "\n")
    ok = not summary["unstable"] and summary["min_disk_margin"] > 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
