"""flexlink_plant.pacer.Pacer on a simulated clock: deadlines keep their phase whatever an
iteration costs, a small delay is made up, a large one restarts the schedule (counted)."""
import pytest

from flexlink_plant.pacer import Pacer, lower_timer_slack


class FakeClock:
    """time.monotonic/time.sleep stand-ins: sleeping advances the clock exactly; ``work``
    models an iteration's computing time."""

    def __init__(self):
        self.now = 100.0
        self.sleeps = []

    def __call__(self):
        return self.now

    def sleep(self, seconds):
        assert seconds > 0
        self.sleeps.append(seconds)
        self.now += seconds

    def work(self, seconds):
        self.now += seconds


def test_deadlines_keep_their_phase_whatever_each_iteration_costs():
    clock = FakeClock()
    pacer = Pacer(0.001, clock=clock, sleep=clock.sleep)
    starts = []
    for cost in [0.0002, 0.0009, 0.0, 0.0005] * 5:
        assert pacer.wait() == pytest.approx(0.0, abs=1e-12)
        starts.append(clock.now)
        clock.work(cost)
    # Iteration k starts at start + k * period exactly (1e-9 s: float rounding of 100 s + k ms).
    assert starts == pytest.approx([100.0 + k * 0.001 for k in range(20)], abs=1e-9)
    assert pacer.restarts == 0


def test_a_late_iteration_is_made_up_and_a_very_late_one_restarts_the_schedule():
    clock = FakeClock()
    pacer = Pacer(0.001, clock=clock, sleep=clock.sleep)
    pacer.wait()                      # t = 100.000: the schedule starts
    clock.work(0.0015)                # overran by half a period
    assert pacer.wait() == pytest.approx(0.0005)      # next deadline 100.001 already passed
    assert pacer.wait() == pytest.approx(0.0)         # ... and the one after is on time again
    assert clock.now == pytest.approx(100.002)
    clock.work(0.0035)                # 2.5 periods late: not run back to back, restarted
    assert pacer.wait() == pytest.approx(0.0025)
    assert pacer.restarts == 1
    assert pacer.lost_periods == pytest.approx(2.5)   # the schedule now runs 2.5 periods behind
    assert pacer.wait() == pytest.approx(0.0)
    assert clock.now == pytest.approx(100.0055 + 0.001)   # the new phase is the restart time


def test_resync_starts_the_schedule_anew_without_counting_the_pause_before():
    clock = FakeClock()
    pacer = Pacer(0.001, clock=clock, sleep=clock.sleep)
    pacer.wait()
    clock.work(0.0305)                # a 30 ms pause before the loop proper starts ...
    pacer.wait()
    assert pacer.restarts == 1        # ... counted by the schedule then running
    pacer.resync()
    assert pacer.wait() == 0.0        # the new schedule starts now ...
    start = clock.now
    assert pacer.wait() == pytest.approx(0.0)
    assert clock.now == pytest.approx(start + 0.001)   # ... and keeps its phase from here
    assert pacer.restarts == 0 and pacer.lost_periods == 0.0


def test_iterations_and_lost_periods_add_up_to_the_window_whatever_the_stalls():
    # Random work per iteration, now and then a stall of up to 12 periods (a VM's host takes
    # the CPU away): every period of the window is either run or counted lost. The bound is one
    # period at each end of the window (where the last iteration falls in its period).
    import random
    rng = random.Random(7)
    clock = FakeClock()
    period = 0.002
    pacer = Pacer(period, clock=clock, sleep=clock.sleep)
    start = clock.now
    iterations = 0
    for _ in range(20000):
        pacer.wait()
        iterations += 1
        stall = rng.random() < 0.003
        clock.work(rng.uniform(1.0, 12.0) * period if stall else rng.uniform(0.0, 1.4) * period)
    window = clock.now - start
    assert pacer.restarts > 20          # the stalls did restart the schedule
    assert iterations + pacer.lost_periods == pytest.approx(window / period, abs=2.0)
    # Without the lost periods the count would be off by far more than the bound.
    assert window / period - iterations > 50


