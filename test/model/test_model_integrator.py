"""The fixed-step generalised-alpha integrator: accuracy vs a reference, order, stability,
and a clear stop on divergence."""
import math

import numpy as np
import pytest

from flexlink_model import FixedStepIntegrator, FlexibleLinkModel, LinkParameters, simulate_reference
from flexlink_model import _kernels
from flexlink_sim import RigConfig, SimulatedRig, SimulationDiverged

TS = 1e-3


@pytest.fixture(scope="module")
def model():
    return FlexibleLinkModel(LinkParameters())


def pulse_torque(hold, k):
    """The test motion: +3 N m for 0.2 s, -3 N m for 0.2 s, then the holding torque alone
    (from rest at q = 0 with gravity: a 13.8 deg swing that rings the flexible modes)."""
    return hold + (3.0 if k < 200 else (-3.0 if k < 400 else 0.0))


def run_fixed(model, dt_substeps, n_samples):
    eq = model.equilibrium(0.0)
    integ = FixedStepIntegrator(model, TS / dt_substeps)
    x = eq.x.copy()
    integ.reset(x, eq.torque)
    out = [x]
    for k in range(n_samples):
        for _ in range(dt_substeps):
            x = integ.step(x, pulse_torque(eq.torque, k))
        out.append(x)
    return np.array(out)


def strain_of(model, states):
    return states[:, :model.n_elastic] @ model.matrices.strain_row


@pytest.mark.slow
# CPU-bound (3.4 s at load average 3); the session's 300 s hang guard was exceeded at load
# average ~15 on 2 cores, where it gets a small share of a CPU. Still bounds a hang.
@pytest.mark.timeout(1800)
def test_fixed_step_agrees_with_radau_over_two_seconds(model, record_property, capsys):
    """Radau IIA (restarted at each 10 ms sample so the torque steps are hit exactly) against
    the fixed-step integrator at 1, 0.5 and 0.25 ms, sampled every 10 ms. The reference runs at
    rtol 1e-6, atol 1e-9: against rtol 1e-8, atol 1e-10 (twice the run time) it differs by
    1.3e-8 deg in hub angle and 2.9e-8 of the strain range, five orders below the smallest
    error asserted here (0.0017 deg, 0.67 %), so the reference's own error does not show.
    Measured hub-angle error 0.023 / 0.0073 / 0.0017 deg over a 13.8 deg range, strain error
    12.6 / 2.8 / 0.67 % of its (10 ms sampled) range; tolerances 1.5 x those. Halving the step
    divides the hub-angle error by 3.1 and 4.3 (second order): asserted > 3."""
    eq = model.equilibrium(0.0)
    n = 2000
    t = np.arange(0, n + 1, 10) * TS
    ref = simulate_reference(model, eq.x, lambda tt: pulse_torque(eq.torque, int(round(tt / TS))),
                             t, rtol=1e-6, atol=1e-9)
    q_ref, s_ref = ref[:, model.q_index], strain_of(model, ref)
    q_range, s_range = np.ptp(q_ref), np.ptp(s_ref)
    assert 13.0 < math.degrees(q_range) < 15.0
    q_err, s_err = [], []
    for sub in (1, 2, 4):
        states = run_fixed(model, sub, n)[::10]
        q_err.append(math.degrees(np.max(np.abs(states[:, model.q_index] - q_ref))))
        s_err.append(np.max(np.abs(strain_of(model, states) - s_ref)) / s_range)
    # plain floats: the property travels to the xdist controller, which cannot serialize numpy's
    record_property("fixed_step_q_error_deg", [float(e) for e in q_err])
    record_property("fixed_step_strain_error_rel", [float(e) for e in s_err])
    with capsys.disabled():
        print(f"\n[integrator] vs Radau, dt = 1/0.5/0.25 ms: q error {np.round(q_err, 5)} deg, "
              f"strain error {np.round(np.array(s_err) * 100, 2)} % of range")
    assert q_err[0] < 0.035 and q_err[1] < 0.011 and q_err[2] < 0.0026
    assert s_err[0] < 0.19 and s_err[1] < 0.043 and s_err[2] < 0.01
    assert q_err[0] / q_err[1] > 3 and q_err[1] / q_err[2] > 3
    assert s_err[1] / s_err[2] > 3


def test_second_order_against_a_fine_step(model):
    """The same order check without the slow reference: errors at 1, 0.5, 0.25 ms over the
    first 0.6 s measured against the integrator at 1/32 ms (whose own error is 1/256 of the
    0.5 ms one, so it does not spoil the ratio). Asserted ratio > 3 (second order: 4)."""
    n = 600
    fine = run_fixed(model, 32, n)
    errors = []
    for sub in (1, 2, 4):
        states = run_fixed(model, sub, n)
        errors.append(np.max(np.abs(states[:, model.q_index] - fine[:, model.q_index])))
    assert errors[0] / errors[1] > 3 and errors[1] / errors[2] > 3, errors


