"""LQIntegral: the gain is optimal for the paper's eq. 29 problem, built here in the test; settings.

The reference problem is assembled in this file from the discrete model's own fields (A, B, C,
Ts), not with the module's ``lq_integral_problem``: the integral w(k+1) = w(k) + Ts (r - q(k))
appended as one more state, and the stage cost (y - r)' Q_y (y - r) + Q_w w^2 + R dz^2 of eq. 29.
Optimality is then checked without a Riccati solver: the closed-loop cost of a gain is
x0' X x0 with X from a discrete Lyapunov equation, and no nearby gain may do better.
"""
import math
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.linalg

from flexlink_control.lq import LQIntegral, LQSettings
from flexlink_control.plant_matrices import plant_matrices
from flexlink_model import FlexibleLinkModel, LinkParameters

CONFIG = Path(__file__).resolve().parents[2] / "config"


@pytest.fixture(scope="module")
def dlin():
    return FlexibleLinkModel(LinkParameters()).linearize(0.0).discretize(1e-3)


def augmented_problem(dlin, q_weights, integral_weight, r_weight):
    """(A_a, B_a, Q_a, R) of eq. 26-29 in discrete time, from the model's fields alone."""
    A = np.asarray(dlin.A, dtype=float)
    B = np.asarray(dlin.B, dtype=float).reshape(-1, 1)
    C = np.asarray(dlin.C, dtype=float)
    n = A.shape[0]
    c_q = C[1:2, :]                                   # y = [u_mid, q]: the hub-angle row
    A_a = np.block([[A, np.zeros((n, 1))], [-dlin.Ts * c_q, np.ones((1, 1))]])
    B_a = np.vstack([B, [[0.0]]])
    Q_a = scipy.linalg.block_diag(C.T @ np.diag(q_weights) @ C, [[integral_weight]])
    return A_a, B_a, Q_a, np.array([[r_weight]])


def closed_loop_cost_matrix(A_a, B_a, Q_a, R, K):
    """X with J(x0) = x0' X x0 = sum_k x_k' (Q_a + K' R K) x_k for x_{k+1} = (A_a - B_a K) x_k."""
    Acl = A_a - B_a @ K
    assert np.abs(np.linalg.eigvals(Acl)).max() < 1.0
    return scipy.linalg.solve_discrete_lyapunov(Acl.T, Q_a + K.T @ R @ K)


@pytest.mark.parametrize("q_weights", [(100.0, 2000.0), (0.0, 1365.6)])
def test_gain_matches_dlqr_on_the_independently_built_problem(dlin, q_weights):
    s = LQSettings(q_weights=q_weights, integral_weight=5000.0, r_weight=0.5)
    lq = LQIntegral(dlin, s)
    A_a, B_a, Q_a, R = augmented_problem(dlin, q_weights, 5000.0, 0.5)
    K_ref, _, _ = control.dlqr(A_a, B_a, Q_a, R)
    # Both solve the same DARE; 1e-6 relative covers the two solvers' rounding.
    np.testing.assert_allclose(lq.K, K_ref, rtol=1e-6, atol=1e-9 * np.abs(K_ref).max())


def test_no_nearby_gain_has_a_lower_closed_loop_cost(dlin):
    """The LQ gain minimises the eq. 29 cost for every start: X(K + dK) - X(K) is positive
    semi-definite for any dK. Checked on 6 random 2 % perturbations, through the trace and the
    smallest eigenvalue of the difference (rounding of X: ~1e-10 of its norm)."""
    s = LQSettings(q_weights=(3000.0, 300.0), integral_weight=1000.0, r_weight=1.0)
    lq = LQIntegral(dlin, s)
    A_a, B_a, Q_a, R = augmented_problem(dlin, s.q_weights, s.integral_weight, s.r_weight)
    X0 = closed_loop_cost_matrix(A_a, B_a, Q_a, R, lq.K)
    rng = np.random.default_rng(7)
    scale = np.linalg.norm(X0)
    for _ in range(6):
        dK = 0.02 * lq.K * rng.standard_normal(lq.K.shape)
        diff = closed_loop_cost_matrix(A_a, B_a, Q_a, R, lq.K + dK) - X0
        diff = 0.5 * (diff + diff.T)
        assert np.trace(diff) > 0
        assert np.linalg.eigvalsh(diff).min() > -1e-8 * scale


def test_the_default_weights_the_elastic_displacement_as_eq_29_does():
    """Eq. 29's first term penalises the tracking error and the elastic displacement: the
    default (LQSettings() and config/lq.yaml) weights u_mid; the angle-only preset does not."""
    assert LQSettings().q_weights[0] > 0 and LQSettings().q_weights[1] > 0
    default = LQSettings.from_yaml(CONFIG / "lq.yaml")
    assert default == LQSettings()
    assert LQSettings.from_yaml(CONFIG / "lq_angle_only.yaml").q_weights[0] == 0.0


def test_closed_loop_on_linear_model_tracks_without_error_and_respects_limits(dlin):
    lq = LQIntegral(dlin, LQSettings())
    p = plant_matrices(dlin)
    x = p.x_e.copy()
    lq.reset(p.z_e)
    z_prev, torques = p.z_e, []
    for _ in range(6000):
        r = lq.step(x, math.radians(5))
        torques.append(r.torque)
        x = p.x_e + p.A @ (x - p.x_e) + p.B * (r.torque - p.z_e)
    q = p.y_e[1] + p.q_row @ (x - p.x_e)
    assert abs(math.degrees(q) - 5.0) < 1e-3  # integral action: no offset after 6 s
    t = np.array([p.z_e] + torques)
    assert np.all(np.abs(np.diff(t)) <= 0.5 + 1e-12) and np.all(np.abs(t) <= 10.0)


@pytest.mark.parametrize("changes, field", [
    ({"r_weight": 0.0}, "r_weight"), ({"integral_weight": -1.0}, "integral_weight"),
    ({"q_weights": [1.0, -2.0]}, r"q_weights\[1\]"), ({"torque_min": 3.0, "torque_max": 1.0}, "torque_min"),
    ({"gain": 3.0}, "unknown key"),
])
def test_bad_settings_name_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        LQSettings.from_dict(changes)
