"""Numerical faults, in-process (no ROS): QP trouble in the MPC and a diverging simulation.

- Infeasible QP (previous torque outside the limits: the rate bound cannot reach the torque
  bound in one move), iteration budget of 1, a time budget OSQP cannot meet, NaN in the
  estimate: the documented failure policy (docs/control.md) is applied and named in
  ``status`` / ``diagnostics``, and the torque stays within its limits.
- A diverging step in the simulator raises ``SimulationDiverged`` (never returns a non-finite
  sample); ``sim_node`` turns an exception in its loop into a safe stop (zero torque, exit 1).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import MPCSettings
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_sim.rig import RigConfig, SimulatedRig, SimulationDiverged
from flexlink_common.config_files import config_path

MODEL = FlexibleLinkModel(LinkParameters())
DLIN = MODEL.linearize(0.0).discretize(1e-3)
X_EQ = MODEL.equilibrium(0.0).x
BASE = MPCSettings.from_yaml(config_path("mpc_test1"))


def _mpc(**changes):
    return IncrementalMPC(DLIN, BASE.replace(**changes),
                          reference=lambda q: MODEL.outputs(MODEL.equilibrium(q).x))


def _within(result, settings, previous):
    assert math.isfinite(result.torque)
    assert settings.torque_min <= result.torque <= settings.torque_max
    if settings.torque_min <= previous <= settings.torque_max:
        assert settings.torque_rate_min - 1e-12 <= result.torque - previous \
            <= settings.torque_rate_max + 1e-12


def test_infeasible_qp_holds_then_actuator_limit_wins():
    """z_prev = 20 N m with a 10 N m limit and a 0.5 N m/sample rate: no move satisfies both."""
    mpc = _mpc()
    mpc.reset(20.0)
    r = mpc.step(X_EQ, 0.0)
    assert r.status == "hold" and r.diagnostics["qp_status"] != "solved", r.diagnostics
    assert r.torque == BASE.torque_max     # clipped: the actuator bound wins over the rate bound
    # Back inside the limits the problem is feasible again. OSQP, warm-started from the
    # infeasible iterate, needs a few steps (measured: 2 more failures, then solved); every one
    # of them keeps the torque inside the limits. 5 steps is a generous bound.
    previous, statuses = r.torque, []
    for _ in range(5):
        r = mpc.step(X_EQ, 0.0)
        statuses.append(r.status)
        _within(r, BASE, previous)
        previous = r.torque
    assert "solved" in statuses, statuses


def test_iteration_budget_exhausted_uses_previous_plan_then_fallback():
    s = BASE.replace(solver_max_iter=1, fallback_after_failures=3)
    mpc = _mpc(solver_max_iter=1, fallback_after_failures=3)
    mpc.reset(0.0)
    statuses, previous = [], 0.0
    x = X_EQ.copy()
    x[MODEL.n_elastic] = 0.05            # off the set-point, so the QP has work to do
    for _ in range(5):
        r = mpc.step(x, 0.0)
        statuses.append(r.status)
        assert r.diagnostics["qp_status"] == "max_iter_reached"
        _within(r, s, previous)
        previous = r.torque
    # no plan yet -> hold twice, then from the 3rd consecutive failure the fixed fallback law
    assert statuses == ["hold", "hold", "fallback", "fallback", "fallback"], statuses
    assert previous != 0.0, "the fallback law acts (pulls the hub back), it does not just hold"


def test_time_budget_exceeded_is_a_failure_with_a_bounded_torque():
    # OSQP: it checks its clock between iterations, so 1 ns is always exceeded; DAQP checks it
    # only every few dozen iterations, more than these QPs need.
    s = BASE.replace(solver_time_limit_s=1e-9, qp_backend="osqp")
    mpc = _mpc(solver_time_limit_s=1e-9, qp_backend="osqp")
    mpc.reset(0.0)
    x = X_EQ.copy()
    x[MODEL.n_elastic] = 0.05
    previous = 0.0
    for _ in range(3):
        r = mpc.step(x, 0.0)
        assert r.diagnostics["qp_status"] == "time_limit_reached", r.diagnostics
        assert r.status in ("hold", "fallback")
        _within(r, s, previous)
        previous = r.torque


def test_nan_estimate_follows_the_plan_and_is_reported():
    mpc = _mpc()
    mpc.reset(0.0)
    x = X_EQ.copy()
    x[MODEL.n_elastic] = 0.05
    good = mpc.step(x, 0.0)
    assert good.status == "solved"
    bad = x.copy()
    bad[3] = math.nan
    previous = good.torque
    for k in range(BASE.control_horizon + 1):
        r = mpc.step(bad, 0.0)
        assert r.diagnostics["qp_status"] == "invalid_input"
        assert r.diagnostics["consecutive_failures"] == k + 1
        assert r.status in ("previous_plan", "hold")   # fallback needs a finite state: never
        _within(r, BASE, previous)
        previous = r.torque
    assert r.status == "hold"


def test_diverging_simulation_raises_and_keeps_the_last_good_state():
    rig = SimulatedRig(MODEL, RigConfig(divergence_limit_m=0.01, strain_noise=False))
    rig.reset(0.0)
    last_good = (rig.t, rig.true_state.copy())
    with pytest.raises(SimulationDiverged, match="not physical"):
        for _ in range(5000):            # 10 N m swings the link: bending passes 1 cm within ~0.3 s
            rig.step(10.0)
            last_good = (rig.t, rig.true_state.copy())
    # The diverged step was not committed: time and state are those of the last good sample.
    assert rig.t == last_good[0] > 0
    np.testing.assert_array_equal(rig.true_state, last_good[1])


def test_non_finite_command_at_the_rig_holds_the_previous_torque():
    rig = SimulatedRig(MODEL, RigConfig(strain_noise=False))
    rig.reset(0.0)
    rig.step(1.0)
    for bad in (math.nan, math.inf, -math.inf):
        assert rig.step(bad).effort == 1.0
    assert rig.step(1e9).effort == MODEL.params.torque_limit     # saturated, never beyond
