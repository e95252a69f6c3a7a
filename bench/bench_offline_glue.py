"""What the shared loop layers cost per offline command on their own, around devices that do nothing.

The offline run (``flexlink_sim.experiment.run_closed_loop``) spends a command's CPU in two
kinds of code: the numerics (the rig's integrator period and sensors, the Kalman update, the
MPC step) and the loop layers the nodes run around them. This bench times the layers alone,
each around a stand-in that does no work, so their cost is not hidden in the numerics':

- ``PlantLoop`` lock-step, one ``take_command`` per command (safety validation, stale-command
  gate, safety output, write, read, statistics, stamp, publish) over a driver that returns a
  fixed sample;
- ``EstimatorPolicy.take`` (stamp gate, period check, the estimate's vector) over an observer
  that returns a fixed estimate;
- ``ControllerPolicy.answer`` (stamp gate, set-point schedule, override detector, counters)
  over a controller that returns a fixed result.

Per layer: the best of ``--rounds`` rounds of ``--calls`` calls, CPU time per call [us]
(``time.process_time``; the best round is the one least disturbed by other processes).

``--ceiling`` also times ``take_command``'s lock-step path written out in one function body
(every call it makes inlined, and only the branch a sound device and a valid command take: no
stale-command gate, no latch, limit or rate checks), next to the real one on the same loop set
up twice: what a rewrite of the layer in Python could save at most. Both loops must end in the
same state (checked), so the written-out path does the work the real one does.

    .venv/bin/python bench/bench_offline_glue.py [--calls N] [--rounds R] [--ceiling] [--json OUT]

Not a test: numbers, no pass/fail.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from flexlink_control.control_result import ControlResult
from flexlink_control.controller_policy import STALE_AFTER_PERIODS, ControllerPolicy
from flexlink_control.estimator_policy import EstimatorPolicy
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_plant.driver import Driver, RawSample
from flexlink_plant.plant_loop import Measurement, PlantLoop, PlantSample
from flexlink_plant.plant_safety import PlantSafety
from flexlink_plant.safety import SafetyLimits

PERIOD = 1e-3


class _FixedDriver(Driver):
    """A lock-step device whose time advances one period per read and whose values never change."""

    name = "fixed sample"
    self_paced = False
    free_running = False

    def __init__(self):
        self.t = 0.0

    def open(self) -> None:
        pass

    def read_sample(self) -> RawSample:
        self.t += PERIOD
        return RawSample(self.t, 0, 0.0, 0, "", 0, None, 0.0)

    def measure(self, raw: RawSample) -> Measurement:
        return Measurement(0.0, 0.0, 0.0, 0.1)

    def write_torque(self, torque_nm: float, enable: bool = True) -> None:
        pass

    def close(self) -> None:
        pass


class _FixedObserver:
    def __init__(self, n: int):
        self._x = np.zeros(n)

    def reset(self, x0=None):
        return self._x

    def update(self, position: float, torque_applied: float) -> np.ndarray:
        return self._x

    def strain_estimate(self) -> float:
        return 0.0


class _FixedController:
    def reset(self, z_prev: float, **carried) -> None:
        pass

    def step(self, x_hat, q_ref: float) -> ControlResult:
        return ControlResult(0.1, "solved", 0.0, 0, {})

    def observe(self, x_hat, q_ref: float) -> None:
        pass

    def resync_torque(self, torque: float) -> None:
        pass


def _best_us(call, calls: int, rounds: int) -> float:
    best = math.inf
    for _ in range(rounds):
        start = time.process_time()
        call(calls)
        best = min(best, time.process_time() - start)
    return best / calls * 1e6


def _plant_loop() -> tuple[PlantLoop, list]:
    driver = _FixedDriver()
    limits = SafetyLimits(torque_limit=5.0, torque_rate_limit=math.inf, command_reject_limit=100.0,
                          position_min=-math.inf, position_max=math.inf, watchdog_timeout=0.05,
                          period=PERIOD)
    published: list = []
    loop = PlantLoop(driver, PlantSafety(limits), PERIOD, convert=driver.measure,
                     publish=published.append, ready=lambda: True, lockstep=True)
    loop.poll_lockstep()
    return loop, published


def plant_loop_layer(calls: int, rounds: int) -> float:
    loop, published = _plant_loop()
    take_command = loop.take_command

    def run(n: int) -> None:
        published.clear()
        for _ in range(n):
            take_command(0.1, None)
    return _best_us(run, calls, rounds)


def _take_command_written_out(loop: PlantLoop, torque: float) -> None:
    """``loop.take_command(torque, None)`` in lock-step, for a sound device and a valid command
    within every limit: the same state changes, each call it makes inlined (the two loop
    statistics' ``add`` written out twice: a helper would be a call this removes). It reads the
    loop's private state, so it follows the code only as long as ``plant_loop_ceiling``'s
    end-state check passes."""
    with loop.lock:
        now = loop._steady()
        supervisor = loop.safety.supervisor
        limits = supervisor.limits
        value = float(torque)
        if not math.isfinite(value) or abs(value) > limits.command_reject_limit:
            raise ValueError("the written-out path takes valid commands only")
        supervisor._command, supervisor._command_time = value, now
        supervisor._last_rejection = ""
        supervisor.counters.commands_accepted += 1
        loop.controller_seen = loop._answered = True
        stats, value = loop.latency, loop._perf() - loop._published_at
        i = stats._next
        stats._values[i] = value
        i += 1
        stats._next = 0 if i == len(stats._values) else i
        stats._filled += stats._filled < len(stats._values)
        stats.count += 1
        stats.overruns += value > stats.target_period
        supervisor._last_output_time = now
        target = supervisor._command
        if abs(target) > limits.torque_limit:
            raise ValueError("the written-out path takes commands within the torque limit")
        supervisor._last_output = target
        loop.driver.write_torque(target, enable=True)
        loop.torque_sent = target
        raw = loop.driver.read_sample()
        start = loop._steady()
        stats = loop.period_stats
        last, stats._last_tick = stats._last_tick, start
        value = start - last
        i = stats._next
        stats._values[i] = value
        i += 1
        stats._next = 0 if i == len(stats._values) else i
        stats._filled += stats._filled < len(stats._values)
        stats.count += 1
        stats.overruns += value > stats.target_period
        m = loop._convert(raw)
        loop._last_sample_at, loop.position = start, m.position
        stamp = loop.stamper.last_ns = int(round(raw.time_s * 1e9))
        sample = tuple.__new__(PlantSample, (stamp, m.position, m.velocity,
                                             loop.torque_sent if m.effort is None else m.effort,
                                             m.strain, raw))
        loop._publish(sample)
        loop.last_sample = sample
        loop.samples_published += 1
        loop._published_at = loop._perf()
        loop._answered = False


def plant_loop_ceiling(calls: int, rounds: int) -> tuple[float, float]:
    """(real, written out): ``take_command`` per call [us], the two timed alternately."""
    real, real_published = _plant_loop()
    written, written_published = _plant_loop()
    take_command = real.take_command

    def run_real(n: int) -> None:
        real_published.clear()
        for _ in range(n):
            take_command(0.1, None)

    def run_written(n: int) -> None:
        written_published.clear()
        for _ in range(n):
            _take_command_written_out(written, 0.1)
    best_real = best_written = math.inf
    for _ in range(rounds):
        best_real = min(best_real, _best_us(run_real, calls, 1))
        best_written = min(best_written, _best_us(run_written, calls, 1))
    for name in ("samples_published", "torque_sent", "position", "controller_seen", "_answered"):
        if getattr(real, name) != getattr(written, name):
            raise AssertionError(f"the written-out path left {name} different")
    for name in ("latency", "period_stats"):
        if getattr(real, name).count != getattr(written, name).count:
            raise AssertionError(f"the written-out path left {name}.count different")
    if (real.last_sample[:5] != written.last_sample[:5]
            or real.safety.supervisor.counters != written.safety.supervisor.counters):
        raise AssertionError("the written-out path left the last sample or the counters different")
    return best_real, best_written


def estimator_layer(calls: int, rounds: int) -> float:
    model = FlexibleLinkModel(LinkParameters())
    policy = EstimatorPolicy(model, _FixedObserver(model.n_state), PERIOD, window=1,
                             strain_zero_angle=0.0)
    stamps = iter(range(1, 10 ** 9))
    take = policy.take

    def run(n: int) -> None:
        for _ in range(n):
            take(next(stamps) * PERIOD, 0.0, 0.0, 0.1)
    return _best_us(run, calls, rounds)


def controller_layer(calls: int, rounds: int) -> float:
    policy = ControllerPolicy(_FixedController(), PERIOD, STALE_AFTER_PERIODS * PERIOD, window=1)
    policy.reference.set_schedule(0.0, [0.0], [0.5])
    x_hat = np.zeros(30)
    stamps = iter(range(1, 10 ** 9))
    answer = policy.answer

    def run(n: int) -> None:
        for _ in range(n):
            answer(next(stamps) * PERIOD, x_hat, 0.1)
    return _best_us(run, calls, rounds)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=20_000, help="calls per round")
    ap.add_argument("--rounds", type=int, default=9, help="rounds per layer (the best is kept)")
    ap.add_argument("--ceiling", action="store_true",
                    help="also time take_command's lock-step path written out in one function")
    ap.add_argument("--json", dest="json_path", help="write the results here")
    args = ap.parse_args()
    results = {
        "PlantLoop.take_command, lock-step": plant_loop_layer(args.calls, args.rounds),
        "EstimatorPolicy.take": estimator_layer(args.calls, args.rounds),
        "ControllerPolicy.answer": controller_layer(args.calls, args.rounds),
    }
    for label, us in results.items():
        print(f"{label:<40s} {us:6.2f} us of CPU per call")
    print(f"{'all three':<40s} {sum(results.values()):6.2f} us")
    if args.ceiling:
        real, written = plant_loop_ceiling(args.calls, args.rounds)
        results["ceiling: take_command, real (alternated)"] = real
        results["ceiling: take_command, written out"] = written
        print(f"take_command lock-step, alternated: real {real:.2f} us, written out in one "
              f"function {written:.2f} us (at most {real - written:.2f} us to save)")
    if args.json_path:
        Path(args.json_path).write_text(json.dumps({
            "command": " ".join([Path(sys.executable).name, *sys.argv]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "us_cpu_per_call_best_of_rounds": {k: round(v, 3) for k, v in results.items()}},
            indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
