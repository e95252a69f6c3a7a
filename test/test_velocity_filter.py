"""The one velocity filter both plants publish, checked against independent formulations."""
import math

import numpy as np
import pytest
from scipy import signal

from flexlink_hw.encoder import EncoderConfig, EncoderDecoder
from flexlink_plant.velocity_filter import VelocityFilter
from flexlink_sim.sensors import VelocityFilter as SimVelocityFilter


def test_ramp_response_is_the_sampled_continuous_step_response():
    """A ramp of slope s from rest makes the backward difference a step of height s; the exactly
    discretised low-pass must then equal the continuous step response s (1 - exp(-w t)) at the
    sample instants. Tolerance: float round-off over 200 recursions (~1e-13 relative)."""
    dt, fc, s = 1e-3, 50.0, 0.7
    f = VelocityFilter(dt, fc)
    f.reset(0.0)
    got = [f.update(s * k * dt) for k in range(1, 201)]
    t = np.arange(1, 201) * dt
    expected = s * (1.0 - np.exp(-2.0 * math.pi * fc * t))
    np.testing.assert_allclose(got, expected, rtol=1e-11, atol=1e-13)


def test_variable_dt_matches_zero_order_hold_discretisation():
    """With the sample times given, each step must be the ZOH discretisation (scipy) of
    w / (s + w) driven by the difference quotient, held over that step: a lost sample (dt = 2 T)
    therefore does not double the velocity. Tolerance: round-off of scipy's matrix exponential."""
    fc, dt = 30.0, 1e-3
    w = 2.0 * math.pi * fc
    rng = np.random.default_rng(3)
    steps = rng.choice([dt, 2 * dt, 0.7 * dt, 1.3 * dt], size=300)
    angles = np.cumsum(rng.normal(0.0, 1e-3, size=300))
    f = VelocityFilter(dt, fc)
    f.reset(0.0)
    v_ref, last = 0.0, 0.0
    for h, q in zip(steps, angles):
        ad, bd, _, _, _ = signal.cont2discrete((np.array([[-w]]), np.array([[w]]),
                                                np.array([[1.0]]), np.array([[0.0]])), h, "zoh")
        v_ref = ad[0, 0] * v_ref + bd[0, 0] * (q - last) / h
        last = q
        assert f.update(q, h) == pytest.approx(v_ref, rel=1e-9, abs=1e-12)


def test_both_plants_use_this_filter():
    """The simulator's and the bridge's velocity are the same object: same numbers for the same
    angles (the bridge through its encoder decoder, 16000 counts/rev)."""
    assert SimVelocityFilter is VelocityFilter
    dec = EncoderDecoder(EncoderConfig(period_s=1e-3, velocity_cutoff_hz=50.0))
    f = VelocityFilter(1e-3, 50.0)
    counts = [0, 3, 9, 14, 22, 22, 30]
    for c in counts:
        reading = dec.update(c)
        assert reading.velocity == f.update(reading.position)


@pytest.mark.parametrize("kwargs, match", [
    ({"dt": 0.0}, "dt must be a positive number"),
    ({"dt": math.nan}, "dt must be a positive number"),
    ({"dt": 1e-3, "cutoff_hz": 500.0}, r"cutoff_hz must be in \(0, 500\) Hz"),
    ({"dt": 1e-3, "cutoff_hz": 0.0}, r"cutoff_hz must be in"),
])
def test_bad_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        VelocityFilter(**kwargs)


def test_bad_step_is_refused():
    f = VelocityFilter(1e-3)
    f.update(0.0)
    with pytest.raises(ValueError, match="dt must be a finite positive"):
        f.update(1.0, -1e-3)