def test_stable_over_twenty_seconds_of_free_swinging(model):
    """Released from rest at 20 deg with no torque, dt = 1 ms: the pendulum swings, the flexible
    modes ring down. No growth: the hub swing in the last 2 s is at most that of the first 2 s
    (the pendulum is damped only through its coupling with the elastic damping, so it decays
    slowly), and the strain oscillation in the last 2 s is far below that of the first."""
    integ = FixedStepIntegrator(model, TS)
    x = model.equilibrium(math.radians(20.0)).x.copy()
    integ.reset(x, 0.0)
    q, s = [], []
    for _ in range(20000):
        x = integ.step(x, 0.0)
        q.append(x[model.q_index])
        s.append(model.matrices.strain_row @ x[:model.n_elastic])
    q, s = np.array(q), np.array(s)
    assert np.all(np.isfinite(q))
    assert np.max(np.abs(q[-2000:])) <= np.max(np.abs(q[:2000]))
    assert np.max(np.abs(q[-2000:])) > math.radians(15.0)     # still swinging: not over-damped
    # Strain about its mean (the quasi-static part follows the swing): the ringing must decay.
    ring = lambda a: np.ptp(a - np.convolve(a, np.ones(50) / 50, mode="same"))  # noqa: E731
    assert ring(s[-2000:-100]) < 0.5 * ring(s[100:2000])


def test_compiled_residual_equals_numpy_model(model):
    """_kernels.residual must be M(u) a - h(x, tau) of FlexibleLinkModel, to rounding (1e-9 of
    the largest term: K u with K ~ 1e8)."""
    rng = np.random.default_rng(1)
    mats = model.matrices
    packed_m, packed_v, consts = _kernels.pack(model, 0, 0, 0, 0, 0, 0, 0, 0)
    n = model.n_elastic
    for _ in range(5):
        x = np.concatenate([rng.normal(0, 1e-3, n), [rng.uniform(-1, 1)],
                            rng.normal(0, 1e-1, n), [rng.uniform(-3, 3)]])
        acc = rng.normal(0, 10.0, model.n_dof)
        tau = rng.uniform(-5, 5)
        expected = model.mass_matrix(x[:n]) @ acc - model.generalized_forces(x, tau)
        got = _kernels.residual(n, x[:model.n_dof], x[model.n_dof:], acc, tau, mats.stiffness,
                                mats.damping, mats.gyro, mats.mass, mats.first_moment,
                                mats.axial_moment, mats.rotation_moment,
                                mats.rigid_first_moment, mats.rigid_inertia + model.params.hub_inertia,
                                model.g)
        scale = np.max(np.abs(mats.stiffness @ x[:n]))
        assert np.max(np.abs(got - expected)) < 1e-9 * scale
    assert packed_m.shape == (4, n, n) and packed_v.shape == (4, n) and consts.shape == (16,)


@pytest.mark.parametrize("kwargs, match", [
    ({"dt": 0.0}, "dt must be a positive number of seconds"),
    ({"dt": float("nan")}, "dt must be a positive number of seconds"),
    ({"dt": 1e-3, "rho_inf": 1.5}, r"rho_inf must be in \[0, 1\]"),
    ({"dt": 1e-3, "newton_iterations": 0}, "newton_iterations must be an integer >= 1"),
])
def test_integrator_rejects_bad_arguments(model, kwargs, match):
    with pytest.raises(ValueError, match=match):
        FixedStepIntegrator(model, **kwargs)


def test_integrator_raises_on_non_finite_state(model):
    integ = FixedStepIntegrator(model, TS)
    x = model.equilibrium(0.0).x.copy()
    integ.reset(x, 0.0)
    x[3] = np.nan
    with pytest.raises(FloatingPointError, match="diverged"):
        integ.step(x, 0.0)
    with pytest.raises(ValueError, match=r"state must have shape \(26,\)"):
        integ.step(np.zeros(25), 0.0)


def test_rig_stops_with_simulation_diverged_on_absurd_torque():
    """A 1e6 N m actuator (torque_limit raised to allow it) spins the link so fast that the
    centrifugal stretch and whip exceed any elastic deflection a steel rod can have: the rig
    must stop with SimulationDiverged (not return NaN or a nonsense state)."""
    model = FlexibleLinkModel(LinkParameters(torque_limit=1e6))
    rig = SimulatedRig(model, RigConfig(strain_noise=False))
    with pytest.raises(SimulationDiverged, match=r"at t = \d+\.\d+ s"):
        for _ in range(2000):
            rig.step(1e6)


def test_rig_stops_on_a_link_too_soft_to_hold_itself():
    """E reduced 1e6-fold (and EJ with it, so the section stays consistent): at 20 deg the
    static sag alone would be metres; the simulation is not physical and must stop."""
    soft = LinkParameters(young_modulus=230e3, flexural_stiffness=191.67e-6)
    rig = SimulatedRig(FlexibleLinkModel(soft), RigConfig(strain_noise=False))
    rig.reset(0.0)
    with pytest.raises(SimulationDiverged, match="elastic displacement reached"):
        for _ in range(5000):
            rig.step(5.0)


def test_restart_from_known_accelerations_is_reset(model):
    """``restart(acc)`` with the accelerations ``reset`` would compute (at the torque held over
    the last step) continues exactly as ``reset`` does: the same float operations from the same
    history, so equal to the last bit. A wrong shape is refused."""
    held, moved = 0.4, model.equilibrium(0.1).x + 1e-4
    a = FixedStepIntegrator(model, 5e-4)
    a.hold(model.equilibrium(0.0).x, held, 3)
    a.restart(model.accelerations(moved, held))
    b = FixedStepIntegrator(model, 5e-4)
    b.reset(moved, held)
    np.testing.assert_array_equal(a.accelerations, b.accelerations)
    np.testing.assert_array_equal(a.hold(moved, -0.3, 4)[0], b.hold(moved, -0.3, 4)[0])
    with pytest.raises(ValueError, match="accelerations must have shape"):
        a.restart(np.zeros(3))
