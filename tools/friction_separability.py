"""How well identification runs tell the viscous from the Coulomb hub friction, at the truth.

On a synthetic rig (``flexlink_sim.identification.random_rig``, seed ``--rig``), the
``identify`` preset and a ``ramps`` run (8 s) are simulated with the rig's sensors; each run's
output-error residuals are differentiated at the true parameters (forward differences, the
fit's step) and weighted by 1 / the sensor noise the run shows (the fit's second stage, at
convergence). Printed per set of runs: the linearised correlation of the two friction
estimates and their standard deviations (white residuals: a lower bound on the spread, see
docs/identification-uncertainty.md). And the weighted residual power of each run at the truth
and at a given estimate, when ``--estimate`` names a JSON of link values (e.g. from
``flexlink-identify --json``: ``{"estimates": {key: {"value": ...}}}``).

    .venv/bin/python tools/friction_separability.py --rig 2026
"""
from __future__ import annotations

import argparse
import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_sim.identification import IDENTIFY_PRESET, Experiment, random_rig, run_experiment
from flexlink_sim.identify import FITTED, _Problem, sensor_noise
from flexlink_sim.rig import RigConfig

RUNS = IDENTIFY_PRESET + (Experiment("ramps", q_op_deg=0.0, duration_s=8.0),)


def _problem(rec, params):
    problem = _Problem([rec], params, dict(FITTED), False, 1.0, params.torque_limit)
    q_noise, s_noise = sensor_noise(rec)
    problem.weights = [(1.0 / q_noise, 1.0 / s_noise, 1.0)]
    return problem


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rig", type=int, default=2026, help="seed of random_rig")
    parser.add_argument("--estimate", help="JSON with estimates to compare with the truth")
    args = parser.parse_args(argv)
    truth = random_rig(LinkParameters(), args.rig)
    model = FlexibleLinkModel(truth)
    recs = [run_experiment(model, e, rig_config=RigConfig(seed=i)) for i, e in enumerate(RUNS)]
    pool = ThreadPoolExecutor(2)
    jacobians = []
    for rec in recs:
        problem = _problem(rec, truth)
        theta = np.zeros(problem.n_theta)
        f0 = problem.residuals(theta, pool)
        cols = []
        for j in range(problem.n_theta):
            step = theta.copy()
            step[j] += 1e-4
            cols.append((problem.residuals(step, pool) - f0) / 1e-4)
        jacobians.append(np.array(cols).T)
    keys = _problem(recs[0], truth).keys
    k = len(keys)
    iv, ic = keys.index("hub_viscous_friction"), keys.index("hub_coulomb_friction")
    scale = dict(FITTED)
    print(f"rig random-{args.rig}: viscous {truth.hub_viscous_friction:.4g} N m s, Coulomb "
          f"{truth.hub_coulomb_friction:.4g} N m")
    for label, sel in (("decay + chirp + prbs", [0, 1, 2]), ("ramps alone", [3]),
                       ("all four", [0, 1, 2, 3])):
        blocks = []
        for n, i in enumerate(sel):      # link columns shared, each run its own start angle
            jac = jacobians[i]
            block = np.zeros((jac.shape[0], k + len(sel)))
            block[:, :k], block[:, k + n] = jac[:, :k], jac[:, k]
            blocks.append(block)
        stacked = np.vstack(blocks)
        cov = np.linalg.pinv(stacked.T @ stacked)
        sd = np.sqrt(np.diag(cov))
        print(f"{label}: correlation {cov[iv, ic] / (sd[iv] * sd[ic]):+.3f}, sd viscous "
              f"{sd[iv] * scale['hub_viscous_friction'][1]:.2g} N m s, Coulomb "
              f"{sd[ic] * scale['hub_coulomb_friction'][1]:.2g} N m")
    if args.estimate:
        values = {key: e["value"] for key, e in json.load(open(args.estimate))["estimates"].items()}
        fitted = truth.replace(**{key: v for key, v in values.items() if key in truth.to_dict()})
        for label, params in (("truth", truth), ("estimate", fitted)):
            power = []
            for rec in recs:
                f = _problem(rec, params).residuals(np.zeros(k + 1), pool)
                power.append(float(np.mean(f[:len(rec.t)] ** 2)))
            print(f"weighted hub-angle residual power at the {label}: "
                  + ", ".join(f"{e.kind} {p:.3g}" for e, p in zip(RUNS, power)))
    pool.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
