"""``flexlink-identify``: fit a link to recorded runs (output error on the nonlinear model).

Example::

    flexlink-identify out/id/00-decay out/id/01-chirp --held-out out/id/02-prbs \\
        --params config/link_table1.yaml --json out/id.json --output out/my_link.yaml --plot out/id

The bags are those of the ``identify`` runs (``flexlink-identify-runs`` offline, or the same
experiments recorded on the rig); the last bag is held out for validation unless
``--held-out`` names others. The geometry and mass per length come from ``--params`` and are
not fitted.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

__all__ = ["main", "main_runs"]


def _plot(result, recs, out_dir: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .identify import simulate_recording
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, r in enumerate(recs):
        q, s = simulate_recording(result.params, r)
        fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        ax[0].plot(r.t, np.degrees(r.position), "k", lw=0.8, label="measured")
        ax[0].plot(r.t, np.degrees(q), "tab:blue", lw=0.8, label="identified model")
        ax[1].plot(r.t, r.strain * 1e6, "k", lw=0.5, label="measured")
        ratio, bias = result.strain_output
        ax[1].plot(r.t, (ratio * s + bias) * 1e6, "tab:blue", lw=0.6, label="identified model")
        ax[0].set_ylabel("hub angle [deg]")
        ax[1].set_ylabel("strain [microstrain]")
        ax[1].set_xlabel("t [s]")
        ax[0].set_title(str(r.meta.get("bag", f"run {i}")))
        for a in ax:
            a.grid(True, alpha=0.3)
            a.legend(fontsize=8)
        fig.tight_layout()
        p = out_dir / f"overlay-{i:02d}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(str(p))
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="flexlink-identify", description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="+", metavar="BAGDIR", help="recorded runs to fit")
    parser.add_argument("--params", required=True, metavar="NOMINAL.yaml",
                        help="link file with the measured geometry and mass; its other values "
                             "are the fit's start")
    parser.add_argument("--held-out", nargs="*", metavar="BAGDIR",
                        help="runs kept out of the fit to validate it (default: the last BAGDIR "
                             "when there are two or more; none given: no validation)")
    parser.add_argument("--json", dest="json_path", help="write the report JSON here")
    parser.add_argument("--output", metavar="LINK.yaml", help="write the identified link here")
    parser.add_argument("--plot", metavar="DIR", help="write overlay plots (PNG) here")
    parser.add_argument("--fit-tip-mass", action="store_true", help="also fit tip_mass")
    parser.add_argument("--fit-strain-gauge", action="store_true",
                        help="also fit the strain gauge's gain (written to the link) and the "
                             "bias its start-up zeroing left (reported)")
    parser.add_argument("--max-evaluations", type=int, default=60,
                        help="limit of model simulations per parameter set tried")
    args = parser.parse_args(argv)
    from flexlink_model import ParameterError, link_parameters, save_parameters

    from .identification import read_bag
    from .identify import identify
    try:
        nominal = link_parameters(args.params)
        if args.max_evaluations < 1:
            raise ValueError(f"--max-evaluations must be >= 1, got {args.max_evaluations}")
        bags = list(args.bags)
        if args.held_out is None:
            held = bags[-1:] if len(bags) >= 2 else []
            fit = bags[:-1] if len(bags) >= 2 else bags
        else:
            held, fit = list(args.held_out), bags
        fit_recs = [read_bag(b) for b in fit]
        held_recs = [read_bag(b) for b in held]
        result = identify(fit_recs, nominal, held_out=held_recs, fit_tip_mass=args.fit_tip_mass,
                          fit_strain_gauge=args.fit_strain_gauge,
                          max_nfev=args.max_evaluations)
    except (ValueError, ParameterError, OSError) as exc:
        print(f"flexlink-identify: error: {exc}", file=sys.stderr)
        return 2
    report = {"parameters": result.estimates, "fit": result.fit, "validation": result.validation,
              "modes": result.modes, "correlation": result.correlation,
              "cost": result.cost, "evaluations": result.evaluations,
              "fitted_bags": fit, "held_out_bags": held}
    if args.plot:
        report["plots"] = _plot(result, fit_recs + held_recs, Path(args.plot))
    text = json.dumps(report, indent=2, default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else v)
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(text + "\n", encoding="utf-8")
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        save_parameters(result.params, args.output)
    for name, e in result.estimates.items():
        print(f"{name:22s} {e['value']:.6g}  (95 % CI {e['ci95'][0]:.4g} .. {e['ci95'][1]:.4g}, "
              f"nominal {e['nominal']:.4g})", file=sys.stderr)
    for label, rows in (("fit", result.fit), ("held out", result.validation)):
        for r in rows:
            print(f"{label}: {r['bag']}: NRMSE hub angle {r['nrmse_q_pct']:.2f} %, strain "
                  f"{r['nrmse_strain_pct']:.2f} %", file=sys.stderr)
    print(f"strain spectrum peaks {result.modes['measured_strain_peaks_hz']} Hz; identified "
          f"model (hub free) {[round(f, 2) for f in result.modes['model_hub_free_bending_hz']]} Hz",
          file=sys.stderr)
    return 0


def main_runs(argv: list[str] | None = None) -> int:
    """``flexlink-identify-runs``: the ``identify`` preset offline on a link, one bag each."""
    parser = argparse.ArgumentParser(prog="flexlink-identify-runs",
                                     description="run the identify preset (decay, chirp, PRBS) on "
                                                 "the simulated rig and record one bag per run")
    parser.add_argument("--params", help="link file of the simulated rig (default: Table I)")
    parser.add_argument("--output", required=True, metavar="DIR", help="directory for the bags")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    args = parser.parse_args(argv)
    from flexlink_model import FlexibleLinkModel, ParameterError, link_parameters

    from .identification import run_preset
    try:
        model = FlexibleLinkModel(link_parameters(args.params))
        out = Path(args.output)
        if out.exists() and any(out.iterdir()):
            raise ValueError(f"--output {out} exists and is not empty: bags are never overwritten")
        paths = run_preset(model, out, seed=args.seed)
    except (ValueError, ParameterError, OSError) as exc:
        print(f"flexlink-identify-runs: error: {exc}", file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
