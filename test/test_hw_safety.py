"""Unit tests of the bridge's ROS-free safety logic, encoder decoding and strain bias."""
import math

import pytest

from flexlink_hw.encoder import EncoderConfig, EncoderDecoder
from flexlink_plant.safety import SafetyLimits, SafetySupervisor
from flexlink_hw.strain import StrainBiasEstimator, strain_from_volts

T = 1e-3
LIMITS = SafetyLimits(torque_limit=5.0, torque_rate_limit=1000.0, command_reject_limit=50.0,
                      position_min=-0.4, position_max=0.4, watchdog_timeout=0.05, period=T)


def run(sup, command, n, position=0.0, t0=0.0):
    """Submit `command` every period for n periods; return the outputs and the end time."""
    out = []
    t = t0
    for _ in range(n):
        t += T
        if command is not None:
            sup.submit_command(command, t)
        out.append(sup.output(position, t))
    return out, t


def test_zero_torque_before_any_command():
    sup = SafetySupervisor(LIMITS)
    assert sup.output(0.0, 0.0).torque == 0.0
    assert sup.watchdog_tripped


def test_rate_limit_ramps_and_torque_limit_clamps():
    sup = SafetySupervisor(LIMITS)
    out, _ = run(sup, 20.0, 10)
    # 1000 N m/s * 1 ms = 1 N m per period: 1, 2, 3, 4, 5, then held at the 5 N m clamp
    # (the step 4 -> 5 is exactly the bound, so only the first four were rate-limited).
    assert [o.torque for o in out] == pytest.approx([1, 2, 3, 4, 5, 5, 5, 5, 5, 5], abs=1e-9)
    assert all(o.torque_clamped for o in out)
    assert sup.counters.rate_limited == 4 and sup.counters.torque_clamped == 10


def test_rate_limit_holds_between_two_writes_in_one_period():
    sup = SafetySupervisor(LIMITS)
    run(sup, 0.0, 3)
    sup.submit_command(5.0, 0.0031)
    a = sup.output(0.0, 0.0031).torque      # 0.1 ms after the last output: 0.1 N m allowed
    b = sup.output(0.0, 0.0040).torque      # 0.9 ms later: 0.9 N m more
    assert a == pytest.approx(0.1, abs=1e-9) and b == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, "x", None])
def test_nonfinite_commands_rejected_counted_and_not_applied(bad):
    sup = SafetySupervisor(LIMITS)
    run(sup, 0.5, 1)
    verdict = sup.submit_command(bad, 0.0011)
    assert not verdict.accepted and "finite" in verdict.reason or "number" in verdict.reason
    assert sup.counters.rejected_nonfinite == 1
    assert sup.output(0.0, 0.0012).torque == pytest.approx(0.5)


def test_out_of_range_command_rejected_with_range_in_message():
    sup = SafetySupervisor(LIMITS)
    verdict = sup.submit_command(51.0, 0.0)
    assert not verdict.accepted and "[-50, 50]" in verdict.reason
    assert sup.counters.rejected_out_of_range == 1
    assert sup.output(0.0, 0.001).torque == 0.0   # nothing valid was ever commanded


def test_watchdog_trips_then_recovers_with_ramp():
    sup = SafetySupervisor(LIMITS)
    out, t = run(sup, 0.5, 5)
    assert out[-1].torque == pytest.approx(0.5)
    # Commands stop: still 0.5 until the timeout, zero after it (at once, no ramp down).
    out, t = run(sup, None, 60, t0=t)
    tripped = [i for i, o in enumerate(out) if o.torque == 0.0]
    assert tripped and tripped[0] in (49, 50)   # 50 ms timeout; +-1 period for float rounding
    assert all(o.torque == 0.0 for o in out[tripped[0]:])
    assert sup.counters.watchdog_trips == 1
    out, _ = run(sup, 3.0, 4, t0=t)
    assert [o.torque for o in out] == pytest.approx([1.0, 2.0, 3.0, 3.0])


def test_soft_limit_violation_latches_until_reset_inside_the_limits():
    sup = SafetySupervisor(LIMITS)
    _, t = run(sup, 1.0, 2, position=0.0)
    out = sup.output(0.41, t + T)                          # beyond max: latched stop
    assert out.torque == 0.0 and out.position_limited and not sup.drive_enabled
    sup.submit_command(-1.0, t + 2 * T)
    assert sup.output(0.39, t + 3 * T).torque == 0.0       # back inside: still latched
    sup.output(0.41, t + 4 * T)
    ok, msg = sup.reset_estop()
    assert not ok and "soft_limit" in msg and "23.49 deg" in msg   # 0.41 rad, named
    sup.output(0.0, t + 5 * T)
    ok, msg = sup.reset_estop()
    assert ok and "soft_limit" in msg and sup.drive_enabled
    assert sup.output(math.nan, t + 6 * T).torque == 0.0   # unknown angle: latched too
    assert "not finite" in sup.latched["soft_limit"]


def test_estop_latches_until_reset_and_then_needs_a_new_command():
    sup = SafetySupervisor(LIMITS)
    _, t = run(sup, 1.0, 3)
    sup.trigger_estop("test")
    out, t = run(sup, 1.0, 5, t0=t)
    assert all(o.torque == 0.0 and o.estop for o in out)
    ok, msg = sup.reset_estop()
    assert ok and "new torque command" in msg
    assert sup.output(0.0, t + T).torque == 0.0            # old command does not come back
    out, _ = run(sup, 1.0, 2, t0=t + T)
    assert out[-1].torque == pytest.approx(1.0)


