"""Property-based tests (hypothesis) of the controllers and observers fed bad numbers.

Properties (docs/control.md, failure policy; docs/reliability.md):

- ``IncrementalMPC.step`` / ``LQIntegral.step`` never raise on NaN / Inf / huge estimates or
  set-points; the torque is always finite, inside [torque_min, torque_max], and moves by at most
  the rate bound per sample.
- Bad input does not corrupt the controller: the MPC keeps the last good estimate as the base of
  the next increment, so a good step after a bad one solves the same QP as a controller that
  never saw the bad input but applied the same torque; the LQ law holds on bad input without
  touching its integral, so the next good step equals the one without the bad input exactly.
- ``KalmanObserver.update`` / ``ExtendedKalmanFilter.update`` either accept a sample (estimate
  finite) or raise ``ValueError`` and leave the estimate exactly as it was.

Models and controllers are built once per module (an MPC with Hp = 400 takes ~0.1 s to build).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from flexlink_control.ekf import ExtendedKalmanFilter
from flexlink_control.kalman import KalmanObserver
from flexlink_control.kalman_settings import KalmanSettings
from flexlink_control.lq import LQIntegral, LQSettings
from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import MPCSettings
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_common.config_files import config_path

PROPERTY = settings(max_examples=60, deadline=None)
DT = 1e-3
# Rate/torque checks compare floats that went through min/max only, so equality is exact; the
# 1e-12 N m slack covers z_prev + dz rounding.
EPS = 1e-12

MODEL = FlexibleLinkModel(LinkParameters())
DLIN = MODEL.linearize(0.0).discretize(DT)
X_EQ = MODEL.equilibrium(0.0).x
N = MODEL.n_state
MPC_SETTINGS = MPCSettings.from_yaml(config_path("mpc_test1"))
LQ_SETTINGS = LQSettings.from_yaml(config_path("lq"))


def _reference(q_ref):
    return MODEL.outputs(MODEL.equilibrium(q_ref).x)


@pytest.fixture(scope="module")
def mpc():
    return IncrementalMPC(DLIN, MPC_SETTINGS, reference=_reference)


@pytest.fixture(scope="module")
def mpc_twin():
    return IncrementalMPC(DLIN, MPC_SETTINGS, reference=_reference)


@pytest.fixture(scope="module")
def lq():
    return LQIntegral(DLIN, LQ_SETTINGS)


BAD = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e6, -1e6]
bad_number = st.sampled_from(BAD)
# A plausible estimate: the equilibrium plus small deviations (elastic mm, hub tenths of a rad).
small = st.floats(-1e-3, 1e-3)


@st.composite
def good_state(draw):
    x = X_EQ.copy()
    x[:N] += np.array(draw(st.lists(small, min_size=N, max_size=N)))
    x[MODEL.n_elastic] = draw(st.floats(-0.3, 0.3))
    return x


@st.composite
def bad_state(draw, numbers=bad_number):
    """A state with some entries NaN / Inf / absurdly large (``numbers``)."""
    x = draw(good_state())
    idx = draw(st.lists(st.integers(0, N - 1), min_size=1, max_size=4, unique=True))
    for i in idx:
        x[i] = draw(numbers)
    return x


non_finite = st.sampled_from([math.nan, math.inf, -math.inf])


inputs = st.lists(st.one_of(
    st.tuples(good_state(), st.floats(-0.4, 0.4)),
    st.tuples(bad_state(), st.floats(-0.4, 0.4)),
    st.tuples(good_state(), bad_number)), min_size=1, max_size=8)


def _check_limits(torque, previous, rate_min, rate_max, t_min, t_max):
    assert math.isfinite(torque), torque
    assert t_min - EPS <= torque <= t_max + EPS, torque
    assert rate_min - EPS <= torque - previous <= rate_max + EPS, (previous, torque)


# ----------------------------------------------------------------------------- MPC
@PROPERTY
@given(inputs, st.floats(-3.0, 3.0))
def test_mpc_torque_always_finite_and_limited(mpc, sequence, z0):
    s = MPC_SETTINGS
    mpc.reset(z0)
    previous = z0
    for x_hat, q_ref in sequence:
        result = mpc.step(x_hat, q_ref)
        _check_limits(result.torque, previous, s.torque_rate_min, s.torque_rate_max,
                      s.torque_min, s.torque_max)
        assert result.status in ("solved", "previous_plan", "hold", "fallback")
        if not (np.all(np.isfinite(x_hat)) and math.isfinite(q_ref)):
            assert result.status != "solved" and result.diagnostics["qp_status"] == "invalid_input"
        previous = result.torque


@PROPERTY
@given(good_state(), bad_state(non_finite), st.lists(st.floats(-1e-4, 1e-4), min_size=N,
                                                        max_size=N),
       st.floats(-0.3, 0.3))
def test_mpc_bad_estimate_does_not_corrupt_state(mpc, mpc_twin, x1, x_bad, motion, q_ref):
    # Only non-finite estimates are refused (documented); a finite outlier (1e6) is a valid
    # estimate to the MPC and becomes the base of the next increment (docs/reliability.md).
    x2 = x1 + np.asarray(motion)            # one sample later: a small, physical motion
    mpc.reset(0.0)
    first = mpc.step(x1, q_ref)
    assume(first.status == "solved")         # a big first move may exhaust the QP budget
    bad = mpc.step(x_bad, q_ref)
    assert bad.status == "previous_plan"     # the documented first branch of the policy
    after = mpc.step(x2, q_ref)
    # The twin never saw the bad estimate: same previous estimate (x1), same applied torque.
    mpc_twin.reset(bad.torque, x_prev=x1)
    twin = mpc_twin.step(x2, q_ref)
    assume(twin.status == "solved")
    assert after.status == "solved", after.diagnostics
    # Both solve the same QP; polished OSQP solutions agree to ~1e-9 N m (warm starts differ),
    # 1e-6 N m is far below anything the drive resolves.
    assert after.torque == pytest.approx(twin.torque, abs=1e-6)


# ----------------------------------------------------------------------------- LQ
@PROPERTY
@given(inputs, st.floats(-3.0, 3.0))
def test_lq_torque_always_finite_and_limited(lq, sequence, z0):
    s = LQ_SETTINGS
    lq.reset(z0)
    previous = z0
    for x_hat, q_ref in sequence:
        result = lq.step(x_hat, q_ref)
        _check_limits(result.torque, previous, -s.torque_rate_max, s.torque_rate_max,
                      s.torque_min, s.torque_max)
        assert math.isfinite(lq.integral)
        previous = result.torque


@PROPERTY
@given(good_state(), st.one_of(bad_state(), good_state()), good_state(), st.floats(-0.3, 0.3),
       st.booleans())
def test_lq_non_finite_input_is_held_without_side_effects(lq, x1, x_bad, x2, q_ref, bad_ref):
    if not bad_ref and np.all(np.isfinite(x_bad)):
        x_bad = x_bad.copy()
        x_bad[0] = math.nan
    q_bad = math.nan if bad_ref else q_ref
    lq.reset(0.0)
    previous = lq.step(x1, q_ref).torque
    w = lq.integral
    held = lq.step(x_bad, q_bad)
    assert held.status == "hold" and held.torque == previous and lq.integral == w
    with_bad = lq.step(x2, q_ref).torque
    lq.reset(0.0)
    lq.step(x1, q_ref)
    without_bad = lq.step(x2, q_ref).torque
    assert with_bad == without_bad          # exact: the hold touched neither w nor z_prev


# ----------------------------------------------------------------------------- observers
samples = st.lists(st.one_of(
    st.tuples(st.floats(-0.4, 0.4), st.floats(-10, 10)),
    st.tuples(bad_number, st.floats(-10, 10)),
    st.tuples(st.floats(-0.4, 0.4), bad_number),
    st.tuples(st.sampled_from([1e308, -1e308]), st.floats(-10, 10))), min_size=1, max_size=10)


def _replay_good(factory, accepted):
    ref = factory()
    for position, torque in accepted:
        ref.update(position, torque)
    return ref.state


def _check_observer(factory, sequence):
    obs = factory()
    accepted = []
    for position, torque in sequence:
        before = obs.state
        try:
            x_hat = obs.update(position, torque)
        except ValueError as exc:
            assert "unchanged" in str(exc)
            np.testing.assert_array_equal(obs.state, before)
            continue
        assert np.all(np.isfinite(x_hat))
        accepted.append((position, torque))
    # Refused samples left no trace: the same accepted samples alone give the same estimate.
    np.testing.assert_array_equal(obs.state, _replay_good(factory, accepted))


KALMAN = KalmanObserver(DLIN, KalmanSettings.from_yaml(config_path("kalman")))


@PROPERTY
@given(samples)
def test_kalman_bad_samples_refused_without_trace(sequence):
    def factory():
        KALMAN.reset(X_EQ)         # reset is complete for the steady-state observer
        return KALMAN
    _check_observer(factory, sequence)


EKF = ExtendedKalmanFilter(MODEL, DT, KalmanSettings.from_yaml(config_path("kalman")))


@settings(max_examples=15, deadline=None)
@given(st.lists(st.one_of(
    st.tuples(st.floats(-0.05, 0.05), st.floats(-2, 2)),
    st.tuples(st.sampled_from([math.nan, math.inf, -math.inf]), st.floats(-2, 2)),
    st.tuples(st.floats(-0.05, 0.05), bad_number)), min_size=1, max_size=6))
def test_ekf_bad_samples_refused_without_trace(sequence):
    # One filter, reset per use: reset restores x, P and the offset; only the cache of
    # linearisations (a pure function of the angle) survives, and it makes this test 10x faster.
    def factory():
        EKF.reset(X_EQ)
        return EKF
    _check_observer(factory, sequence)
