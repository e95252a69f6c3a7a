"""Steady-state Kalman observer and EKF, fed only by encoder angle and applied torque."""
import math

import numpy as np
import pytest
import scipy.linalg

from flexlink_control.ekf import ExtendedKalmanFilter
from flexlink_control.kalman import KalmanObserver
from flexlink_control.kalman_settings import KalmanSettings
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_sim import RigConfig, SimulatedRig


@pytest.fixture(scope="module")
def model():
    return FlexibleLinkModel(LinkParameters())


def _run_open_loop(model, observer, seconds=2.0):
    """Torque pulses around the hold torque on the noisy rig; returns true and estimated strain."""
    rig = SimulatedRig(model, RigConfig(seed=3))
    s = rig.reset(0.0)
    eq = model.equilibrium(0.0)
    observer.reset(eq.x)
    true, est = [], []
    for k in range(int(seconds / 1e-3)):
        observer.update(s.position, s.effort)
        true.append(s.true_strain)
        est.append(observer.strain_estimate())
        torque = eq.torque + (1.0 if (k // 150) % 2 == 0 and k < 900 else 0.0)
        s = rig.step(torque)
    return np.array(true), np.array(est)


def test_gain_gives_a_stable_error_dynamics(model):
    obs = KalmanObserver(model.linearize(0.0).discretize(1e-3), KalmanSettings())
    F, H = obs._F, obs._H
    rho = np.abs(np.linalg.eigvals(F - np.outer(obs.gain, H @ F))).max()
    assert rho < 1.0


@pytest.mark.parametrize("disturbance", [False, True])
def test_estimated_strain_follows_true_strain(model, disturbance):
    obs = KalmanObserver(model.linearize(0.0).discretize(1e-3), KalmanSettings(disturbance=disturbance))
    true, est = _run_open_loop(model, obs)
    dev = true - true.mean()
    rel = np.sqrt(np.mean((est - true) ** 2)) / np.sqrt(np.mean(dev ** 2))
    # Encoder-only estimation of a 16 Hz bending mode: 20 % relative RMS is what the paper's
    # Fig. 7/8 show as "good accuracy"; we measure about 5-10 % here.
    assert rel < 0.2, rel


def test_disturbance_state_removes_a_torque_offset(model):
    """A constant 0.3 N m torque the observer is not told about: with the offset state the
    angle estimate converges to the true angle, and the offset is estimated."""
    dlin = model.linearize(0.0).discretize(1e-3)
    obs = KalmanObserver(dlin, KalmanSettings(disturbance=True))
    rig = SimulatedRig(model, RigConfig(seed=1, strain_noise=False))
    s = rig.reset(0.0)
    obs.reset(model.equilibrium(0.0).x)
    for _ in range(8000):
        xh = obs.update(s.position, s.effort)
        s = rig.step(0.3)  # the observer will be told 0.0 below
        s = type(s)(**{**s.__dict__, "effort": 0.0})
    assert xh[-1] == pytest.approx(0.3, rel=0.05)  # 5 %: random-walk noise on d
    assert abs(xh[model.q_index] - s.true_state[model.q_index]) < math.radians(0.05)


def test_bad_inputs_raise_and_leave_the_estimate_unchanged(model):
    obs = KalmanObserver(model.linearize(0.0).discretize(1e-3))
    before = obs.update(0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        obs.update(float("nan"), 0.0)
    np.testing.assert_array_equal(obs.state, before)
    with pytest.raises(ValueError, match="x0"):
        obs.reset(np.zeros(3))
    with pytest.raises(ValueError, match="measurement_noise_pole"):
        KalmanSettings(measurement_noise_pole=1.0)


def test_coloured_measurement_noise_option_builds_a_stable_observer(model):
    s = KalmanSettings(measurement_noise_pole=0.9, measurement_noise_colour_std=5e-5)
    obs = KalmanObserver(model.linearize(0.0).discretize(1e-3), s)
    assert obs.state_labels[-1] == "measurement_noise"
    F, H = obs._F, obs._H
    assert np.abs(np.linalg.eigvals(F - np.outer(obs.gain, H @ F))).max() < 1.0


def test_ekf_estimated_strain_follows_true_strain(model):
    ekf = ExtendedKalmanFilter(model, 1e-3, KalmanSettings())
    true, est = _run_open_loop(model, ekf, seconds=1.5)
    rel = np.sqrt(np.mean((est - true) ** 2)) / np.sqrt(np.mean((true - true.mean()) ** 2))
    assert rel < 0.2, rel  # same bound as the steady-state observer


@pytest.mark.parametrize("scenario", ["test1", "test2"])
def test_ekf_estimates_the_strain_at_least_as_well_as_the_kalman_filter(scenario, model):
    """Issue 29: on Test 1 and Test 2 (offline closed loop, MPC, the same seeded rig noise for
    both), the EKF's relative RMS strain error is at most the stationary KF's. Its prediction
    integrates the period in the simulated rig's two steps (held to one, it is 27 % above the
    KF's on Test 2; docs/fidelity.md). The error is deterministic (seeded noise), so no margin
    is taken: the claim is the order. Its cost (<= 2x) is measured in
    bench/bench_estimators.py."""
    from flexlink_control.scenarios import get_scenario
    from flexlink_sim.experiment import run_closed_loop
    errors = {e: run_closed_loop(get_scenario(scenario), "mpc", estimator=e,
                                 model=model).metrics["estimation_error_rms"]
              for e in ("kalman", "ekf")}
    assert 0 < errors["ekf"] <= errors["kalman"], errors


def _observer_problem(dlin, s):
    """The observer's noise model built here from the model's fields (module docstring of
    flexlink_control.kalman): plant, then a random-walk torque offset entering like the torque."""
    A = np.asarray(dlin.A, dtype=float)
    B = np.asarray(dlin.B, dtype=float).reshape(-1)
    n = A.shape[0]
    F = np.block([[A, B[:, None]], [np.zeros((1, n)), np.ones((1, 1))]])
    H = np.concatenate([np.asarray(dlin.C, dtype=float)[1], [0.0]])[None, :]
    W = scipy.linalg.block_diag(s.torque_noise_std ** 2 * np.outer(B, B)
                                + s.state_noise_std ** 2 * np.eye(n),
                                [[s.disturbance_noise_std ** 2]])
    V = np.array([[s.position_noise_std ** 2]])
    return F, H, W, V


def test_gain_is_the_optimal_kalman_gain_of_an_independently_built_model(model):
    """python-control's dlqe gives the predictor gain L_p = F P H' (H P H' + V)^-1 of the same
    noise model; the observer's corrector gain L = P H' (H P H' + V)^-1 must satisfy
    L_p = F L. Optimality without a Riccati solver: for any predictor gain G the stationary
    a-priori covariance solves P = (F - G H) P (F - G H)' + W + G V G' (a Lyapunov equation),
    and no nearby G gives a smaller one."""
    import control
    dlin = model.linearize(0.0).discretize(1e-3)
    s = KalmanSettings()
    obs = KalmanObserver(dlin, s)
    F, H, W, V = _observer_problem(dlin, s)
    L_p, P_ref, _ = control.dlqe(F, np.eye(F.shape[0]), H, W, V)
    # Same Riccati equation solved by two libraries; 1e-6 relative covers their rounding.
    np.testing.assert_allclose(F @ obs.gain, L_p[:, 0], rtol=1e-6, atol=1e-9 * np.abs(L_p).max())
    np.testing.assert_allclose(obs.covariance, P_ref, rtol=1e-6, atol=1e-9 * np.abs(P_ref).max())

    def stationary_covariance(G):
        Fc = F - G @ H
        assert np.abs(np.linalg.eigvals(Fc)).max() < 1.0
        return scipy.linalg.solve_discrete_lyapunov(Fc, W + G @ V @ G.T)

    G0 = (F @ obs.gain)[:, None]
    P0 = stationary_covariance(G0)
    rng = np.random.default_rng(5)
    for _ in range(4):
        G = G0 * (1.0 + 0.05 * rng.standard_normal(G0.shape))
        diff = stationary_covariance(G) - P0
        # Positive semi-definite up to the Lyapunov solver's rounding (1e-9 of |P|).
        assert np.trace(diff) > 0
        assert np.linalg.eigvalsh(0.5 * (diff + diff.T)).min() > -1e-9 * np.abs(P0).max()


def test_the_strain_estimate_is_the_strain_row_of_the_current_estimate(model):
    """`update` computes the strain estimate's dot in its compiled pass; it must be the
    C_strain row applied to the estimate it returned (reference: the numpy product from the
    linear model's own row, exact: the same BLAS dot), also right after a reset (no update
    yet) and after a refused sample (the estimate, and so the strain, unchanged)."""
    dlin = model.linearize(0.0).discretize(1e-3)
    obs = KalmanObserver(dlin)
    n = obs.n_state

    def expected():
        return float(dlin.strain_e + np.asarray(dlin.C_strain).reshape(-1).dot(
            obs.state[:n] - np.asarray(dlin.x_e).reshape(-1)))

    eq = model.equilibrium(0.0)
    obs.reset(eq.x + 1e-3)
    assert obs.strain_estimate() == pytest.approx(expected(), rel=0, abs=1e-15)
    for k in range(5):
        obs.update(1e-3 * k, eq.torque + 0.1)
        # The reference rebuilds the stored deviation d as (x_e + d) - x_e: |x_e| < 1e-6 here
        # and |C_strain| < 1.4, so that rounding stays far under 1e-15, while one sample moves
        # the strain by 1e-7 to 3e-4 (a stale dot would fail).
        assert obs.strain_estimate() == pytest.approx(expected(), rel=0, abs=1e-15)
    before = obs.strain_estimate()
    with pytest.raises(ValueError, match="finite"):
        obs.update(float("nan"), 0.0)
    assert obs.strain_estimate() == before


def test_a_gain_set_from_outside_is_applied_whatever_its_memory_layout(model):
    """`update` calls its kernel's compiled function directly only while the gain is the array
    the observer made (any other goes through numba's dispatcher, which types it): a gain set
    from outside as a strided view (a layout the compiled function would misread) must give
    exactly what the same values in a contiguous array give (the same float operations in the
    same order), and not what the original gain gives."""
    dlin = model.linearize(0.0).discretize(1e-3)
    strided, contiguous, original = (KalmanObserver(dlin) for _ in range(3))
    gain = 0.5 * original.gain
    strided.gain = np.repeat(gain, 2)[::2]
    assert not strided.gain.flags.c_contiguous
    contiguous.gain = gain.copy()
    eq = model.equilibrium(0.0)
    for observer in (strided, contiguous, original):
        observer.reset(eq.x)
    for position, torque in ((0.001, eq.torque), (0.003, eq.torque + 0.1), (0.002, eq.torque)):
        x_strided = strided.update(position, torque)
        np.testing.assert_array_equal(x_strided, contiguous.update(position, torque))
        assert not np.array_equal(x_strided, original.update(position, torque))
