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


def make(lockstep=False, free_running=True, ready=lambda: True, limits=LIMITS):
    clock = Clock()
    driver = FakeDriver(clock, free_running)
    published = []
    loop = PlantLoop(driver, PlantSafety(limits), T,
                     convert=lambda raw: Measurement(raw.encoder_count * 1e-3, 0.0, 0.0),
                     publish=published.append, ready=ready, lockstep=lockstep,
                     device_silence_latch=0.01, steady=clock.steady, wall_ns=clock.wall_ns,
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
