"""The controllers' and the estimator's loop policy, ROS-free, on a fake clock.

Each rule is checked on constructed stamp sequences whose right answer follows from the rule's
statement (docstrings of the classes), not from running the class twice.
"""
from __future__ import annotations

import math
import re

import pytest

from flexlink_control.estimate_gate import CLOCK_MISMATCH_S, Age, EstimateGate, Order
from flexlink_control.override_detector import OverrideDetector
from flexlink_control.reference_schedule import ReferenceSchedule
from flexlink_control.sample_period_check import REALTIME_PERIOD_WINDOW, SamplePeriodCheck

T = 1e-3


# ------------------------------------------------------------------ EstimateGate
def test_gate_orders_new_duplicate_and_out_of_order_stamps():
    gate = EstimateGate(max_age_s=3 * T)
    assert gate.order(0.0) is Order.NEW            # nothing taken yet
    gate.take(0.0)
    assert gate.order(0.0) is Order.DUPLICATE
    assert gate.order(T) is Order.NEW
    gate.take(2 * T)
    assert gate.order(T) is Order.OUT_OF_ORDER
    assert gate.order(2 * T) is Order.DUPLICATE
    assert gate.last_stamp == 2 * T


@pytest.mark.parametrize("age, expected", [
    (0.0, Age.FRESH), (3 * T - 1e-9, Age.FRESH),
    (3 * T + 1e-9, Age.OLD), (10.0, Age.OLD),
    (-0.5, Age.FRESH),                               # a stamp a little ahead (clock skew)
    (CLOCK_MISMATCH_S + 1, Age.OTHER_CLOCK), (-(CLOCK_MISMATCH_S + 1), Age.OTHER_CLOCK),
    (1.8e9, Age.OTHER_CLOCK),                        # sim-time stamps on a wall-clock node
])
def test_gate_judges_age_with_one_clock_mismatch_threshold(age, expected):
    now = 1.0e4          # float spacing ~2e-12 s here: far below the 1 ns steps tested
    assert EstimateGate(3 * T).age(now - age, now) is expected


def test_gate_age_bound_can_change_and_is_validated():
    gate = EstimateGate(3 * T)
    gate.max_age_s = 10 * T
    assert gate.age(0.0, 5 * T) is Age.FRESH
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="max_age_s"):
            gate.max_age_s = bad


# ------------------------------------------------------------------ OverrideDetector
def test_override_needs_two_commands_before_judging():
    det = OverrideDetector()
    det.commanded(1.0)
    assert det.check(0.0) is None                   # one command: nothing to compare yet


def test_override_zero_is_taken_at_once_and_other_values_after_persistence():
    det = OverrideDetector(tolerance_nm=1e-5, recent=50, persistence=5)
    for z in (0.5, 0.6):
        det.commanded(z)
    assert det.check(0.6) is None                   # ours
    assert det.check(0.5 + 5e-6) is None            # ours within the float32 tolerance
    assert det.check(0.0) == 0.0                    # the watchdog's zero: at once
    # A clamped torque (0.55, none of ours) counts only after 5 samples in a row.
    assert [det.check(0.55) for _ in range(4)] == [None] * 4
    assert det.check(0.55) == 0.55
    assert det.overrides == 2


def test_override_matches_any_of_the_recent_commands_only():
    det = OverrideDetector(recent=3, persistence=1)
    for z in (1.0, 2.0, 3.0, 4.0):                  # 1.0 has left the window of 3
        det.commanded(z)
    assert det.check(2.0) is None
    assert det.check(1.0) == 1.0


def test_override_rejects_bad_configuration():
    with pytest.raises(ValueError, match="tolerance_nm"):
        OverrideDetector(tolerance_nm=0.0)


# ------------------------------------------------------------------ SamplePeriodCheck
def test_period_check_accepts_the_configured_period_with_jitter():
    check = SamplePeriodCheck(T, tolerance=0.25, window=15)
    stamps = [k * T + (0.2 * T if k % 2 else 0.0) for k in range(16)]   # +-20 % jitter
    assert all(check.add(s) is None for s in stamps)
    assert check.done and check.error is None
    assert check.measured == pytest.approx(T, rel=0.25)


def test_period_check_refuses_a_plant_at_twice_the_period():
    check = SamplePeriodCheck(T, window=15)
    results = [check.add(k * 2 * T) for k in range(16)]
    assert results[:15] == [None] * 15              # judged only once the window is full
    assert "2 ms" in results[15] and "1 ms" in results[15]
    assert check.add(100.0) == results[15]          # and it stays refused


