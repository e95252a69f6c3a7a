"""PlantLoop, the one plant loop, ROS-free: a fake Driver and fake clocks.

The fake driver records every torque written; the clocks only move when the test moves them,
so every timing rule (watchdog, device-silence latch, stamps) is checked exactly.
"""
import math

import pytest

from flexlink_plant.driver import Driver, DriverError, RawSample
from flexlink_plant.plant_safety import PlantSafety
from flexlink_plant.plant_loop import Measurement, PlantLoop
from flexlink_plant.safety import SafetyLimits

T = 1e-3
WATCHDOG = 0.05
LIMITS = SafetyLimits(torque_limit=2.0, torque_rate_limit=1e6, command_reject_limit=5.0,
                      position_min=-0.4, position_max=0.4, watchdog_timeout=WATCHDOG, period=T)
WALL0 = 1_800_000_000_000_000_000


class Clock:
    def __init__(self):
        self.t = 100.0

    def steady(self):
        return self.t

    def wall_ns(self):
        return WALL0 + int(round(self.t * 1e9))


class FakeDriver(Driver):
    name = "fake"

    def __init__(self, clock, free_running=True):
        self.clock = clock
        self.free_running = free_running
        self.writes = []            # (torque, enable)
        self.reads = 0
        self.fail_reads = False
        self.crash = False
        self.closed = False
        self.position_counts = 0

    def open(self):
        pass

    def read_sample(self):
        if self.crash:
            raise RuntimeError("bug in the device layer")
        if self.fail_reads:
            raise DriverError("device silent")
        self.reads += 1
        return RawSample(time_s=self.clock.t - 0.0002, encoder_count=self.position_counts,
                         strain_volts=0.0)

    def write_torque(self, torque_nm, enable=True):
        self.writes.append((torque_nm, enable))

    def close(self):
        self.closed = True


def make(lockstep=False, free_running=True, ready=lambda: True, limits=LIMITS, driver_type=None,
         silence_latch=0.01):
    clock = Clock()
    driver = (driver_type or FakeDriver)(clock, free_running)
    published = []
    loop = PlantLoop(driver, PlantSafety(limits), T,
                     convert=lambda raw: Measurement(raw.encoder_count * 1e-3, 0.0, 0.0),
                     publish=published.append, ready=ready, lockstep=lockstep,
                     device_silence_latch=silence_latch, steady=clock.steady, wall_ns=clock.wall_ns,
                     ros_now_ns=clock.wall_ns, perf=clock.steady, sleep=lambda s: None)
    return loop, driver, clock, published


def period(loop, clock, command=None):
    """One period: the loop reads and publishes, then, half a period later (a rate limit needs
    time to pass), the answering command (if any) arrives."""
    clock.t += T / 2
    loop.run_period()
    clock.t += T / 2
    if command is not None:
        return loop.take_command(command, clock.wall_ns() - 100)
    return None


def test_answer_written_at_once_then_watchdog_zeroes_the_torque():
    loop, driver, clock, published = make()
    period(loop, clock, 1.5)
    assert driver.writes[-1] == (1.5, True)        # the answer, written at once
    steps = 0
    while driver.writes[-1][0] != 0.0:
        period(loop, clock)
        steps += 1
    # Zero once the command is older than the watchdog timeout: after timeout/T periods (+1 for
    # the strict '>' and round-off of the fake clock's float sums).
    assert WATCHDOG / T <= steps <= WATCHDOG / T + 1
    assert loop.safety.supervisor.counters.watchdog_trips == 1
    period(loop, clock, 0.5)
    assert driver.writes[-1] == (0.5, True)         # recovers as soon as commands return


