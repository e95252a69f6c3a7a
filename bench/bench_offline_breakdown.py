"""Where one offline Test 1 command's time goes: the median time of each piece of the path.

Runs one offline Test 1 (MPC, 10 s simulated, 10 000 commands) with each piece below wrapped
in a timer, and reports per piece the median wall time of one call [us], the timer's own cost
taken off. The pieces nest (the indentation): a piece's time includes the pieces under it, and
each wrapped piece under it adds its timer's overhead to it (~1 us on a loaded machine), so the
medians are for comparing checkouts with the same script, not for adding up. The whole run's
CPU time per command, without the timers, is printed first.

    .venv/bin/python bench/bench_offline_breakdown.py [--json OUT]

Run it from each checkout (``PYTHONPATH=.``) to compare them. Not a test: numbers, no pass/fail.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from flexlink_control import controller_policy, estimator_policy, kalman, mpc
from flexlink_control.scenarios import PRESETS
from flexlink_model import integrator
from flexlink_plant import plant_loop
from flexlink_sim import rig, sim_driver
from flexlink_sim.experiment import run_closed_loop

#: (class, method, label): the path of one command, outermost first.
PIECES = [
    (plant_loop.PlantLoop, "take_command", "PlantLoop.take_command (safety, write, step, read)"),
    (plant_loop.PlantLoop, "_step_locked", "  PlantLoop._step_locked"),
    (sim_driver.SimDriver, "read_sample", "    SimDriver.read_sample"),
    (rig.SimulatedRig, "step", "      SimulatedRig.step"),
    (integrator.FixedStepIntegrator, "hold", "        FixedStepIntegrator.hold"),
    (rig.SimulatedRig, "_reading", "        SimulatedRig._reading (sensors)"),
    (sim_driver.SimDriver, "measure", "    SimDriver.measure"),
    (plant_loop.PlantLoop, "_publish_sample", "    PlantLoop._publish_sample"),
    (estimator_policy.EstimatorPolicy, "take", "EstimatorPolicy.take"),
    (kalman.KalmanObserver, "update", "  KalmanObserver.update"),
    (kalman.KalmanObserver, "strain_estimate", "  KalmanObserver.strain_estimate"),
    (controller_policy.ControllerPolicy, "answer", "ControllerPolicy.answer"),
    (mpc.IncrementalMPC, "step", "  IncrementalMPC.step"),
]


def _timed(function, durations: list[int]):
    clock = time.perf_counter_ns

    def wrapper(*args, **kwargs):
        start = clock()
        result = function(*args, **kwargs)
        durations.append(clock() - start)
        return result
    return wrapper


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", dest="json_path", help="write the medians here")
    args = ap.parse_args()
    scenario = PRESETS["test1"]
    run_closed_loop(scenario, "mpc", duration_s=0.3)      # imports, numba cache
    start = time.process_time()
    run_closed_loop(scenario, "mpc")
    commands = int(round(scenario.duration_s / rig.RigConfig().dt))
    whole_us = (time.process_time() - start) / commands * 1e6
    durations: dict[str, list[int]] = {}
    for cls, name, label in PIECES:
        setattr(cls, name, _timed(getattr(cls, name), durations.setdefault(label, [])))
    run_closed_loop(scenario, "mpc")
    empty: list[int] = []
    timer = _timed(lambda: None, empty)
    for _ in range(20_000):
        timer()
    overhead_ns = statistics.median(empty)
    medians = {label: round((statistics.median(d) - overhead_ns) / 1e3, 2)
               for label, d in durations.items()}
    print(f"whole run, no timers: {whole_us:.1f} us of CPU per command")
    for label, us in medians.items():
        print(f"{label:55s} {us:7.2f} us")
    if args.json_path:
        Path(args.json_path).write_text(json.dumps(
            {"whole_run_cpu_us_per_command": round(whole_us, 1), "median_us_per_call": medians},
            indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
