"""The simulated rig's sensors and actuator (ROS-free): encoder, strain channel, saturation."""
import math

import numpy as np
import pytest

from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_sim import COUNTS_PER_REV, EncoderModel, RigConfig, SimulatedRig, VelocityFilter

RESOLUTION = 2 * math.pi / 16000      # 4000 cpr x4 quadrature


@pytest.fixture(scope="module")
def model():
    return FlexibleLinkModel(LinkParameters())


def test_encoder_resolution_and_truncation():
    enc = EncoderModel()
    assert COUNTS_PER_REV == 16000
    assert math.isclose(math.degrees(enc.resolution), 0.0225)
    rng = np.random.default_rng(3)
    for angle in rng.uniform(-0.5, 0.5, 200):
        count = enc.counts(angle)
        # A counter truncates: the reported angle is at most one count below the true one.
        assert enc.angle(count) <= angle < enc.angle(count) + RESOLUTION
    assert enc.counts(0.0) == 0 and enc.counts(-1e-9) == -1
    assert enc.counts(math.radians(0.0225) * 10 + 1e-12) == 10
    with pytest.raises(ValueError, match="counts_per_rev must be a positive integer"):
        EncoderModel(0)


def test_rig_reports_quantised_angle(model):
    rig = SimulatedRig(model, RigConfig(strain_noise=False))
    s = rig.reset(math.radians(15.0))
    assert s.encoder_count == math.floor(math.radians(15.0) / RESOLUTION)
    assert math.isclose(s.position, s.encoder_count * RESOLUTION)
    assert 0 <= math.radians(15.0) - s.position < RESOLUTION


def test_holding_torque_keeps_the_link_at_rest(model):
    """reset() applies the torque that holds the equilibrium; commanding it keeps the link
    still (the equilibrium is exact: drift below 1e-9 rad over 1 s, far under one count)."""
    rig = SimulatedRig(model, RigConfig(strain_noise=False))
    q0 = math.radians(-20.0)
    rig.reset(q0)
    hold = model.equilibrium(q0).torque
    assert math.isclose(rig.applied_torque, hold)
    for _ in range(1000):
        s = rig.step(hold)
    assert abs(s.true_state[model.q_index] - q0) < 1e-9
    assert abs(s.strain) < 1e-12          # bias taken at start-up, no noise
    assert abs(s.velocity) < 1e-9


def test_torque_saturation_and_non_finite_commands(model):
    rig = SimulatedRig(model, RigConfig(strain_noise=False))
    rig.reset(0.0)
    limit = model.params.torque_limit
    assert rig.step(50.0).effort == limit
    assert rig.step(-1e9).effort == -limit
    assert rig.step(3.0).effort == 3.0
    # A NaN or inf command is not applied: the previous torque is held.
    assert rig.step(float("nan")).effort == 3.0
    assert rig.step(float("inf")).effort == 3.0


def test_computation_delay_applies_each_command_one_sample_late(model):
    rig = SimulatedRig(model, RigConfig(strain_noise=False, computation_delay=True))
    rig.reset(0.0)
    hold = rig.applied_torque
    assert rig.step(1.0).effort == hold
    assert rig.step(2.0).effort == 1.0
    assert rig.step(0.5).effort == 2.0


def test_strain_noise_is_reproducible_with_a_seed(model):
    def strains(seed):
        rig = SimulatedRig(model, RigConfig(seed=seed))
        rig.reset(0.0)
        return np.array([rig.step(rig.applied_torque).strain for _ in range(300)])

    a, b, c = strains(7), strains(7), strains(8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    # White noise of white_std_v volts over the strain gauge gain (plus the burst that starts
    # at t = 0 and decays in 0.05 s, so skip the first 0.2 s). 100 samples estimate a std within
    # 1 / sqrt(2 * 100) = 7 % (1 sigma): asserted within 25 %.
    noise = RigConfig().noise
    assert np.isclose(np.std(a[200:]), noise.white_std_v / model.params.strain_gauge_gain,
                      rtol=0.25)


def test_rig_reset_is_reproducible(model):
    rig = SimulatedRig(model, RigConfig(seed=1))
    first = [rig.step(2.0).strain for _ in range(50)]
    rig.reset(0.0)
    again = [rig.step(2.0).strain for _ in range(50)]
    assert first == again


def test_velocity_filter_tracks_a_ramp():
    """A constant-velocity ramp sampled at 1 ms through a 50 Hz first-order filter: after 10
    time constants (32 ms) the estimate equals the slope to 1e-9."""
    f = VelocityFilter(1e-3, 50.0)
    f.reset(0.0)
    for k in range(1, 200):
        v = f.update(0.5 * k * 1e-3)
    assert math.isclose(v, 0.5, rel_tol=1e-9)
    with pytest.raises(ValueError, match=r"cutoff_hz must be in \(0, 500\) Hz"):
        VelocityFilter(1e-3, 600.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"dt": 0.0}, r"dt = 0.0 s is out of range: allowed 0 < dt <= 0.1"),
    ({"substeps": 0}, r"substeps = 0 is out of range: allowed integers 1..64"),
    ({"substeps": 2.0}, r"substeps = 2.0 is out of range"),
    ({"divergence_limit_m": -1.0}, r"divergence_limit_m must be > 0"),
])
def test_rig_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RigConfig(**kwargs)
