"""IncrementalMPC on the real linearised link model (and the nonlinear plant)."""
import math

import numpy as np
import pytest

from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import MPCSettings
from flexlink_control.plant_matrices import plant_matrices
from flexlink_model import FlexibleLinkModel, LinkParameters
from support.qp_reference import ReferenceQP


@pytest.fixture(scope="module")
def model():
    return FlexibleLinkModel(LinkParameters())


@pytest.fixture(scope="module")
def dlin(model):
    return model.linearize(0.0).discretize(1e-3)


def _simulate_linear(dlin, mpc, x0, q_ref, steps, moves=None):
    """Run the MPC on the linear model itself (deviation dynamics), full state known; the QP's
    first move before clipping goes to ``moves`` when given."""
    p = plant_matrices(dlin)
    x = np.array(x0, dtype=float)
    out = []
    for _ in range(steps):
        r = mpc.step(x, q_ref)
        out.append(r)
        if moves is not None:
            moves.append(mpc.last_qp_move)
        x = p.x_e + p.A @ (x - p.x_e) + p.B * (r.torque - p.z_e)
    return x, out


def test_prediction_matrices_match_a_direct_simulation(dlin):
    s = MPCSettings(prediction_horizon=30, control_horizon=4)
    mpc = IncrementalMPC(dlin, s)
    p = plant_matrices(dlin)
    rng = np.random.default_rng(1)
    dx = rng.normal(size=p.n) * 1e-3
    y0 = np.array([1e-3, 0.1])
    dZ = rng.normal(size=4)
    # Direct recursion of eq. (8): dx(k+1) = A dx(k) + B dz(k), y(k+1) = y(k) + C dx(k+1).
    y, d = y0.copy(), dx.copy()
    ys = []
    for j in range(30):
        d = p.A @ d + p.B * (dZ[j] if j < 4 else 0.0)
        y = y + p.C @ d
        ys.append(y.copy())
    pred = mpc.Gamma @ np.concatenate([dx, y0]) + mpc.Phi @ dZ
    np.testing.assert_allclose(pred, np.concatenate(ys), rtol=1e-9, atol=1e-12)


def _closed_loop_states(model, dlin, settings, steps=600):
    """(xi, y_ref, z_prev, result) of every step of a -5 -> +5 deg move on the nonlinear plant
    (rate bound active during the move, quiet afterwards)."""
    from flexlink_model.integrator import FixedStepIntegrator

    mpc = IncrementalMPC(dlin, settings, reference=lambda q: model.outputs(model.equilibrium(q).x))
    eq0 = model.equilibrium(math.radians(5))
    x, integ = eq0.x.copy(), FixedStepIntegrator(model, 1e-3)
    mpc.reset(eq0.torque)
    out = []
    for _ in range(steps):
        z_prev = mpc.last_torque
        r = mpc.step(x, math.radians(-5))
        out.append((mpc._xi.copy(), mpc.output_reference(math.radians(-5)).copy(), z_prev, r,
                    mpc.last_qp_move))
        x = integ.step(x, r.torque)
    return mpc, out


def test_cost_and_constraints_match_the_independent_formulation(model, dlin):
    """The MPC's condensed QP (P, q, A, l, u) is eq. 12-16 as written out independently in
    qp_reference (prediction from the torque step response, cost and bounds as in the paper):
    at random points v = (dZ, s), the two costs differ by the same constant (the terms without
    v), and the two sets of constraint residuals are the same numbers (the rows may be ordered
    differently, so they are compared sorted)."""
    settings = MPCSettings()
    mpc, states = _closed_loop_states(model, dlin, settings, steps=300)
    ref = ReferenceQP(plant_matrices(dlin), settings)
    P, A = mpc.qp_matrices()
    rng = np.random.default_rng(18)
    hc = settings.control_horizon
    for xi, y_ref, z_prev, _, _ in states[::30]:
        q, l, u = mpc.qp_vectors(xi, y_ref, z_prev)
        offsets = []
        for _ in range(5):
            v = np.concatenate([rng.uniform(-0.5, 0.5, hc), rng.uniform(0, 0.01, 2)])
            ours = 0.5 * v @ P @ v + q @ v
            theirs = ref.cost(xi, y_ref, z_prev, v[:hc], v[hc:])
            offsets.append(theirs - ours)
            Av = A @ v
            g_ours = np.concatenate([(Av - u)[u < 1e29], (l - Av)[l > -1e29]])
            g_ref = ref.residuals(xi, y_ref, z_prev, v[:hc], v[hc:])
            assert g_ours.size == g_ref.size
            # 1e-9: round-off of sums over 400 predicted samples of values up to ~10.
            np.testing.assert_allclose(np.sort(g_ours), np.sort(g_ref), rtol=0, atol=1e-9)
        # Cost values reach ~1e4; the constant agrees to round-off of such sums (1e-7 relative).
        scale = max(1.0, abs(offsets[0]))
        assert np.ptp(offsets) <= 1e-7 * scale, offsets


