"""The EKF against the stationary Kalman filter: strain estimation error and cost, Test 1 and 2.

Each scenario runs offline (simulated rig + observer + MPC, no ROS) once per observer per round,
the observers alternating within a round so that both see the same machine load; the ratios
are of medians over the rounds of the same run. Per run:

- ``estimation_error_rms``: RMS of (estimated - true strain) after the last step, relative to the
  RMS of the true strain's deviation there (the run's metric; deterministic: same noise seeds);
- ``update_us_median``: median wall time of one observer update (``time.perf_counter`` around
  it; the median is what preemption on a loaded machine does not move);
- ``run_cpu_s``: CPU time of the whole closed-loop run (``time.process_time``: plant, observer
  and MPC), the cost a user sees in a run; the observer's construction is not in it (the EKF's
  71 cached linearisations take about 0.7 s once, at start-up).

``--ekf-substeps`` lists the EKF's prediction steps per period to compare (1 was the EKF before
it took two, the simulated rig's count).

    .venv/bin/python bench/bench_estimators.py [--rounds N] [--scenarios test1 test2]
                                               [--ekf-substeps 2] [--json PATH]

Not a test: numbers, no pass/fail.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from flexlink_control.ekf import ExtendedKalmanFilter
from flexlink_control.kalman import KalmanObserver
from flexlink_control.kalman_settings import KalmanSettings
from flexlink_control.scenarios import PRESETS
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_sim.experiment import run_closed_loop

DT = 1e-3


class TimedObserver:
    """An observer whose updates are timed (the same wrapper, so the same overhead, for both)."""

    def __init__(self, observer):
        self.observer = observer
        self.times: list[float] = []

    def __getattr__(self, name):
        return getattr(self.observer, name)

    def reset(self, *args, **kwargs):
        return self.observer.reset(*args, **kwargs)

    def update(self, position, torque):
        t0 = time.perf_counter()
        out = self.observer.update(position, torque)
        self.times.append(time.perf_counter() - t0)
        return out

    def strain_estimate(self):
        return self.observer.strain_estimate()


def one_run(scenario, name: str, model, settings) -> dict:
    if name == "kalman":
        observer = KalmanObserver(model.linearize(0.0).discretize(DT), settings)
    else:
        observer = ExtendedKalmanFilter(model, DT, settings, substeps=int(name.split("-")[1]))
    timed = TimedObserver(observer)
    c0 = time.process_time()
    run = run_closed_loop(scenario, "mpc", estimator=timed)
    return {"estimation_error_rms": run.metrics["estimation_error_rms"],
            "update_us_median": 1e6 * float(np.median(timed.times)),
            "run_cpu_s": time.process_time() - c0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scenarios", nargs="+", default=["test1", "test2"], choices=sorted(PRESETS))
    ap.add_argument("--ekf-substeps", type=int, nargs="+", default=[2])
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    model = FlexibleLinkModel(LinkParameters())
    settings = KalmanSettings.from_yaml(Path(__file__).parents[1] / "config" / "kalman.yaml")
    names = ["kalman"] + [f"ekf-{s}" for s in args.ekf_substeps]
    run_closed_loop(PRESETS["test1"], "mpc", duration_s=0.2)   # imports, numba cache load
    out = {"command": " ".join(["bench/bench_estimators.py", *(argv if argv is not None
                                                               else sys.argv[1:])]),
           "rounds": args.rounds, "machine": platform.platform(),
           "load_average_at_start": os.getloadavg(), "scenarios": {}}
    for scenario_name in args.scenarios:
        runs = {n: [] for n in names}
        for _ in range(args.rounds):
            for n in names:
                runs[n].append(one_run(PRESETS[scenario_name], n, model, settings))
        summary = {}
        for n in names:
            summary[n] = {key: float(np.median([r[key] for r in runs[n]]))
                          for key in ("estimation_error_rms", "update_us_median", "run_cpu_s")}
            summary[n]["runs"] = runs[n]
        for n in names[1:]:
            summary[n]["error_ratio_to_kalman"] = (summary[n]["estimation_error_rms"]
                                                   / summary["kalman"]["estimation_error_rms"])
            summary[n]["update_ratio_to_kalman"] = (summary[n]["update_us_median"]
                                                    / summary["kalman"]["update_us_median"])
            summary[n]["run_cpu_ratio_to_kalman"] = (summary[n]["run_cpu_s"]
                                                     / summary["kalman"]["run_cpu_s"])
        out["scenarios"][scenario_name] = summary
        for n in names:
            s = summary[n]
            print(f"{scenario_name} {n}: strain error {100 * s['estimation_error_rms']:.2f} %, "
                  f"update {s['update_us_median']:.1f} us, run CPU {s['run_cpu_s']:.2f} s",
                  flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