def test_a_command_published_before_a_watchdog_trip_and_taken_after_it_is_discarded():
    """The executor was starved while the loop ran: the controller's last command, published
    before its silence, is taken only after the watchdog zeroed the torque. It must not step
    the torque back up (seen on the bridge: one rate-limited step, 0.2 N m, toward a dead
    controller's value); a command published after the trip is taken."""
    loop, driver, clock, _ = make()
    period(loop, clock, 1.5)
    published_before_silence = clock.wall_ns()          # sits in the executor's queue
    while driver.writes[-1][0] != 0.0:                  # the loop runs on, without commands
        period(loop, clock)
    trips, accepted = (loop.safety.supervisor.counters.watchdog_trips,
                       loop.safety.supervisor.counters.commands_accepted)
    assert trips == 1
    clock.t += T / 4
    verdict = loop.take_command(1.5, published_before_silence)
    assert not verdict.accepted and "before the watchdog zeroed the torque" in verdict.reason
    assert driver.writes[-1][0] == 0.0
    period(loop, clock)
    assert driver.writes[-1][0] == 0.0                  # nor at the next tick
    kv = loop.safety.key_values()
    assert kv["safety.rejected_stale"] == 1 and kv["safety.commands_accepted"] == accepted
    assert loop.take_command(0.5, clock.wall_ns() - 100).accepted   # published after the trip
    assert driver.writes[-1] == (0.5, True)


def test_reject_and_count_clamp_inside_and_the_last_valid_torque_holds():
    loop, driver, clock, _ = make()
    period(loop, clock, 1.0)
    for bad in (math.nan, math.inf, -math.inf, 1e6, 5.0001):
        assert not period(loop, clock, bad).accepted
        assert driver.writes[-1] == (1.0, True)
    assert period(loop, clock, 4.9999).accepted
    assert driver.writes[-1] == (2.0, True)         # clamped to the actuator limit
    c = loop.safety.supervisor.counters
    assert (c.rejected_nonfinite, c.rejected_out_of_range, c.torque_clamped) == (3, 2, 1)


def test_estop_latches_zero_torque_drive_disabled_until_reset_and_a_new_command():
    loop, driver, clock, _ = make()
    period(loop, clock, 1.0)
    loop.safety.estop()
    loop.estop_written()
    assert driver.writes[-1] == (0.0, False)
    period(loop, clock, 1.0)
    assert driver.writes[-1] == (0.0, False)
    assert loop.safety.reset()[0]
    period(loop, clock)
    assert driver.writes[-1][0] == 0.0              # a reset alone applies nothing
    period(loop, clock, 1.0)
    assert driver.writes[-1] == (1.0, True)


def test_soft_limit_latches():
    loop, driver, clock, _ = make()
    period(loop, clock, 1.0)
    driver.position_counts = 500                    # 0.5 rad > position_max 0.4
    period(loop, clock, 1.0)
    assert driver.writes[-1] == (0.0, False) and loop.safety.supervisor.estop_latched


def test_stamps_increase_strictly_and_map_the_device_time_onto_the_ros_clock():
    loop, driver, clock, published = make()
    for _ in range(5):
        period(loop, clock, 0.1)
    clock.t -= 3 * T                                # a burst: samples read back to back
    for _ in range(3):
        period(loop, clock, 0.1)
    stamps = [s.stamp_ns for s in published]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    # The fake device stamps 0.2 ms before the read; the first sample sets the offset, so its
    # stamp is the ROS time of the read (half a period after the start, see period()).
    assert stamps[0] == WALL0 + int(round((100.0 + T / 2) * 1e9))
    # The burst went back 3 ms on the fake clock: stamps still advanced by the minimum step.
    assert stamps[5] == stamps[4] + 1000


def test_nothing_published_and_drive_disabled_until_the_gate_opens():
    gate = [False]
    loop, driver, clock, published = make(ready=lambda: gate[0])
    for _ in range(3):
        period(loop, clock, 1.0)
    assert published == [] and all(w == (0.0, False) for w in driver.writes)
    assert driver.reads == 3                        # a free-running device is read meanwhile
    gate[0] = True
    period(loop, clock, 1.0)
    assert len(published) == 1 and driver.writes[-1] == (1.0, True)


