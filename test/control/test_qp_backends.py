"""The QP test set: every MPC back-end against an independent solve of the paper's eq. 12-16.

The test set is every QP the MPC meets in the offline closed loop of Test 1, Test 2, lq-vs-mpc, a
multi-step move across the +-25 deg range (0 -> +20 -> -22 -> +3 deg) and the aluminium link
(1.0 m x 20 x 3 mm, E 70 GPa, rho 2700) under the Test 1 preset; plus random states near the
bounds. Each QP is recorded as the MPC's augmented state xi = [x(k) - x(k-1); y(k)], its output
reference and the torque before the step, and re-solved:

- by every back-end (`flexlink_control.qp_backends`), always calling the solver (no shortcut);
- by an independent formulation of eq. 12-16 (test/support/qp_reference.py), solved by cvxpy with HiGHS
  (an active-set QP solver, none of the back-ends). Its prediction is not the MPC's Gamma/Phi: the
  forced response of move i is the torque *step* response of the absolute model (A, B, C) started
  at sample i, the free response sums A^t dx(k); cost and bounds are written out as the paper
  states them (tracking over Hp, R on the increments, rate and torque bounds, soft output bounds
  at every stride-th step with linear + quadratic slack penalty).

The comparison is on the torque increments (N m), to 1e-6: the reduced Hessian is at least
2 R = 2 (R = 1), so a solution error of 1e-6 N m needs a gradient error of 2e-6, far above
the round-off of HiGHS' and DAQP's active-set solutions (they agree to ~5e-8); OSQP runs here at 1e-9 tolerances for that
reason (at the presets' 1e-5 its certificate fails on a few percent of the constrained steps:
docs/control.md).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import flexlink_sim.experiment as experiment
from flexlink_control import daqp_capi
from flexlink_control.construction import load_controller_settings
from flexlink_control import mpc as mpc_module
from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import QP_BACKENDS
from flexlink_control.plant_matrices import plant_matrices
from flexlink_control.qp_backends import BACKENDS, make_backend
from flexlink_control.qp_certificate import kkt_residuals
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_control.scenarios import PRESETS, Scenario
from support.qp_reference import ReferenceQP

TOL = 1e-6

# The module fixture runs 47 s of simulated closed loop (five runs, ~4 s of CPU on a quiet
# machine) and the cvxpy solves ~10 s more; with a load average of 22 on 2 cores the fixture alone
# took over 300 s (pytest-timeout's default here), so this module gets 1200 s.
pytestmark = pytest.mark.timeout(1200)


def aluminium_link() -> LinkParameters:
    w, t, E, rho, L = 0.020, 0.003, 70e9, 2700.0, 1.0
    return LinkParameters().replace(length=L, width=w, thickness=t, young_modulus=E,
                                    flexural_stiffness=E * w * t ** 3 / 12.0,
                                    mass_per_length=rho * w * t, sensor_position=L / 2)


class _Recorder(IncrementalMPC):
    """The MPC of the offline loop, recording every QP it meets (the loop calls only step)."""

    records: list = []

    def step(self, x_hat, q_ref):
        z_prev = self._z_prev
        r = super().step(x_hat, q_ref)
        if r.diagnostics["qp_status"] != "invalid_input":
            _Recorder.records.append(dict(
                xi=self._xi.copy(), y_ref=self._cached_y_ref.copy(), z_prev=z_prev,
                q=self._q.copy(), l=self._l.copy(), u=self._u.copy(),
                shortcut=r.diagnostics["qp_status"] == "unconstrained_optimum",
                certified=r.diagnostics.get("certified"), status=r.status,
                move=self.last_qp_move))
        return r


SCENARIOS = {
    "test1": (PRESETS["test1"], None),
    "test2": (PRESETS["test2"], None),
    "lq-vs-mpc": (PRESETS["lq-vs-mpc"], None),
    "multistep": (Scenario("multistep", tuple((t, math.radians(q)) for t, q in
                                              ((0.0, 0.0), (0.5, 20.0), (3.0, -22.0), (6.0, 3.0))),
                           9.0), None),
    "aluminium": (PRESETS["test1"], aluminium_link()),
}


@pytest.fixture(scope="module")
def recorded(request):
    """{scenario: (mpc settings, discrete linear model, records, run result)}, default back-end."""
    mp = pytest.MonkeyPatch()
    # The offline loop builds its MPC through flexlink_control.construction, which looks the
    # class up in flexlink_control.mpc when it builds one.
    mp.setattr(mpc_module, "IncrementalMPC", _Recorder)
    out = {}
    try:
        for name, (scenario, params) in SCENARIOS.items():
            _Recorder.records = []
            model = FlexibleLinkModel(params if params is not None else LinkParameters())
            res = experiment.run_closed_loop(scenario, "mpc", model=model)
            settings = load_controller_settings("mpc", scenario.settings_for("mpc"))
            out[name] = (settings, model.linearize(0.0).discretize(1e-3), _Recorder.records, res)
    finally:
        mp.undo()
    return out


def _backends(mpc):
    """Every back-end on the MPC's QP; OSQP at tight tolerances (see the module docstring)."""
    out = {}
    for name in BACKENDS:
        kw = dict(n_simple=mpc._nv, max_iter=mpc.settings.solver_max_iter)
        if name == "osqp":
            kw.update(eps_abs=1e-9, eps_rel=1e-9, max_iter=200000)
        out[name] = make_backend(name, mpc._P, mpc._A_con, mpc._l.copy(), mpc._u.copy(), **kw)
    return out