@pytest.mark.parametrize("name, message", [
    ("drive_fault", "drive reports a fault"),
    ("device", "device not answering for 0.1 s"),
])
def test_fault_latches_and_reset_is_refused_while_it_persists(name, message):
    sup = SafetySupervisor(LIMITS)
    _, t = run(sup, 1.0, 3)
    sup.set_condition(name, message)
    assert sup.output(0.0, t + T).torque == 0.0 and not sup.drive_enabled
    ok, msg = sup.reset_estop()
    assert not ok and name in msg and message in msg
    sup.set_condition(name, "")                            # gone, but still latched:
    out, t = run(sup, 1.0, 3, t0=t + T)                    # fresh commands give no torque
    assert all(o.torque == 0.0 for o in out)
    ok, msg = sup.reset_estop()
    assert ok and name in msg
    assert sup.output(0.0, t + T).torque == 0.0            # the old command does not come back
    out, _ = run(sup, 1.0, 1, t0=t + 2 * T)
    assert out[0].torque == pytest.approx(1.0)             # ramps from zero: 1 N m per period


def test_condition_before_the_drive_was_enabled_blocks_without_latching():
    sup = SafetySupervisor(LIMITS)
    sup.set_condition("device", "not answering yet", latch=False)
    out, t = run(sup, 1.0, 2)
    assert all(o.torque == 0.0 for o in out)
    assert not sup.reset_estop()[0]
    sup.set_condition("device", "")
    out, _ = run(sup, 1.0, 1, t0=t)
    assert out[0].torque == pytest.approx(1.0)


def test_last_rejection_lasts_until_a_valid_command():
    sup = SafetySupervisor(LIMITS)
    sup.submit_command(math.inf, 0.0)
    assert "not finite" in sup.last_rejection
    sup.submit_command(1e6, 0.0)
    assert "outside the accepted range" in sup.last_rejection
    sup.submit_command(0.5, 0.0)
    assert sup.last_rejection == ""


@pytest.mark.parametrize("kwargs, word", [
    (dict(torque_limit=-1.0), "torque_limit"),
    (dict(command_reject_limit=1.0), "command_reject_limit"),
    (dict(position_min=0.5, position_max=0.1), "position_min"),
    (dict(watchdog_timeout=math.nan), "watchdog_timeout"),
])
def test_bad_limits_named_in_error(kwargs, word):
    with pytest.raises(ValueError, match=word):
        SafetyLimits(**kwargs)


# -- encoder ---------------------------------------------------------------------------------
def test_encoder_resolution_is_4000_cpr_x4():
    dec = EncoderDecoder(EncoderConfig(zero_at_start=False))
    assert dec.config.counts_per_rev == 16000
    assert dec.update(16000).position == pytest.approx(2 * math.pi)
    assert math.degrees(EncoderConfig().rad_per_count) == pytest.approx(0.0225)


@pytest.mark.parametrize("bits", [16, 32])
def test_encoder_unwraps_counter_both_ways(bits):
    mod = 1 << bits
    dec = EncoderDecoder(EncoderConfig(counter_bits=bits, zero_at_start=True, offset_rad=0.1))
    start = mod - 5
    counts = [start + k for k in range(12)] + [start + 11 - k for k in range(20)]
    readings = [dec.update(c % mod) for c in counts]
    unwrapped = [r.count - readings[0].count for r in readings]
    assert unwrapped == [c - start for c in counts]
    assert readings[0].position == pytest.approx(0.1)
    assert readings[11].position == pytest.approx(0.1 + 11 * 2 * math.pi / 16000)


def test_encoder_velocity_converges_to_the_slope_and_handles_a_lost_sample():
    dec = EncoderDecoder(EncoderConfig(velocity_cutoff_hz=50.0, period_s=T))
    # 10 counts per ms = 3.93 rad/s; after 10 filter time constants (32 ms) the lag is gone.
    for k in range(100):
        r = dec.update(10 * k)
    slope = 10 * 2 * math.pi / 16000 / T
    assert r.velocity == pytest.approx(slope, rel=1e-6)
    r = dec.update(10 * 101, dt=2 * T)     # one sample lost: dt from the device time stamps
    assert r.velocity == pytest.approx(slope, rel=1e-6)


def test_encoder_config_errors():
    with pytest.raises(ValueError, match="decoding"):
        EncoderConfig(decoding=3)
    with pytest.raises(ValueError, match="Nyquist"):
        EncoderConfig(velocity_cutoff_hz=600.0, period_s=1e-3)


# -- strain ------------------------------------------------------------------------------------
def test_strain_bias_restarts_when_the_link_moves():
    est = StrainBiasEstimator(n_samples=4, rest_tolerance_counts=2)
    for v, c in [(9.0, 0), (9.0, 10)]:          # moved 10 counts: the 9 V sample is discarded
        est.add(v, c)
    assert est.restarts == 1 and not est.done
    for v in (1.0, 1.2, 0.8):
        est.add(v, 11)
    assert est.done and est.bias_volts == pytest.approx((9.0 + 1.0 + 1.2 + 0.8) / 4)
    assert strain_from_volts(2.0, 1.0, 5000.0) == pytest.approx(2e-4)
