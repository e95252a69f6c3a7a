"""Benchmark: nonlinear simulation speed of the flexible-link model (issue 2, "Performance").

    .venv/bin/python bench/bench_model.py [--repeats 7] [--seconds 2]

Prints the settings and, as one JSON line each:
- the bare fixed-step integrator (generalised-alpha, numba kernel) at the 1 ms control period,
  4 elements: time per step and the real-time factor;
- ``SimulatedRig.step`` (one control period: saturation, 2 integrator substeps, sensors);
- the cost per 1 ms integrator step as the element count grows (4, 8, 16).
Every figure is the median over ``--repeats`` runs of ``--seconds`` of simulated motion (a
torque pulse that swings the link and rings its modes), after a warm-up run that also triggers
numba's compilation. A benchmark prints numbers; it does not pass or fail.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import emit_json, machine_info  # noqa: E402

from flexlink_model import FixedStepIntegrator, FlexibleLinkModel, LinkParameters  # noqa: E402
from flexlink_sim import RigConfig, SimulatedRig  # noqa: E402

DT = 1e-3


def torque_profile(hold: float, n: int) -> np.ndarray:
    tau = np.full(n, hold)
    tau[:200] += 3.0
    tau[200:400] -= 3.0
    return tau


def time_integrator(n_elements: int, steps: int, repeats: int) -> list[float]:
    model = FlexibleLinkModel(LinkParameters(n_elements=n_elements))
    eq = model.equilibrium(0.0)
    torques = torque_profile(eq.torque, steps)
    runs = []
    for r in range(repeats + 1):            # the first run is the warm-up
        integ = FixedStepIntegrator(model, DT)
        x = eq.x.copy()
        integ.reset(x, eq.torque)
        t0 = time.perf_counter()
        for tau in torques:
            x = integ.step(x, tau)
        if r:
            runs.append((time.perf_counter() - t0) / steps)
    return runs


def time_rig(steps: int, repeats: int) -> list[float]:
    model = FlexibleLinkModel(LinkParameters())
    rig = SimulatedRig(model, RigConfig())
    runs = []
    for r in range(repeats + 1):
        rig.reset(0.0)
        torques = torque_profile(rig.applied_torque, steps)
        t0 = time.perf_counter()
        for tau in torques:
            rig.step(tau)
        if r:
            runs.append((time.perf_counter() - t0) / steps)
    return runs


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated time per run [s]")
    args = parser.parse_args(argv)
    if args.repeats < 1 or not args.seconds > 0:
        parser.error("--repeats must be >= 1 and --seconds > 0")
    steps = int(round(args.seconds / DT))
    info = machine_info()
    print(f"bench_model: control period {DT * 1e3:g} ms, {args.seconds:g} s simulated per run, "
          f"median of {args.repeats} runs after a warm-up; {info['cpus']} CPUs, load "
          f"{info['loadavg_1min']:.2f}, Python {info['python']}")

    bare = time_integrator(4, steps, args.repeats)
    med = float(np.median(bare))
    emit_json({"bench": "integrator_step", "n_elements": 4, "dt_ms": DT * 1e3, "substeps": 1,
               "us_per_step_median": med * 1e6, "us_per_step_min": min(bare) * 1e6,
               "us_per_step_max": max(bare) * 1e6, "realtime_factor": DT / med})

    rig = time_rig(steps, args.repeats)
    med = float(np.median(rig))
    emit_json({"bench": "rig_step", "n_elements": 4, "dt_ms": DT * 1e3,
               "substeps": RigConfig().substeps, "us_per_period_median": med * 1e6,
               "us_per_period_min": min(rig) * 1e6, "us_per_period_max": max(rig) * 1e6,
               "realtime_factor": DT / med})

    for n_el in (4, 8, 16):
        runs = time_integrator(n_el, steps, args.repeats)
        med = float(np.median(runs))
        emit_json({"bench": "integrator_step_vs_elements", "n_elements": n_el,
                   "n_state": 6 * n_el + 2, "us_per_step_median": med * 1e6,
                   "realtime_factor": DT / med})
    return 0


if __name__ == "__main__":
    sys.exit(main())
