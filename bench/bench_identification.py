"""The CPU of one identification fit, two (or more) checkouts paired: the ratio on a loaded machine.

Each checkout gets one worker process (its own code on ``PYTHONPATH``, the same venv) that
records the ``identify`` preset on the heavier-hub rig of test/sim/test_identification.py
(noise seeds 20-22; the fit from Table I's file) or, with ``--rig glass-fibre``, on the
glass-fibre link of test/sim/test_identification_quality.py (seeds 0-2; the fit from its
measured file, config/link_glass_fibre.yaml), warms up (imports, numba cache, one
one-evaluation fit), then runs one fit per request: ``identify`` with ``--max-evaluations``
per stage, the leave-one-out validation on (``--cross-evaluations`` each; 0: off), as
``flexlink-identify`` runs it (its defaults: 60 and 60).
The workers take turns, the order alternating from pair to pair, and report the fit's CPU
time (``time.process_time``: every thread of the process), the samples it simulated (every
``simulate_recording`` call counted: the fit's work, which the load does not change) and its
estimates, so the bench also says how far each checkout's estimates lie from the reference's,
in units of the reference's own standard deviation (0 when the fits agree to the last digit).

    .venv/bin/python bench/bench_identification.py [--pairs N] [--max-evaluations N]
        [--cross-evaluations N] [--rig heavier-hub|glass-fibre] [--json OUT] CHECKOUT [...]

The first checkout is the reference (for the code before a change: ``git archive REV | tar -x
-C DIR``). BLAS runs single-threaded and the workers at ``nice 15`` (``_common.paired_checkouts``).

Not a test: numbers, no pass/fail.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import paired_checkouts  # noqa: E402

#: What each worker runs: recordings, a warm-up, then one timed fit per line on stdin.
WORKER = """
import json, sys, time
from flexlink_model import FlexibleLinkModel, LinkParameters, load_parameters
from flexlink_sim.identification import IDENTIFY_PRESET, run_experiment
import flexlink_sim.identify as fit
from flexlink_sim.identify import identify
from flexlink_sim.rig import RigConfig
simulated = [0]
plain = fit.simulate_recording
def counted(params, rec, *args, **kwargs):
    simulated[0] += len(rec.t)
    return plain(params, rec, *args, **kwargs)
fit.simulate_recording = counted
max_nfev, cross_nfev, rig = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
if rig == "glass-fibre":
    nominal = load_parameters("config/link_glass_fibre.yaml")
    truth = nominal.replace(hub_inertia=0.002, rayleigh_alpha=0.6, rayleigh_beta=1.0e-4,
                            hub_viscous_friction=0.004, hub_coulomb_friction=0.01,
                            torque_gain=1.04, torque_offset=0.005)
    seed = 0
else:
    nominal = load_parameters("config/link_table1.yaml")
    truth = LinkParameters().replace(hub_inertia=0.015, hub_viscous_friction=0.02,
                                     hub_coulomb_friction=0.05)
    seed = 20
model = FlexibleLinkModel(truth)
recs = [run_experiment(model, e, rig_config=RigConfig(seed=seed + i))
        for i, e in enumerate(IDENTIFY_PRESET)]
identify(recs, nominal, max_nfev=1, cross_validate=False, reweight=False)
print("ready", flush=True)
for _ in sys.stdin:
    c, simulated[0] = time.process_time(), 0
    res = identify(recs, nominal, max_nfev=max_nfev, cross_nfev=max(cross_nfev, 1),
                   cross_validate=cross_nfev > 0)
    cpu = time.process_time() - c
    print(json.dumps({"cpu_s": cpu, "evaluations": res.evaluations,
                      "samples_simulated": simulated[0],
                      "estimates": {k: [v["value"], v["sigma"]] for k, v in res.estimates.items()},
                      "validation_nrmse_q_pct": [v["nrmse_q_pct"] for v in res.validation]}),
          flush=True)
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkouts", nargs="+", type=Path, help="source trees; the first is the reference")
    ap.add_argument("--pairs", type=int, default=5, help="timed fits per checkout")
    ap.add_argument("--max-evaluations", type=int, default=6, help="per stage of each fit")
    ap.add_argument("--cross-evaluations", type=int, default=3,
                    help="per leave-one-out refit; 0: no validation")
    ap.add_argument("--rig", choices=("heavier-hub", "glass-fibre"), default="heavier-hub",
                    help="the recorded rig and the file the fit starts from")
    ap.add_argument("--json", dest="json_path", help="write the fits and the summary here")
    args = ap.parse_args()
    fits, loads = paired_checkouts(args.checkouts, WORKER,
                                   [str(args.max_evaluations), str(args.cross_evaluations),
                                    args.rig],
                                   args.pairs)
    reference = fits[0][0]["estimates"]
    summary = {}
    for d, runs in zip(args.checkouts, fits):
        times = [r["cpu_s"] for r in runs]
        ratios = [r["cpu_s"] / ref["cpu_s"] for r, ref in zip(runs, fits[0])]
        shift = max(abs(v - reference[k][0]) / reference[k][1] if reference[k][1] > 0 else 0.0
                    for k, (v, _) in runs[0]["estimates"].items())
        summary[str(d)] = {"cpu_s_median": round(statistics.median(times), 3),
                           "cpu_s_min": round(min(times), 3),
                           "cpu_ratio_median_of_pairs": round(statistics.median(ratios), 3),
                           "evaluations": runs[0]["evaluations"],
                           "samples_simulated": runs[0]["samples_simulated"],
                           "largest_estimate_shift_in_reference_sigmas": shift}
        print(f"{d}: {runs[0]['samples_simulated']} samples simulated per fit; "
              f"CPU per fit median {statistics.median(times):.2f} s (min {min(times):.2f}); "
              f"vs {args.checkouts[0]}: {statistics.median(ratios):.3f}x (median of "
              f"{len(ratios)} pairs); estimates within {shift:.2g} sigma of the reference's")
    if args.json_path:
        Path(args.json_path).write_text(json.dumps({
            "command": " ".join([Path(sys.executable).name, *sys.argv]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "load_1min_per_pair": [round(x, 2) for x in loads],
            "fits": {str(d): r for d, r in zip(args.checkouts, fits)},
            "summary": summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