def test_closing_the_gate_zeroes_the_torque_at_once_and_a_reopened_gate_waits_for_a_command():
    """A managed plant's deactivate (close_gate): zero with the drive disabled at once, nothing
    published while closed although commands arrive; reopened, the drive is enabled only by a
    command that answers a new sample (as at the first start)."""
    gate = [True]
    loop, driver, clock, published = make(ready=lambda: gate[0])
    period(loop, clock, 1.0)
    assert driver.writes[-1] == (1.0, True)
    gate[0] = False
    loop.close_gate()
    assert driver.writes[-1] == (0.0, False)
    n_published, n_writes = len(published), len(driver.writes)
    for _ in range(3):
        period(loop, clock, 1.0)
    assert len(published) == n_published
    assert all(w == (0.0, False) for w in driver.writes[n_writes:])
    gate[0] = True
    clock.t += T / 2
    loop.run_period()                               # the first sample after reopening
    assert len(published) == n_published + 1 and driver.writes[-1] == (0.0, False)
    clock.t += T / 2
    loop.take_command(0.5, clock.wall_ns() - 100)
    assert driver.writes[-1] == (0.5, True)


def test_a_simulation_is_not_read_before_the_gate_opens():
    gate = [False]
    loop, driver, clock, published = make(free_running=False, ready=lambda: gate[0])
    for _ in range(3):
        period(loop, clock)
    assert driver.reads == 0 and published == []


def test_device_error_zero_torque_at_once_latched_after_the_silence_latch():
    loop, driver, clock, _ = make()
    period(loop, clock, 1.0)
    driver.fail_reads = True
    period(loop, clock)
    assert driver.writes[-1][0] == 0.0 and not loop.safety.supervisor.estop_latched
    for _ in range(12):                             # > device_silence_latch = 10 ms
        period(loop, clock)
    assert loop.safety.supervisor.estop_latched and loop.driver_errors == 1
    driver.fail_reads = False
    period(loop, clock, 1.0)
    assert driver.writes[-1] == (0.0, False)        # latched: needs reset_estop
    assert loop.safety.reset()[0]
    period(loop, clock, 1.0)
    assert driver.writes[-1] == (1.0, True)


class SilentDriver(FakeDriver):
    """A UDP-like driver through one silence of the device: while it lasts, each read waits the
    driver's timeout (100 ms; the 4th wait stalls 189 ms, as a loaded host did) and raises; the
    read that the silence's end falls into returns the next sample, reporting the silence on the
    device's clock as the UDP driver does."""

    TIMEOUT = 0.1

    def __init__(self, clock, free_running=True):
        super().__init__(clock, free_running)
        self.silence_until = None
        self.waits = 0

    def read_sample(self):
        if self.silence_until is None:
            return super().read_sample()
        wait = 0.189 if self.waits == 3 else self.TIMEOUT
        self.waits += 1
        if self.clock.t + wait < self.silence_until:
            self.clock.t += wait
            raise DriverError("device not answering")
        self.clock.t, gap, self.silence_until = self.silence_until, self.silence_until - self.start, None
        return RawSample(time_s=self.clock.t, encoder_count=0, strain_volts=0.0, silence_s=gap)

    def go_silent(self, seconds):
        self.start, self.silence_until, self.waits = self.clock.t, self.clock.t + seconds, 0


@pytest.mark.parametrize("silence", [0.30, 0.45, 0.55, 0.60, 0.65, 0.70, 1.2])
def test_every_silence_longer_than_the_latch_latches_whatever_the_ticks(silence):
    """Issue 32: 0.45-0.65 s silences came back on their own, 0.70 s latched, because the
    latch counted from the first error the loop saw and was checked once per driver timeout.
    Now every silence longer than device_silence_latch (0.5 s) latches, measured from the last
    sample, and none shorter does."""
    loop, driver, clock, _ = make(driver_type=SilentDriver, silence_latch=0.5)
    period(loop, clock, 1.0)                         # the drive was enabled before
    driver.go_silent(silence)
    while driver.silence_until is not None:
        period(loop, clock)
    period(loop, clock, 1.0)                         # the device answers again
    latched = loop.safety.supervisor.estop_latched
    assert latched == (silence > 0.5), loop.safety.supervisor.latched
    if latched:
        assert "device" in loop.safety.supervisor.latched
        assert driver.writes[-1] == (0.0, False)
    else:
        assert driver.writes[-1] == (1.0, True)