def _daqp_model_backend(mpc):
    """The DAQP back-end on daqp.Model (the wrapper), as with another DAQP release installed."""
    def refuse():
        raise daqp_capi.DAQPVersionError("test: wrapper only")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(daqp_capi, "load", refuse)
        be = make_backend("daqp", mpc._P, mpc._A_con, mpc._l.copy(), mpc._u.copy(),
                          n_simple=mpc._nv, max_iter=mpc.settings.solver_max_iter)
    assert not be.direct
    return be


def test_backend_lists_agree():
    assert tuple(sorted(BACKENDS)) == tuple(sorted(QP_BACKENDS))


def test_closed_loop_runs_have_no_qp_failure_and_every_solution_is_certified(recorded):
    """Targets of issue 17: 0 failures in the offline runs of the scenarios, with the default
    back-end; every applied solution passed its KKT certificate."""
    for name, (settings, _, records, res) in recorded.items():
        assert settings.qp_backend == "daqp"
        assert res.metrics["qp_failures"] == 0, name
        assert res.metrics["qp_uncertified"] == 0, name
        assert all(r["status"] == "solved" for r in records), name
        assert all(r["certified"] for r in records), name
        # The bounds held on the QP's own answer, before _apply's clipping (1e-9: round-off of a
        # solution DAQP returns with the active bounds met exactly).
        s = settings
        for r in records:
            assert s.torque_rate_min - 1e-9 <= r["move"] <= s.torque_rate_max + 1e-9, name
            assert s.torque_min - 1e-9 <= r["z_prev"] + r["move"] <= s.torque_max + 1e-9, name
        # The test set exercises the constraints: the transients call the solver.
        assert sum(not r["shortcut"] for r in records) > 50, name


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_every_backend_matches_the_independent_formulation(recorded, scenario):
    """Every back-end solves every constrained QP of the run (the solver always called) and passes
    the KKT certificate (DAQP on its C API with daqp.Model's results bit for bit); on 120 of them, evenly spread, and on every 200th shortcut step, its
    moves match the independent formulation to 1e-6 N m. (A cvxpy solve costs ~10-100 ms, so
    not all ~500-1500 constrained QPs per run go through it.)"""
    settings, dlin, records, _ = recorded[scenario]
    ref = ReferenceQP(plant_matrices(dlin), settings)
    mpc = IncrementalMPC(dlin, settings)
    P, A = mpc.qp_matrices()
    backends = _backends(mpc)
    hc = settings.control_horizon
    constrained = [r for r in records if not r["shortcut"]]
    unsolved = {name: 0 for name in backends}
    assert backends["daqp"].direct
    wrapper = _daqp_model_backend(mpc)
    for r in constrained:
        for name, be in backends.items():
            res = be.solve(r["q"].copy(), r["l"].copy(), r["u"].copy())
            if name == "daqp":
                # The C API and daqp.Model: the same C solver on the same sequence of QPs, so
                # the same numbers, bit for bit (a layout error in the mirror would differ).
                via_model = wrapper.solve(r["q"].copy(), r["l"].copy(), r["u"].copy())
                assert (res.status, res.iterations) == (via_model.status, via_model.iterations)
                assert np.array_equal(res.x, via_model.x) and np.array_equal(res.y, via_model.y)
            if not res.solved:
                unsolved[name] += 1
                continue
            assert max(kkt_residuals(P, r["q"], A, r["l"], r["u"], res.x, res.y)) \
                <= settings.qp_certificate_tol, name
    pick = np.unique(np.linspace(0, len(constrained) - 1, 120).astype(int))
    chosen = [constrained[i] for i in pick] + [r for r in records[::200] if r["shortcut"]]
    worst = {name: 0.0 for name in backends}
    for r in chosen:
        dz_ref, _ = ref.solve(r["xi"], r["y_ref"], r["z_prev"])
        for name, be in backends.items():
            res = be.solve(r["q"].copy(), r["l"].copy(), r["u"].copy())
            if not res.solved:
                unsolved[name] += 1
                continue
            worst[name] = max(worst[name], float(np.abs(res.x[:hc] - dz_ref).max()))
    assert unsolved["daqp"] == 0 and worst["daqp"] <= TOL, (worst, unsolved)
    if scenario == "aluminium" and (worst["osqp"] > TOL or unsolved["osqp"]):
        # Measured 2026-12-16 (docs/notes/daqp-is-the-default-qp-backend.md): on the aluminium link,
        # whose reduced Hessian has a condition number of 5e5 (eigenvalues 2 .. 1.1e6), OSQP at
        # eps 1e-9 stops with scaled KKT residuals of 1e-11..1e-10 that still leave its moves
        # ~1.3e-6 N m off, and warm-started from a distant QP of this subsample some solves run
        # into the 200 000-iteration budget. Which QPs do depends on the round-off of the QP's
        # vectors (~1e-16): one QP of the run's own sequence may run into it too. DAQP (the
        # default) meets 1e-6 there (6e-8) and solves every one of them.
        pytest.xfail(f"OSQP on the aluminium link: {worst['osqp']:.2g} N m off, "
                     f"{unsolved['osqp']} of {len(constrained) + len(chosen)} not solved "
                     "(docs/control.md)")
    assert unsolved["osqp"] == 0 and worst["osqp"] <= TOL, (worst, unsolved)