def test_period_check_is_not_fooled_by_one_stall():
    check = SamplePeriodCheck(T, window=15)
    stamps = [k * T for k in range(8)] + [0.1 + k * T for k in range(8)]   # one 93 ms gap
    assert all(check.add(s) is None for s in stamps) and check.error is None


def _judge(check: SamplePeriodCheck, stamps) -> list:
    """Feed ``stamps``; the errors returned (None while accepted or undecided)."""
    return [check.add(s) for s in stamps]


def test_period_check_accepts_a_grid_with_gaps_whatever_the_median_interval():
    """A plant stamped on its own schedule (a device clock) loses samples while the host
    stalls, in bursts: here more than half the intervals of each window are 2-6 periods long
    (median 2 periods), yet every stamp lies on the 1 ms grid. Lost samples are not a period."""
    import random
    rng = random.Random(3)
    ticks, k = [], 0
    while len(ticks) < 5 * REALTIME_PERIOD_WINDOW:
        k += 1 if rng.random() < 0.35 else rng.choice([2, 2, 2, 3, 4, 6])
        ticks.append(k)
    check = SamplePeriodCheck(T)
    assert all(e is None for e in _judge(check, [t * T for t in ticks]))
    assert check.error is None


@pytest.mark.parametrize("seed", range(5))
def test_period_check_never_refuses_a_starved_host_clock_plant(seed):
    """A host-paced 1 ms plant stamped by a starved host: each interval one period plus a random
    wait for the CPU, 1 ms on average (the real-time simulator at load ~10: intervals 0.2-19 ms,
    median 1.8 ms). Its median interval (1.7 ms) is far from 1 ms, but its intervals are
    irregular: overload, never "set the same control_period"."""
    import random
    rng = random.Random(seed)
    stamps, t = [], 0.0
    for _ in range(5 * REALTIME_PERIOD_WINDOW):
        t += T * (1.0 + rng.expovariate(1.0))
        stamps.append(t)
    check = SamplePeriodCheck(T)
    assert all(e is None for e in _judge(check, stamps))
    assert check.overloaded_windows >= 1   # the median alone (before) refused this plant


@pytest.mark.parametrize("ratio", [0.5, 1.5, 2.0, 3.0])
def test_period_check_refuses_a_plant_regular_at_another_period(ratio):
    """A plant at another period, with jitter (+-10 %) and one long stall in the window: refused
    within the first window, and the message names both periods."""
    import random
    rng = random.Random(1)
    P = ratio * T
    stamps = [k * P + rng.uniform(-0.1, 0.1) * P for k in range(REALTIME_PERIOD_WINDOW)]
    stamps.append(stamps[-1] + 30 * P)                             # a stall
    stamps += [stamps[-1] + k * P for k in range(1, 10)]
    check = SamplePeriodCheck(T)
    errors = _judge(check, stamps)
    first = next(i for i, e in enumerate(errors) if e is not None)
    assert first == REALTIME_PERIOD_WINDOW                         # the window's last stamp
    said = re.search(r"samples every ([0-9.]+) ms .* control_period is 1 ms", errors[first])
    # the median of the jittered intervals: within the jitter (10 %) of the plant's period
    assert said and float(said.group(1)) * 1e-3 == pytest.approx(P, rel=0.1), errors[first]
    assert check.measured == pytest.approx(P, rel=0.1)


def test_period_check_judges_the_next_window_after_an_overloaded_one():
    """A starved start-up (irregular) does not decide; the plant's period shows once it runs
    freely, and a plant at 2 ms is then refused."""
    import random
    rng = random.Random(5)
    stamps, t = [], 0.0
    for _ in range(REALTIME_PERIOD_WINDOW + 1):
        t += T * rng.uniform(0.3, 6.0)
        stamps.append(t)
    stamps += [t + k * 2 * T for k in range(1, REALTIME_PERIOD_WINDOW + 1)]
    check = SamplePeriodCheck(T)
    errors = _judge(check, stamps)
    assert check.overloaded_windows == 1 and errors[-1] is not None and "every 2 ms" in errors[-1]


def test_period_check_in_lock_step_decides_on_the_first_interval():
    check = SamplePeriodCheck(T, window=1)
    assert check.add(0.0) is None
    assert check.add(2e-3) is not None