def test_unexpected_exception_zero_torque_and_the_driver_closed():
    loop, driver, clock, _ = make()
    period(loop, clock, 1.0)
    driver.crash = True
    loop.run()                                      # returns: the loop stopped
    assert driver.writes[-1] == (0.0, False) and driver.closed
    assert loop.exit_code == 1 and loop.stopped
    n = len(driver.writes)
    loop.take_command(1.0, clock.wall_ns())
    assert len(driver.writes) == n or driver.writes[-1][0] == 0.0


def test_lockstep_one_step_per_command_no_rate_limit_same_stamp_on_republish():
    limits = SafetyLimits(torque_limit=2.0, torque_rate_limit=math.inf, command_reject_limit=5.0,
                          position_min=-math.inf, position_max=math.inf, watchdog_timeout=WATCHDOG,
                          period=T)
    loop, driver, clock, published = make(lockstep=True, free_running=False, limits=limits)
    loop.take_command(1.0, clock.wall_ns())         # answers nothing yet: never stepped on
    assert driver.reads == 0 and loop.unexpected_commands == 1
    loop.poll_lockstep()
    assert driver.reads == 1 and len(published) == 1
    clock.t += 10.0                                 # far beyond the watchdog: no real time here
    loop.take_command(1.9, clock.wall_ns())
    assert driver.writes[-1] == (1.9, True) and driver.reads == 2
    loop.poll_lockstep()                            # within lockstep_timeout: nothing
    assert len(published) == 2
    clock.t += 1.0
    loop.poll_lockstep()
    assert len(published) == 3 and published[2] == published[1] and loop.republished == 1
    loop.take_command(-4.0, clock.wall_ns())
    assert driver.writes[-1] == (-2.0, True)        # clamped, not rate limited


def test_rate_limit_bounds_the_applied_torque_from_one_period_to_the_next():
    """Two writes per period (tick, answer), answers at uneven times: the torque the device
    holds over each period (the period's last write) changes by at most rate * period."""
    rate = 100.0                                     # N m/s: 0.1 N m per 1 ms period
    limits = SafetyLimits(torque_limit=2.0, torque_rate_limit=rate, command_reject_limit=5.0,
                          position_min=-0.4, position_max=0.4, watchdog_timeout=WATCHDOG,
                          period=T)
    loop, driver, clock, _ = make(limits=limits)
    held = []
    start = clock.t
    for k in range(20):
        # Reads every period; answers alternately early and late in it: between two answers
        # up to 1.9 periods pass, which a bound per write (dt capped at one period) would let
        # through as nearly two full steps.
        clock.t = start + k * T
        loop.run_period()
        clock.t = start + (k + (0.05 if k % 2 == 0 else 0.95)) * T
        loop.take_command(1.5, clock.wall_ns() - 100)
        held.append(driver.writes[-1][0])
    steps = [b - a for a, b in zip([0.0] + held, held)]
    assert max(steps) <= rate * T + 1e-12           # round-off of the bound (see safety.py)
    assert held[-1] == pytest.approx(min(1.5, 20 * rate * T))   # and it does ramp up


# -------------------------------------------------------------- the deadline budget (real time)
def _with_budget(share, gap):
    from flexlink_plant.deadline_budget import DeadlineBudget
    loop, driver, clock, published = make()
    loop.deadline = DeadlineBudget(T, max_missed_share=share, max_gap_s=gap, min_periods=100)
    return loop, driver, clock, published