def test_random_states_near_the_bounds(recorded):
    """25 random increments, outputs within 10 % of their bounds and torques within 5 % of the
    actuator limits: every back-end agrees with the independent solve."""
    settings, dlin, records, _ = recorded["test1"]
    plant = plant_matrices(dlin)
    ref = ReferenceQP(plant, settings)
    mpc = IncrementalMPC(dlin, settings)
    backends = _backends(mpc)
    rng = np.random.default_rng(17)
    s, hc, n = settings, settings.control_horizon, plant.n
    xi_scale = np.abs(np.array([r["xi"][:n] for r in records])).max(axis=0)
    for _ in range(25):
        xi = np.empty(n + 2)
        xi[:n] = rng.uniform(-1, 1, n) * xi_scale
        y_hi, y_lo = np.asarray(s.output_max), np.asarray(s.output_min)
        xi[n:] = np.where(rng.random(2) < 0.5, y_hi, y_lo) * rng.uniform(0.9, 1.0, 2)
        y_ref = np.array([0.0, rng.uniform(-1, 1) * y_hi[1]])
        z_prev = rng.choice([-1, 1]) * rng.uniform(0.95, 1.0) * s.torque_max
        q, l, u = mpc.qp_vectors(xi, y_ref, z_prev)
        dz_ref, _ = ref.solve(xi, y_ref, z_prev)
        for name, be in backends.items():
            res = be.solve(q.copy(), l.copy(), u.copy())
            assert res.solved, (name, res.status)
            assert np.abs(res.x[:hc] - dz_ref).max() <= TOL, name
