"""LQIntegral: gain equals python-control's dlqr on the same augmented problem; settings checked."""
import math

import control
import numpy as np
import pytest

from flexlink_control.lq import LQIntegral, LQSettings, lq_integral_problem
from flexlink_control.plant_matrices import plant_matrices
from flexlink_model import FlexibleLinkModel, LinkParameters


@pytest.fixture(scope="module")
def dlin():
    return FlexibleLinkModel(LinkParameters()).linearize(0.0).discretize(1e-3)


def test_gain_matches_python_control_dlqr(dlin):
    s = LQSettings(q_weights=(100.0, 2000.0), integral_weight=5000.0, r_weight=0.5)
    lq = LQIntegral(dlin, s)
    A_a, B_a, Q_a, R = lq_integral_problem(plant_matrices(dlin), s)
    K_ref, _, _ = control.dlqr(A_a, B_a, Q_a, R)
    # Both solve the same DARE; 1e-6 relative covers the two solvers' rounding.
    np.testing.assert_allclose(lq.K, K_ref, rtol=1e-6, atol=1e-9 * np.abs(K_ref).max())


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