def test_unconstrained_optimum_is_taken_only_when_it_is_the_qp_solution(model, dlin):
    """Steps whose unconstrained optimum meets every bound skip the solver; on every 4th of those
    (and every 10th other step) the independent formulation solved by HiGHS gives the same move, and on
    the steps that called the solver the unconstrained optimum would have broken a bound."""
    mpc, states = _closed_loop_states(model, dlin, MPCSettings())
    ref = ReferenceQP(plant_matrices(dlin), mpc.settings)
    P, A = mpc.qp_matrices()
    kinds = {"unconstrained_optimum": 0, "solved": 0}
    for k, (xi, y_ref, z_prev, r, move) in enumerate(states):
        kind = r.diagnostics["qp_status"]
        kinds[kind] += 1
        if (kind == "unconstrained_optimum" and k % 4 == 0) or k % 10 == 0:
            dz, _ = ref.solve(xi, y_ref, z_prev)
            # 1e-6 N m: the reference solve's own accuracy on a move of up to 0.5 N m.
            assert move == pytest.approx(dz[0], abs=1e-6), (k, kind)
        if kind == "solved":
            q, l, u = mpc.qp_vectors(xi, y_ref, z_prev)
            v = np.concatenate([-np.linalg.solve(P[:10, :10], q[:10]), np.zeros(2)])
            Av = A @ v
            assert np.any(Av < l) or np.any(Av > u), k
    # Both paths were exercised: the 10 deg move saturates the rate, the settled link does not.
    assert kinds["unconstrained_optimum"] > 100 and kinds["solved"] > 10, kinds


def test_reaches_set_point_without_steady_state_error_on_the_linear_model(dlin):
    mpc = IncrementalMPC(dlin, MPCSettings())
    p = plant_matrices(dlin)
    mpc.reset(p.z_e)
    x, _ = _simulate_linear(dlin, mpc, p.x_e, math.radians(5), 3000)
    q = p.y_e[1] + p.q_row @ (x - p.x_e)
    # Incremental form + equilibrium reference: exact in the linear world (1e-6 deg is numerics).
    assert abs(math.degrees(q) - 5.0) < 1e-4


def test_all_constraints_active_never_exceed_torque_or_rate_bounds(dlin):
    # Tight limits so that torque, rate and output bounds are all hit on a 20 deg move.
    s = MPCSettings(torque_min=-3.0, torque_max=3.0, torque_rate_min=-0.05, torque_rate_max=0.05,
                    output_min=(-0.002, -0.3), output_max=(0.002, 0.3))
    mpc = IncrementalMPC(dlin, s)
    p = plant_matrices(dlin)
    mpc.reset(p.z_e)
    mpc_moves = []
    _, results = _simulate_linear(dlin, mpc, p.x_e, math.radians(20), 1500, moves=mpc_moves)
    torque = np.array([r.torque for r in results])
    rate = np.diff(np.concatenate([[p.z_e], torque]))
    assert np.all(torque <= 3.0 + 1e-12) and np.all(torque >= -3.0 - 1e-12)
    assert np.all(np.abs(rate) <= 0.05 + 1e-12)
    # The same bounds on the QP's own answer, before _apply clips it: every step was solved,
    # and its move met the rate and torque bounds (1e-9: DAQP meets active bounds to round-off).
    assert all(r.status == "solved" and r.diagnostics["certified"] for r in results)
    z_prev = np.concatenate([[p.z_e], torque[:-1]])
    moves = np.array(mpc_moves)
    assert np.all(np.abs(moves) <= 0.05 + 1e-9)
    assert np.all(np.abs(z_prev + moves) <= 3.0 + 1e-9)
    assert max(r.diagnostics.get("active_rate", 0) for r in results) > 0
    assert max(r.diagnostics.get("active_torque", 0) for r in results) > 0
    assert max(r.diagnostics.get("max_slack", 0.0) for r in results) > 0  # output bound was soft-violated


