"""Test 1 sensitivity study: which reading of the paper gives its ~2 s movement?

The paper's Test 1 moves the hub 25-30 deg "in 2 seconds, with a very small overshoot"; our
Table II reading (1 ms, weights on angles in rad, Q(1,1) on q, +-10 N m, 0.5 N m per sample)
moves about three times faster. This script runs Test 1 with one assumption changed at a time:

- the sample time (the paper gives none; Hp = 400 at 1 ms is a 0.4 s horizon),
- the weights taken on angles in degrees instead of radians,
- the torque and torque-rate bounds,
- the index order of Q (Q(1,1) = 300 on u6 instead of on q),
- the target: Table II's -10 deg against the text's -15 deg,

plus the combinations that come closest, and writes a JSON of the metrics and paper-style
figures (hub angle, strain gauge signal, torque, as the paper's Fig. 9-11).

    .venv/bin/python tools/test1_sensitivity.py --out docs/figures \
        --json docs/notes/2026-12-16-test1-sensitivity.json

Each case is a full offline closed-loop run (`flexlink_sim.experiment.run_closed_loop`: the
nonlinear plant with encoder and noisy strain gauge, the Kalman observer, the MPC).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flexlink_control.mpc_settings import MPCSettings
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_control.metrics import DETECTION_BAND_VOLTS
from flexlink_sim.experiment import run_closed_loop
from flexlink_sim.rig import RigConfig
from flexlink_control.scenarios import Scenario
from flexlink_common.config_files import config_path

DEG2 = (180.0 / math.pi) ** 2      # a weight on degrees^2 is DEG2 times that weight on rad^2
#: Integrator step of the rig [s]: the 0.5 ms the default rig uses (2 substeps of 1 ms).
INTEGRATOR_STEP_S = 5e-4


@dataclass(frozen=True)
class Case:
    """One reading of Test 1: what differs from the baseline."""

    name: str
    group: str
    label: str
    dt: float = 1e-3
    q_weights: tuple[float, float] = (3000.0, 300.0)     # on [u_mid, q]
    torque_max: float = 10.0
    rate_per_s: float = 500.0                            # torque-rate bound [N m/s]
    target_deg: float = -10.0
    horizon: int = 400
    changes: dict = field(default_factory=dict)


def cases() -> list[Case]:
    base = dict(group="baseline")
    out = [Case("baseline", label="Table II as we read it: 1 ms, rad, Q(1,1) on q, 10 N m, 500 N m/s",
                **base)]
    for dt in (2e-3, 3e-3, 4e-3, 5e-3, 10e-3):
        out.append(Case(f"ts_{dt * 1e3:g}ms", "sample time", f"Ts = {dt * 1e3:g} ms "
                        f"(Hp 400 = {400 * dt:g} s)", dt=dt))
    out.append(Case("weights_deg", "units", "weights on angles in deg (x 3283 in rad)",
                    q_weights=(3000.0 * DEG2, 300.0 * DEG2)))
    for tmax in (5.0, 3.5):
        out.append(Case(f"torque_{tmax:g}", "bounds", f"torque bound +-{tmax:g} N m", torque_max=tmax))
    for rate in (50.0, 10.0):
        out.append(Case(f"rate_{rate:g}", "bounds", f"rate bound {rate:g} N m/s", rate_per_s=rate))
    out.append(Case("q_swapped", "Q order", "Q(1,1) = 300 on u6, Q(2,2) = 3000 on q",
                    q_weights=(300.0, 3000.0)))
    out.append(Case("target_-15", "target", "text's +15 -> -15 deg (30 deg)", target_deg=-15.0))
    out.append(Case("ts_3ms_target_-15", "combined", "Ts = 3 ms, +15 -> -15 deg", dt=3e-3,
                    target_deg=-15.0))
    out.append(Case("ts_4ms_target_-15", "combined", "Ts = 4 ms, +15 -> -15 deg", dt=4e-3,
                    target_deg=-15.0))
    return out


def run_case(case: Case, model: FlexibleLinkModel, duration: float):
    base = MPCSettings.from_yaml(config_path("mpc_test1"))
    rate = case.rate_per_s * case.dt
    # Keep the output bounds' spacing at 20 ms of prediction (the preset's 20 steps of 1 ms).
    stride = max(1, int(round(0.02 / case.dt)))
    settings = base.replace(q_weights=case.q_weights, torque_min=-case.torque_max,
                            torque_max=case.torque_max, torque_rate_min=-rate,
                            torque_rate_max=rate, prediction_horizon=case.horizon,
                            output_constraint_stride=min(stride, case.horizon))
    substeps = max(1, int(round(case.dt / INTEGRATOR_STEP_S)))
    scenario = Scenario(case.name, ((0.0, math.radians(15.0)), (0.5, math.radians(case.target_deg))),
                        duration, ("mpc",), "mpc_test1")
    return run_closed_loop(scenario, "mpc", model=model, mpc_settings=settings,
                           rig_config=RigConfig(dt=case.dt, substeps=substeps,
                                                velocity_cutoff_hz=min(50.0, 0.2 / case.dt)))


def _figure_group(results, names, title, path, gain):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for name in names:
        case, res = results[name]
        t = res.t - 0.5
        axes[0].plot(t, np.degrees(res.position), lw=1.2, label=case.label)
        axes[1].plot(t, res.strain_measured * gain, lw=0.6, alpha=0.7)
        axes[2].plot(t, res.torque, lw=1.0)
    # The paper's description of its Fig. 9: the movement done in ~2 s, very small overshoot.
    axes[0].axvspan(1.8, 2.2, color="grey", alpha=0.2, label="paper: movement done in ~2 s")
    for sign in (-1, 1):
        axes[1].axhline(sign * DETECTION_BAND_VOLTS, color="k", ls=":", lw=1)
    axes[1].axvline(3.0, color="grey", ls="--", lw=1, label="paper: inside +-70 mV within 3 s")
    axes[0].set_ylabel("hub angle q [deg]")
    axes[1].set_ylabel("strain gauge [V]\n(measured, bias removed)")
    axes[2].set_ylabel("torque [N m]")
    axes[2].set_xlabel("time from the set-point step [s]")
    axes[0].set_title(title)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[1].legend(fontsize=7, loc="upper right")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].set_xlim(-0.5, t[-1])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="directory for the PNG figures (default "
                        "docs/figures; with --only, no figures unless --out is given, so a partial "
                        "run does not overwrite the study's figures)")
    parser.add_argument("--json", default=None, help="write the metrics of every case here")
    parser.add_argument("--duration", type=float, default=6.0,
                        help="run length [s]; the step is at 0.5 s (default 6)")
    parser.add_argument("--only", nargs="*", help="run only these case names")
    args = parser.parse_args(argv)
    params = LinkParameters()
    model = FlexibleLinkModel(params)
    selected = [c for c in cases() if not args.only or c.name in args.only]
    if args.only and len(selected) != len(args.only):
        known = [c.name for c in cases()]
        print(f"test1_sensitivity: unknown case in {args.only}; known: {known}", file=sys.stderr)
        return 2
    results, table = {}, {}
    for case in selected:
        t0 = time.perf_counter()
        res = run_case(case, model, args.duration)
        m = res.metrics
        results[case.name] = (case, res)
        keep = ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_deg",
                "steady_state_error_true_deg", "peak_torque_nm", "vibration_settling_time_s",
                "vibration_settling_time_true_s", "range_exceeded", "qp_failures")
        table[case.name] = {"group": case.group, "label": case.label, **{k: m[k] for k in keep}}
        print(f"{case.name:22s} rise {m['rise_time_s']} s  overshoot {m['overshoot_pct']:.2f} %  "
              f"settling {m['settling_time_s']} s  vibration {m['vibration_settling_time_s']} s  "
              f"peak torque {m['peak_torque_nm']:.2f} N m  ({time.perf_counter() - t0:.1f} s)",
              file=sys.stderr, flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(table, indent=2) + "\n", encoding="utf-8")
    if args.out is None and args.only:
        return 0
    out = Path(args.out or "docs/figures")
    groups = {
        "test1_sensitivity_sample_time.png": ("Test 1 vs the sample time (Hp = 400 samples)",
                                              ["baseline", "ts_2ms", "ts_3ms", "ts_4ms",
                                               "ts_5ms", "ts_10ms"]),
        "test1_sensitivity_weights.png": ("Test 1 vs the weights: units and the index order of Q",
                                          ["baseline", "weights_deg", "q_swapped"]),
        "test1_sensitivity_bounds.png": ("Test 1 vs the torque and torque-rate bounds",
                                         ["baseline", "torque_5", "torque_3.5", "rate_50", "rate_10"]),
        "test1_sensitivity_target.png": ("Test 1: Table II's -10 deg, the text's -15 deg, and the "
                                         "closest readings",
                                         ["baseline", "target_-15", "ts_3ms_target_-15",
                                          "ts_4ms_target_-15"]),
    }
    for file_name, (title, names) in groups.items():
        names = [n for n in names if n in results]
        if names:
            _figure_group(results, names, title, out / file_name, params.strain_gauge_gain)
    return 0


if __name__ == "__main__":
    sys.exit(main())
