"""PlantSafety, the safety path both plants share, on fake clocks."""
import math

import pytest

from flexlink_plant.loop_statistics import ERROR, OK, WARN
from flexlink_plant.plant_safety import PlantSafety
from flexlink_plant.safety import SafetyLimits

T = 1e-3
LIMITS = SafetyLimits(torque_limit=2.0, torque_rate_limit=1e6, command_reject_limit=5.0,
                      position_min=-0.4, position_max=0.4, watchdog_timeout=0.05, period=T)
WALL0 = 1_800_000_000_000_000_000


def wall(t):
    return WALL0 + int(round(t * 1e9))


def step(plant, t, command=None, position=0.0):
    """One period at steady time t: an optional command published just before, then a tick."""
    if command is not None:
        plant.take_command(command, wall(t) - 1000, t)
    plant.tick(t, wall(t))
    return plant.output(position, t, wall(t))


def test_diagnostics_meaning_warn_while_rejected_then_ok_once_valid_commands_return():
    plant = PlantSafety(LIMITS)
    assert plant.level(watchdog=False)[0] == OK
    assert plant.level()[0] == WARN                          # nothing commanded: watchdog
    assert step(plant, 0.0, 1.0).torque == 1.0
    assert plant.level()[0] == OK
    for k, bad in enumerate([math.nan, math.inf, -math.inf, 1e6, 5.0001]):
        verdict = plant.take_command(bad, wall(0.001 * (k + 1)), 0.001 * (k + 1))
        assert not verdict.accepted
        level, message = plant.level()
        assert level == WARN and "rejected" in message
    assert step(plant, 0.006).torque == 1.0                  # the last valid command holds
    assert step(plant, 0.007, 4.9999).torque == 2.0          # just inside: clamped
    assert plant.level()[0] == OK
    kv = plant.key_values()
    assert kv["safety.rejected_nonfinite"] == 3 and kv["safety.rejected_out_of_range"] == 2
    assert kv["safety.torque_clamped"] == 1 and kv["safety.rejected_stale"] == 0


def test_estop_is_error_until_reset_then_needs_a_new_command():
    plant = PlantSafety(LIMITS)
    step(plant, 0.0, 1.0)
    assert plant.estop()[0]
    assert step(plant, 0.001, 1.0).torque == 0.0
    assert plant.level()[0] == ERROR
    ok, message = plant.reset()
    assert ok and "new torque command" in message
    assert step(plant, 0.002).torque == 0.0
    assert step(plant, 0.003, 1.0).torque == 1.0
    assert plant.reset() == (True, "nothing was latched")


def test_stall_discards_what_was_published_before_the_resume():
    plant = PlantSafety(LIMITS)
    step(plant, 0.0, 1.0)
    # the loop is held off 0.8 s; the commander published until 0.3 s
    assert not plant.take_command(1.0, wall(0.3), 0.8).accepted
    out = step(plant, 0.8)
    assert out.torque == 0.0 and out.watchdog_tripped
    assert not plant.take_command(1.0, wall(0.3), 0.8001).accepted
    assert step(plant, 0.801).torque == 0.0
    assert step(plant, 0.802, 0.5).torque == 0.5            # published after the resume
    assert plant.key_values()["safety.rejected_stale"] == 2
    assert plant.key_values()["safety.stalls"] == 1


def test_a_watchdog_trip_makes_earlier_commands_stale_in_real_time_only():
    """The trip's barrier needs the wall time of the trip, which the real-time loop passes;
    lock-step passes none (its watchdog never fires: a command is applied as it arrives)."""
    plant = PlantSafety(LIMITS)
    plant.take_command(1.0, wall(0.0) - 1000, 0.0)
    plant.tick(0.0, wall(0.0))
    assert plant.output(0.0, 0.0, wall(0.0)).torque == 1.0
    plant.tick(0.051, wall(0.051))
    out = plant.output(0.0, 0.051, wall(0.051))
    assert out.torque == 0.0 and out.watchdog_tripped
    verdict = plant.take_command(1.0, wall(0.001), 0.052)
    assert not verdict.accepted
    assert verdict.reason == "published before the watchdog zeroed the torque"
    assert plant.level()[0] == WARN
    plant.tick(0.0521, wall(0.0521))
    assert plant.output(0.0, 0.0521, wall(0.0521)).torque == 0.0   # still tripped: no new barrier
    assert plant.take_command(0.5, wall(0.0515), 0.0522).accepted
    kv = plant.key_values()
    assert kv["safety.rejected_stale"] == 1 and kv["safety.watchdog_trips"] == 1

    lockstep = PlantSafety(LIMITS)
    lockstep.take_command(1.0, None, 0.0)
    assert lockstep.output(0.0, 0.0).torque == 1.0
    assert lockstep.output(0.0, 0.051).watchdog_tripped      # no wall time: no barrier
    assert lockstep.take_command(1.0, None, 0.052).accepted


@pytest.mark.parametrize("position", [0.41, -0.41, math.nan])
def test_soft_limit_is_a_latched_error(position):
    plant = PlantSafety(LIMITS)
    step(plant, 0.0, 1.0)
    assert step(plant, 0.001, 1.0, position=position).torque == 0.0
    assert plant.level()[0] == ERROR
    assert not plant.reset()[0]
    step(plant, 0.002, 1.0, position=0.0)
    assert plant.reset()[0]


def test_watchdog_timeout_can_change_at_run_time():
    plant = PlantSafety(LIMITS)
    step(plant, 0.0, 1.0)
    assert step(plant, 0.04).torque == 1.0                  # 40 ms old: inside 50 ms
    plant.set_watchdog_timeout(0.02)
    assert step(plant, 0.041).torque == 0.0                 # now beyond 20 ms
    assert plant.gate.stall_timeout == 0.02
