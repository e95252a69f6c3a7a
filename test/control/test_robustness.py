"""The linear robustness analysis (flexlink_control.robustness) against what the code does and
against python-control.

Two independent checks:

1. The LTI controller written by `mpc_controller` / `lq_controller` *is* the observer and the
   controller of the closed loop: the real `KalmanObserver` and `IncrementalMPC` (or
   `LQIntegral`) are stepped on a measured-angle sequence small enough that no limit is active,
   and their torques must equal the LTI controller's output, simulated by python-control's
   ``forced_response``.
2. The loop analysis equals python-control's: the closed loop built by ``control.feedback`` of
   the plant and controller state-space objects (its poles), the classical margins of
   ``control.stability_margins`` and the disk margin of ``control.disk_margins`` on the loop
   ``-K P`` built by python-control's own series connection.
"""
from __future__ import annotations

import math

import control
import numpy as np
import pytest

from flexlink_control.kalman import KalmanObserver
from flexlink_control.kalman_settings import KalmanSettings
from flexlink_control.lq import LQIntegral, LQSettings
from flexlink_control.model_reduction import modal_truncation, natural_frequencies_hz
from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import MPCSettings
from flexlink_control.robustness import (analyze_loop, frequency_grid, lq_controller,
                                         mpc_controller, plant_system)
from flexlink_model import FlexibleLinkModel, LinkParameters

DT = 1e-3
NOMINAL = LinkParameters()


def _link(**relative):
    """Table I with some parameters changed by a relative amount (EJ moves E with it)."""
    d = NOMINAL.to_dict()
    changes = {k: d[k] * (1.0 + v) for k, v in relative.items()}
    if "flexural_stiffness" in relative:
        changes["young_modulus"] = d["young_modulus"] * (1.0 + relative["flexural_stiffness"])
    return NOMINAL.replace(**changes)


@pytest.fixture(scope="module")
def model_dlin():
    return FlexibleLinkModel(NOMINAL).linearize(0.0).discretize(DT)


def _ss(system):
    return control.ss(system.A, system.B[:, None], system.C[None, :], [[system.D]], system.Ts)


def _plant(link):
    return plant_system(FlexibleLinkModel(link).linearize(0.0).discretize(DT), link.torque_gain)


def _angles(n):
    """A measured-angle deviation sequence [rad]: a few encoder counts of mixed frequencies, so
    the torque stays far inside the rate (0.5 N m per sample) and torque limits."""
    k = np.arange(n)
    return 2e-5 * (np.sin(0.013 * k) + 0.5 * np.sin(0.31 * k) + 0.3 * np.cos(1.7 * k))


@pytest.mark.parametrize("settings", [MPCSettings(),
                                      MPCSettings(prediction_max_frequency_hz=60.0,
                                                  control_horizon=20, r_weight=30.0)])
def test_mpc_controller_is_the_observer_and_unconstrained_mpc(model_dlin, settings):
    observer = KalmanObserver(model_dlin, KalmanSettings())
    mpc = IncrementalMPC(model_dlin, settings)
    K = mpc_controller(observer, mpc)
    y = _angles(400)
    x_e, z_e, q_e = model_dlin.x_e, model_dlin.z_e, model_dlin.y_e[1]
    observer.reset(x_e)
    mpc.reset(z_e, x_prev=x_e)       # the LTI form starts from "previous estimate = x_e"
    torques, applied = [], z_e
    for yk in y:
        x_hat = observer.update(q_e + yk, applied)
        result = mpc.step(x_hat, q_e)     # the QP: no bound active, so its optimum is linear
        assert result.diagnostics["qp_status"] == "unconstrained_optimum"
        applied = result.torque
        torques.append(applied - z_e)
    lti = control.forced_response(_ss(K), T=np.arange(y.size) * DT, U=y).outputs
    scale = np.abs(torques).max()
    assert scale > 1e-4          # the controller did act on the sequence
    # Two evaluation orders of the same linear maps: round-off only (1e-9 of the torque range).
    np.testing.assert_allclose(torques, lti, rtol=0, atol=1e-9 * scale)


def test_lq_controller_is_the_observer_and_unsaturated_lq(model_dlin):
    observer = KalmanObserver(model_dlin, KalmanSettings())
    lq = LQIntegral(model_dlin, LQSettings())
    K = lq_controller(observer, lq)
    y = _angles(400)
    x_e, z_e, q_e = model_dlin.x_e, model_dlin.z_e, model_dlin.y_e[1]
    observer.reset(x_e)
    lq.reset(z_e)
    torques, applied = [], z_e
    for yk in y:
        x_hat = observer.update(q_e + yk, applied)
        result = lq.step(x_hat, q_e)
        assert not result.diagnostics["saturated"]
        applied = result.torque
        torques.append(applied - z_e)
    lti = control.forced_response(_ss(K), T=np.arange(y.size) * DT, U=y).outputs
    scale = np.abs(torques).max()
    assert scale > 1e-5
    np.testing.assert_allclose(torques, lti, rtol=0, atol=1e-9 * scale)


CASES = {
    # The issue's table: Table I (stable), and EJ -5 % with Jh +10 % (a limit cycle at 86 Hz
    # in simulation with the paper's preset).
    "table1": {},
    "ej-5_jh+10": {"flexural_stiffness": -0.05, "hub_inertia": 0.1},
    "ej+5_beta-20": {"flexural_stiffness": 0.05, "rayleigh_beta": -0.2},
}


