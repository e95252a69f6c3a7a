"""The no-stale-command rule on fake clocks (steady seconds, wall nanoseconds)."""
import pytest

from flexlink_plant.stale_command import BEFORE_RESUME, BEFORE_TRIP, HELD_OFF, StaleCommandGate

TIMEOUT = 0.05
T = 1e-3
WALL0 = 1_700_000_000_000_000_000     # an arbitrary wall-clock origin [ns]


def wall(t):
    return WALL0 + int(round(t * 1e9))


def test_no_stall_admits_everything():
    gate = StaleCommandGate(TIMEOUT)
    for k in range(100):
        gate.tick(k * T, wall(k * T))
        assert gate.admit(wall(k * T) - 10**6, k * T + 0.5 * T)   # 1 ms old: fine
    assert gate.stalls == 0 and gate.discarded == 0


def test_commands_published_before_the_resume_are_discarded():
    gate = StaleCommandGate(TIMEOUT)
    gate.tick(0.0, wall(0.0))
    # held off 0.8 s (SIGSTOP); the commander published up to 0.3 s and then died
    assert not gate.admit(wall(0.3), 0.8)          # loop not yet ticked: held off, nothing new
    gate.tick(0.8, wall(0.8))
    assert gate.stalls == 1
    assert not gate.admit(wall(0.3), 0.8001)       # queued before the stop
    assert not gate.admit(wall(0.79), 0.8002)      # published during the stop
    assert not gate.admit(None, 0.8003)            # cannot show it is new
    assert gate.admit(wall(0.8005), 0.8006)        # published after the resume
    assert gate.discarded == 4


def test_a_gap_at_the_timeout_is_not_a_stall():
    """The watchdog accepts a command up to TIMEOUT old, so a hold-off of exactly TIMEOUT
    cannot make one stale."""
    gate = StaleCommandGate(TIMEOUT)
    gate.tick(0.0, wall(0.0))
    gate.tick(TIMEOUT, wall(TIMEOUT))
    assert gate.admit(wall(0.0) - 1, TIMEOUT) and gate.stalls == 0


def test_commands_keep_arriving_while_the_loop_is_stuck():
    """Commands taken by the executor while only the loop thread is stuck do not hide the
    stall from the loop's next tick, and none is admitted meanwhile."""
    gate = StaleCommandGate(TIMEOUT)
    gate.tick(0.0, wall(0.0))
    for k in range(1, 200):
        t = k * 1e-3
        ok = gate.admit(wall(t), t)
        assert ok == (t <= TIMEOUT)
    gate.tick(0.2, wall(0.2))
    assert gate.stalls == 1 and not gate.admit(wall(0.199), 0.2001)


def test_a_watchdog_trip_discards_what_was_published_before_it():
    gate = StaleCommandGate(TIMEOUT)
    for k in range(80):
        gate.tick(k * T, wall(k * T))
    gate.watchdog_tripped(wall(0.0795))            # the loop ran, no command came for 50 ms
    assert gate.stalls == 0 and gate.stale_before_ns == wall(0.0795)
    assert not gate.admit(wall(0.0295), 0.0796)    # the last one before the silence, taken late
    assert gate.last_discard == BEFORE_TRIP
    assert not gate.admit(None, 0.0797)            # cannot show it is new
    assert gate.admit(wall(0.0796), 0.0798)        # published after the trip
    assert gate.discarded == 2


def test_the_barrier_never_moves_back():
    """A trip reported with an earlier wall time (a wall-clock step back) keeps the later
    barrier: what was stale stays stale."""
    gate = StaleCommandGate(TIMEOUT)
    gate.tick(0.0, wall(0.0))
    gate.tick(0.8, wall(0.8))                      # a stall: barrier at the resume
    gate.watchdog_tripped(wall(0.5))
    assert gate.stale_before_ns == wall(0.8)
    assert not gate.admit(wall(0.6), 0.8001) and gate.last_discard == BEFORE_RESUME
    gate.watchdog_tripped(wall(0.9))
    assert gate.stale_before_ns == wall(0.9)
    assert not gate.admit(wall(0.85), 0.8002) and gate.last_discard == BEFORE_TRIP


def test_a_command_taken_while_the_loop_is_held_off_says_so():
    gate = StaleCommandGate(TIMEOUT)
    gate.tick(0.0, wall(0.0))
    assert not gate.admit(wall(0.1), 0.1) and gate.last_discard == HELD_OFF


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_timeout_refused(bad):
    with pytest.raises(ValueError, match="stall_timeout must be a finite number"):
        StaleCommandGate(bad)