def test_a_loop_beyond_its_missed_share_stops_at_zero_torque_with_exit_code_3():
    """Every other period unanswered (50 %) against a 10 % budget: judged from period 100 on,
    the loop stops there (not earlier: the share is not judged before min_periods), writes zero
    torque, and says why."""
    from flexlink_plant.deadline_budget import DEADLINE_EXIT
    loop, driver, clock, _ = _with_budget(0.10, 0.0)
    k = 0
    while not loop.stopped and k < 1000:
        period(loop, clock, 1.0 if k % 2 == 0 else None)
        k += 1
    assert loop.stopped and loop.exit_code == DEADLINE_EXIT
    # Period k is judged when sample k+1 is due; 100 periods are judged at k = 100.
    assert k == 101, k
    assert driver.writes[-1] == (0.0, False)
    assert "did not keep up" in loop.failure and "10 %" in loop.failure
    assert loop.safety.supervisor.present    # ERROR on the plant's diagnostics
    # Commands after the stop are not applied.
    loop.take_command(1.0, clock.wall_ns())
    assert driver.writes[-1][0] == 0.0


def test_a_stall_of_the_loop_itself_counts_its_lost_periods_and_the_gap_trips():
    """The loop thread stalls 0.3 s (300 periods that never ran): they count as periods and as
    missed (so the share stays a share), and the 0.25 s gap budget stops the run."""
    loop, driver, clock, _ = _with_budget(1.0, 0.25)
    for _ in range(10):
        period(loop, clock, 0.5)
    clock.t += 0.3
    period(loop, clock, 0.5)
    budget = loop.deadline
    assert loop.stopped and "s without a fresh command" in loop.failure
    # The first period opens the start gate (not judged); 9 answered periods, then one that
    # ends 0.3 s + T after the last: 301 periods, of which 300 never ran.
    assert (budget.periods, budget.missed) == (9 + 301, 300)
    assert 0.0 <= budget.missed_pct <= 100.0
    assert driver.writes[-1] == (0.0, False)


def test_the_missed_share_is_a_share_of_the_periods_by_construction():
    """Any sequence of answered / unanswered periods and stalls: missed <= periods, so the
    percentage is never above 100 (bench_loop.py once printed 908 %)."""
    import random

    from flexlink_plant.deadline_budget import DeadlineBudget
    rng = random.Random(1)
    budget = DeadlineBudget(T, max_missed_share=1.0, max_gap_s=0.0)
    t, reference_periods, reference_missed = 0.0, 0, 0
    for _ in range(5000):
        # A period of 1 T, or a stall of several T (the periods between never ran).
        elapsed = 1 if rng.random() < 0.9 else rng.randint(2, 50)
        t += elapsed * T
        answered = rng.random() < 0.5
        budget.period_ended(t, answered)
        reference_periods += elapsed
        reference_missed += (elapsed - 1) + (not answered)
        assert budget.missed <= budget.periods
    # An independent count of the same sequence.
    assert (budget.periods, budget.missed) == (reference_periods, reference_missed)
    assert 0.0 <= budget.missed_pct <= 100.0


def test_bench_loop_overrun_is_the_plants_deadline_account_within_0_and_100():
    """bench/bench_loop.py's overrun_pct: the missed periods between two sim_node statuses,
    over the periods between them (the same counter pair), so never above 100 %."""
    import importlib.util
    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parents[2] / "bench"
    sys.path.insert(0, str(bench))
    try:
        spec = importlib.util.spec_from_file_location("bench_loop_under_test",
                                                      bench / "bench_loop.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(bench))
    first = {"deadline.periods": "1000", "deadline.missed": "40"}
    last = {"deadline.periods": "16000", "deadline.missed": "15040"}   # every period missed
    assert module.deadline_overrun_pct(first, last) == 100.0
    last["deadline.missed"] = "1540"
    assert module.deadline_overrun_pct(first, last) == 10.0
    with pytest.raises(ValueError, match="no periods"):
        module.deadline_overrun_pct(first, first)