@pytest.fixture(scope="module")
def controllers(model_dlin):
    observer = KalmanObserver(model_dlin, KalmanSettings())
    return {"mpc_test1": mpc_controller(observer, IncrementalMPC(model_dlin, MPCSettings())),
            "lq": lq_controller(observer, LQIntegral(model_dlin, LQSettings()))}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("name", ["mpc_test1", "lq"])
def test_closed_loop_eigenvalues_equal_python_controls_feedback(controllers, case, name):
    P, K = _plant(_link(**CASES[case])), controllers[name]
    ours = analyze_loop(P, K)
    # u = K y around y = P u is positive feedback of K around P.
    poles = control.feedback(_ss(P), _ss(K), sign=1).poles()
    ref = np.sort_complex(poles)
    got = np.sort_complex(ours.eigenvalues)
    assert got.shape == ref.shape
    # Same matrix up to a change of basis; eigenvalues of a 55-state system agree to ~1e-9.
    for lam in got:
        assert np.min(np.abs(ref - lam)) < 1e-7
    assert ours.spectral_radius == pytest.approx(np.abs(poles).max(), abs=1e-9)
    assert ours.stable == bool(np.abs(poles).max() < 1)


def test_the_issues_limit_cycle_is_a_linear_instability_of_the_paper_preset(controllers):
    """The analysis sees what the simulation showed: mpc_test1 unstable on EJ -5 %, Jh +10 %
    (its least-damped mode near the third free-hub mode, 86 Hz), stable on Table I; the LQ
    stable on both."""
    bad = analyze_loop(_plant(_link(**CASES["ej-5_jh+10"])), controllers["mpc_test1"])
    assert not bad.stable and 80.0 < bad.least_damped_hz < 92.0
    assert analyze_loop(_plant(NOMINAL), controllers["mpc_test1"]).stable
    assert analyze_loop(_plant(_link(**CASES["ej-5_jh+10"])), controllers["lq"]).stable


@pytest.mark.parametrize("case", ["table1", "ej+5_beta-20"])
@pytest.mark.parametrize("name", ["mpc_test1", "lq"])
def test_margins_equal_python_controls(controllers, case, name):
    P, K = _plant(_link(**CASES[case])), controllers[name]
    ours = analyze_loop(P, K)
    assert ours.stable
    L = -_ss(K) * _ss(P)          # python-control's own series connection
    # python-control's margins of a 55-state discrete loop: its polynomial method is refused
    # for accuracy (it falls back to a frequency grid by itself, one that steps over the 1 %
    # damped resonances), so it gets a dense grid that resolves them (10 000 log points plus
    # 201 points across each resonance) and interpolates on it; ours root-finds on the exact
    # response. Classical margins at every crossover it finds (returnall).
    omega = frequency_grid(P, K, points=10000)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(control.frd(L, omega), returnall=True)
    gm, wpc, pm, wgc = map(np.atleast_1d, (gm, wpc, pm, wgc))
    # At the pendulum's undamped open-loop pole (0.5 Hz) |L| is infinite: python-control lists
    # it as a crossing with margin 0; it is not one (ours skips the pole).
    real = gm > 1e-3
    upper = [g for g in gm[real] if g > 1]
    lower = [g for g in gm[real] if g < 1]
    # Interpolation on that grid against root finding: 1e-6 relative (measured: 1e-9..1e-7).
    if upper:
        assert ours.gain_margin_upper == pytest.approx(min(upper), rel=1e-6)
    else:
        assert ours.gain_margin_upper is None
    if lower:
        assert ours.gain_margin_lower == pytest.approx(max(lower), rel=1e-6)
    else:
        assert ours.gain_margin_lower is None
    # python-control gives a signed margin per crossover (negative: measured the other way).
    assert ours.phase_margin_deg == pytest.approx(np.min(np.abs(pm)), abs=1e-4)
    # Disk margin: python-control takes the minimum over the grid; ours refines the minimum
    # between grid points, so it is at most python-control's and within 1e-4 of it.
    dm, _, _ = control.disk_margins(L, omega, skew=0.0)
    assert ours.disk_margin <= dm * (1 + 1e-9)
    assert ours.disk_margin == pytest.approx(dm, rel=1e-4)


def test_modal_truncation_keeps_the_slow_modes_exactly(model_dlin):
    """The reduced model's eigenvalues are those of the full model up to the cut, and its
    response to a torque equals the full response projected on those modes (W x)."""
    A, B, C = model_dlin.A, model_dlin.B.reshape(-1), model_dlin.C
    A_r, B_r, C_r, W = modal_truncation(A, B, C, DT, 60.0)
    full = natural_frequencies_hz(A, DT)
    kept = np.sort(full[full <= 60.0])
    np.testing.assert_allclose(np.sort(natural_frequencies_hz(A_r, DT)), kept, rtol=1e-8)
    x = np.zeros(A.shape[0])
    for k in range(50):
        x = A @ x + B * math.sin(0.2 * k)
    xr = np.zeros(A_r.shape[0])
    for k in range(50):
        xr = A_r @ xr + B_r * math.sin(0.2 * k)
    np.testing.assert_allclose(W @ x, xr, rtol=1e-9, atol=1e-12 * np.abs(xr).max())
    with pytest.raises(ValueError, match="keeps no mode"):
        modal_truncation(A, B, C, DT, 1e-6)