@pytest.mark.parametrize("kwargs", [{"period": 0.0}, {"period": -1e-3},
                                    {"period": 1e-3, "max_lag_periods": 0.0}])
def test_bad_settings_are_refused_with_the_value(kwargs):
    with pytest.raises(ValueError, match="must be > 0"):
        Pacer(**kwargs)


def test_timer_slack_is_lowered_on_linux_and_harmless_elsewhere():
    import subprocess
    import sys
    # In a fresh process, on its main thread: /proc/self/timerslack_ns shows that thread's
    # slack (Linux default 50000 ns).
    code = ("from flexlink_plant.pacer import lower_timer_slack; ok = lower_timer_slack(1); "
            "import sys; slack = open('/proc/self/timerslack_ns').read().strip() "
            "if sys.platform.startswith('linux') else '-'; print(ok, slack)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    if sys.platform.startswith("linux"):
        assert out.stdout.split() == ["True", "1"], out
    else:
        assert out.stdout.split() == ["False", "-"], out


_GIL_PROBE = """
import statistics, sys, threading, time
from flexlink_plant.pacer import shorten_gil_switch_interval
if sys.argv[1] == "short":
    shorten_gil_switch_interval()
def busy(stop):                  # pure Python: holds the GIL until forced to drop it
    while not stop.is_set():
        pass
lateness = []
for _ in range(15):
    stop = threading.Event()
    worker = threading.Thread(target=busy, args=(stop,))
    worker.start()
    time.sleep(0.002)            # the worker is spinning now
    deadline = time.perf_counter() + 0.001
    time.sleep(0.001)            # releases the GIL; waking up needs it back
    lateness.append(time.perf_counter() - deadline)
    stop.set()
    worker.join()
print(sys.getswitchinterval(), statistics.median(lateness))
"""


def test_a_short_gil_switch_interval_lets_a_waking_loop_thread_in_while_another_runs_python():
    # A thread sleeping to its deadline while another thread spins in Python: with Python's
    # default 5 ms switch interval it gets the GIL back only after ~5 ms; after
    # shorten_gil_switch_interval() (0.2 ms) within a fraction of a millisecond (medians of 15
    # trials). Asserted: the interval each mode runs with.
    import subprocess
    import sys
    runs = {}
    for mode in ("default", "short"):
        out = subprocess.run([sys.executable, "-c", _GIL_PROBE, mode], capture_output=True,
                             text=True, check=True, timeout=60)
        interval, late = map(float, out.stdout.split())
        runs[mode] = (interval, late)
    assert runs["default"][0] == pytest.approx(0.005)
    assert runs["short"][0] == pytest.approx(2e-4, abs=2e-6)   # stored in whole microseconds
    # How late the waking thread gets the GIL is a speed, and on a loaded machine the kernel's
    # scheduling adds its own delay to both: printed here, measured in bench/ (medians over
    # many runs), not asserted.
    print(f"GIL hand-over lateness (median of 15): default {runs['default'][1] * 1e3:.2f} ms, "
          f"short {runs['short'][1] * 1e3:.2f} ms")


def test_the_gil_switch_interval_is_never_raised_and_a_bad_value_is_refused():
    import sys
    from flexlink_plant.pacer import shorten_gil_switch_interval
    before = sys.getswitchinterval()
    try:
        sys.setswitchinterval(1e-4)
        # Kept, not raised (Python stores the interval in whole microseconds: 1e-4 reads 99 us).
        assert shorten_gil_switch_interval(2e-4) == pytest.approx(1e-4, abs=2e-6)
        with pytest.raises(ValueError, match="must be > 0, got 0.0"):
            shorten_gil_switch_interval(0.0)
    finally:
        sys.setswitchinterval(before)