# ------------------------------------------------------------------ ReferenceSchedule
def test_schedule_is_looked_up_by_stamp_with_the_experiments_tolerance():
    ref = ReferenceSchedule()
    assert ref.empty and ref.at(0.0) is None
    ref.set_schedule(10.0, [0.0, 0.5], [0.2, -0.1])
    assert ref.at(5.0) == 0.2             # none in force before it: the start set-point
    assert ref.at(10.0) == 0.2
    assert ref.at(10.4999) == 0.2
    assert ref.at(10.5 - 0.5e-9) == -0.1            # within 1 ns of the step: in force
    assert ref.at(10.5 - 2e-9) == 0.2
    assert ref.at(1e6) == -0.1


def test_before_a_schedules_first_point_the_previous_set_point_holds():
    """A point at stamp + 1 s takes effect at its time (issue 30): until then the set-point
    in force when the schedule came holds, whether a constant or a schedule's step."""
    ref = ReferenceSchedule()
    ref.set_constant(0.1)
    ref.set_schedule(3.0, [1.0], [0.2])
    assert ref.at(3.5) == 0.1 and ref.at(4.0 - 2e-9) == 0.1
    assert ref.at(4.0) == 0.2 and ref.at(9.0) == 0.2
    ref.set_schedule(10.0, [1.0, 2.0], [0.3, 0.4])     # given while 0.2 (looked up) is in force
    assert ref.at(10.5) == 0.2 and ref.at(11.0) == 0.3 and ref.at(12.0) == 0.4
    ref.set_schedule(20.0, [0.5], [0.5])   # not looked up since: 0.4, the last in force, holds
    assert ref.at(20.2) == 0.4 and ref.at(20.5) == 0.5
    fresh = ReferenceSchedule()             # a start set-point never looked up, then a step
    fresh.set_schedule(0.0, [0.0], [0.1])
    fresh.set_schedule(0.2, [0.3], [0.2])
    assert fresh.at(0.0) == 0.1 and fresh.at(0.5 - 2e-9) == 0.1 and fresh.at(0.5) == 0.2


def test_newest_source_wins():
    ref = ReferenceSchedule()
    ref.set_schedule(0.0, [0.0, 1.0], [0.1, 0.2])
    ref.set_constant(0.3)
    assert ref.at(0.0) == ref.at(2.0) == 0.3
    ref.set_schedule(0.0, [0.0], [0.4])
    assert ref.at(2.0) == 0.4


@pytest.mark.parametrize("offsets, values, match", [
    ([], [], "at least one"), ([0.0, 1.0], [0.1], "as many"),
    ([1.0, 0.5], [0.1, 0.2], "increase"), ([0.0], [math.nan], "finite")])
def test_bad_schedules_are_refused(offsets, values, match):
    with pytest.raises(ValueError, match=match):
        ReferenceSchedule().set_schedule(0.0, offsets, values)


def test_gate_admit_counts_malformed_and_out_of_order_messages():
    from types import SimpleNamespace

    from flexlink_common.validation import MessageRejected, RejectionCounter

    def check(msg):
        if msg is None:
            raise MessageRejected("malformed", "no message")
        return SimpleNamespace(stamp=msg)

    gate, counter = EstimateGate(3 * T), RejectionCounter()
    assert gate.admit(counter, check, 1.0, "x")[1] is Order.NEW
    gate.take(1.0)
    assert gate.admit(counter, check, 1.0, "x")[1] is Order.DUPLICATE
    assert gate.admit(counter, check, 0.5, "x") == (None, None)
    assert gate.admit(counter, check, None, "x") == (None, None)
    assert counter.total == 2
    assert set(counter.as_key_values()) >= {"rejected.out_of_order", "rejected.malformed"}


def test_period_check_in_real_time_is_not_decided_by_a_slow_start():
    """The failure seen under load: a correct 1 ms plant whose first 20 periods ran 1.5 ms late
    each (a busy machine at start-up) was refused with a 15-interval window."""
    check = SamplePeriodCheck(T)
    assert check.window == REALTIME_PERIOD_WINDOW
    stamps = [k * 1.5 * T for k in range(21)]
    stamps += [stamps[-1] + k * T for k in range(1, REALTIME_PERIOD_WINDOW)]
    assert all(check.add(s) is None for s in stamps)
    assert check.done and check.measured == pytest.approx(T)