def test_infeasible_setup_follows_the_failure_policy_without_raising(dlin):
    # Previous torque 9 N m above the bound with a rate limit of 0.1 N m per sample: no move
    # sequence satisfies both, so the first QP has no solution.
    s = MPCSettings(torque_min=-1.0, torque_max=1.0, torque_rate_min=-0.1, torque_rate_max=0.1)
    mpc = IncrementalMPC(dlin, s)
    p = plant_matrices(dlin)
    mpc.reset(10.0)
    r = mpc.step(p.x_e, 0.0)
    assert r.diagnostics["qp_status"] != "solved"
    # No plan yet -> hold, and the actuator bound wins over the rate bound.
    assert r.status == "hold" and r.torque == 1.0
    # From inside the bounds the problem is feasible again and the MPC takes over (a first-order
    # solver may need a step or two to recover from the infeasible iterate it is warm-started from).
    later = [mpc.step(p.x_e, 0.0) for _ in range(5)]
    assert "solved" in [x.status for x in later]
    assert all(-1.0 <= x.torque <= 1.0 for x in later)


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_repeated_solver_failures_end_in_the_safe_fallback(dlin, backend):
    # A one-iteration budget (with tight tolerances for OSQP): a 10 deg move from rest needs
    # several rate bounds in the working set, so neither solver converges (max_iter_reached).
    tight = dict(solver_eps_abs=1e-9, solver_eps_rel=1e-9) if backend == "osqp" else {}
    s = MPCSettings(qp_backend=backend, solver_max_iter=1, fallback_after_failures=3, **tight)
    mpc = IncrementalMPC(dlin, s)
    p = plant_matrices(dlin)
    mpc.reset(p.z_e)
    statuses, torques = [], [p.z_e]
    for _ in range(6):
        r = mpc.step(p.x_e, math.radians(10))
        statuses.append(r.status)
        torques.append(r.torque)
        assert r.diagnostics["qp_status"] == "max_iter_reached"
    assert statuses == ["hold", "hold", "fallback", "fallback", "fallback", "fallback"]
    rate = np.diff(torques)
    assert np.all(np.abs(rate) <= 0.5 + 1e-12) and np.all(np.abs(torques) <= 10.0)
    assert rate[2] > 0  # the fallback law moves toward the +10 deg set-point


def test_previous_plan_is_used_when_the_solver_fails_after_a_success(dlin):
    s = MPCSettings(fallback_after_failures=4)
    mpc = IncrementalMPC(dlin, s)
    p = plant_matrices(dlin)
    mpc.reset(p.z_e)
    first = mpc.step(p.x_e, math.radians(2))
    assert first.status == "solved"
    plan = mpc._plan.copy()
    z = first.torque
    r = mpc.step(np.full(p.n, np.nan), math.radians(2))  # a NaN estimate is a failure, not a crash
    assert r.status == "previous_plan" and r.diagnostics["qp_status"] == "invalid_input"
    assert r.torque == pytest.approx(np.clip(z + np.clip(plan[1], -0.5, 0.5), -10, 10))


def test_mpc_on_nonlinear_plant_holds_large_move_without_error(model, dlin):
    """Full-state MPC on the nonlinear model: the gravity-equilibrium reference removes the offset."""
    from flexlink_model.integrator import FixedStepIntegrator

    ref = lambda q: model.outputs(model.equilibrium(q).x)
    mpc = IncrementalMPC(dlin, MPCSettings(), reference=ref)
    eq0 = model.equilibrium(math.radians(15))
    x = eq0.x.copy()
    mpc.reset(eq0.torque)
    integ = FixedStepIntegrator(model, 1e-3)
    for _ in range(3000):
        x = integ.step(x, mpc.step(x, math.radians(-10)).torque)
    # Linear model at 0 deg, plant at -10 deg: the increments still converge; 1e-3 deg margin.
    assert abs(math.degrees(x[model.q_index]) + 10.0) < 1e-3


def test_bad_model_shape_is_reported():
    from types import SimpleNamespace

    bad = SimpleNamespace(A=np.eye(3), B=np.ones(2), C=np.zeros((2, 3)), x_e=np.zeros(3), z_e=0.0,
                          y_e=np.zeros(2))
    with pytest.raises(ValueError, match="B must have shape"):
        IncrementalMPC(bad, MPCSettings(prediction_horizon=10, control_horizon=2, output_constraint_stride=5))


def test_without_output_constraints_only_torque_and_rate_bounds_remain(dlin):
    """``output_constraints: false``: no output rows; with output bounds so tight that the
    constrained MPC must use its slack, this one never does, and it still respects the torque
    and rate bounds."""
    tight = dict(output_min=(-0.002, -0.3), output_max=(0.002, 0.3))
    p = plant_matrices(dlin)
    runs = {}
    for flag in (True, False):
        mpc = IncrementalMPC(dlin, MPCSettings(output_constraints=flag, **tight))
        mpc.reset(p.z_e)
        _, results = _simulate_linear(dlin, mpc, p.x_e, math.radians(20), 800)
        runs[flag] = (mpc, results)
    mpc_free, free = runs[False]
    assert mpc_free._A_con.shape[0] == 2 * 10 + 2        # rate, torque, s >= 0 rows only
    assert max(r.diagnostics.get("max_slack", 0.0) for r in runs[True][1]) > 0
    # The slacks are then free variables with a positive cost: 0 up to the solver's tolerance.
    assert max(r.diagnostics.get("max_slack", 0.0) for r in free) < 1e-6
    assert all(r.diagnostics.get("active_output", 0) == 0 for r in free)
    torque = np.array([r.torque for r in free])
    assert np.all(np.abs(torque) <= 10.0 + 1e-12)
    assert np.all(np.abs(np.diff(np.concatenate([[p.z_e], torque]))) <= 0.5 + 1e-12)
