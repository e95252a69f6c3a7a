"""Rig effects in the model: hub friction (viscous, smoothed Coulomb), a tip payload, the drive's
torque calibration; their validation; and that their defaults change nothing.

References are independent of the code under test: closed-form rigid-body motion, the classic
cantilever-with-tip-mass frequency equation and static deflection, and a fingerprint of runs
taken with the code before these effects existed.
"""
import hashlib
import math

import numpy as np
import pytest
import scipy.optimize

from flexlink_model import FixedStepIntegrator, FlexibleLinkModel, LinkParameters, ParameterError
from flexlink_model.modes import hub_clamped_modes
from flexlink_sim.rig import RigConfig, SimulatedRig

# A link 1000 times stiffer than Table I (E and EJ scaled together, so the section stays
# consistent): its first mode is at ~120 Hz, so a torque of order 1 N m bends it by ~1e-6 rad
# and it moves as the rigid body the closed-form references describe.
STIFF = dict(young_modulus=230e12, flexural_stiffness=191670.0, mounting="horizontal")


def _fingerprint() -> str:
    """SHA-256 over open-loop integrator runs, linearisations and rig runs of Table I (both
    mountings). The same function run on commit 399c8d9 (before the rig-effect keys) gave
    GOLDEN; the defaults must reproduce it bit for bit."""
    h = hashlib.sha256()
    for mounting in ("below", "above"):
        model = FlexibleLinkModel(LinkParameters(mounting=mounting))
        integ = FixedStepIntegrator(model, 5e-4)
        eq = model.equilibrium(math.radians(15))
        x = eq.x.copy()
        integ.reset(x, eq.torque)
        for k in range(3000):
            x = integ.step(x, eq.torque + (2.0 if (k // 400) % 2 else -1.5))
            h.update(x.tobytes())
        lin = model.linearize(0.2).discretize(1e-3)
        h.update(lin.A.tobytes())
        h.update(lin.B.tobytes())
        rig = SimulatedRig(model, RigConfig(seed=3))
        s = rig.reset(0.1)
        for k in range(1500):
            s = rig.step(math.sin(k * 0.01) * 3.0)
            h.update(np.array([s.position, s.velocity, s.effort, s.strain]).tobytes())
            h.update(s.true_state.tobytes())
    return h.hexdigest()


GOLDEN = "c4d4aa00cab482d7fe483d1e31806a950bb6c7fe6ffc6f49f224306f76bc2a3d"


def test_defaults_leave_table_one_runs_bit_for_bit_unchanged():
    assert _fingerprint() == GOLDEN


# -- validation -------------------------------------------------------------------------------
@pytest.mark.parametrize("key, value, match", [
    ("hub_viscous_friction", -0.1, r"hub_viscous_friction = -0.1 N m s/rad is out of range: allowed 0.0 <= value"),
    ("hub_coulomb_friction", -1.0, r"hub_coulomb_friction = -1.0 N m is out of range"),
    ("hub_coulomb_friction", 10.0, r"not below torque_limit = 10.0 N m"),
    ("hub_coulomb_velocity", 0.0, r"hub_coulomb_velocity = 0.0 rad/s is out of range: allowed 0.0 < value"),
    ("tip_mass", -0.5, r"tip_mass = -0.5 kg is out of range"),
    ("tip_mass", float("nan"), r"tip_mass = nan must be finite"),
    ("tip_inertia", -1e-3, r"tip_inertia = -0.001 kg m\^2 is out of range"),
    ("torque_gain", 0.0, r"torque_gain = 0.0 - is out of range: allowed 0.0 < value <= 10.0"),
    ("torque_gain", "1", r"torque_gain = '1' must be a number"),
    ("torque_offset", -10.0, r"torque_offset = -10.0 N m: its magnitude must be below torque_limit"),
])
def test_rig_effect_keys_are_validated(key, value, match):
    with pytest.raises(ParameterError, match=match):
        LinkParameters(**{key: value})


def test_rig_effect_keys_round_trip_through_a_link_file(tmp_path):
    from flexlink_model import load_parameters, save_parameters
    p = LinkParameters(hub_viscous_friction=0.02, hub_coulomb_friction=0.1, tip_mass=0.3,
                       tip_inertia=1e-4, torque_gain=0.95, torque_offset=0.05)
    save_parameters(p, tmp_path / "link.yaml")
    assert load_parameters(tmp_path / "link.yaml") == p


# -- payload ----------------------------------------------------------------------------------
@pytest.mark.parametrize("n_elements", [1, 4])
def test_tip_mass_static_deflection_of_the_horizontal_link(n_elements):
    """Horizontal cantilever (mounting 'below', q = 90 deg) under its own weight w = m g and a
    tip load P = m_t g: w_tip = w L^4 / (8 EJ) + P L^3 / (3 EJ). Hermite elements with
    work-equivalent loads are exact at the nodes for both loads, so the tolerance is rounding
    (1e-9, the solve's conditioning ~1e6 times machine precision). The hold torque is the
    rigid moment g (m L^2 / 2 + m_t L): the transverse deflection does not change the lever
    arm, the axial strain (~1e-10) does, far below 1e-8."""
    p = LinkParameters(n_elements=n_elements, tip_mass=0.4)
    eq = FlexibleLinkModel(p).equilibrium(math.pi / 2)
    w_tip = eq.x[3 * n_elements - 2]
    L, ej, g = p.length, p.flexural_stiffness, p.gravity
    expected = p.mass_per_length * g * L**4 / (8 * ej) + p.tip_mass * g * L**3 / (3 * ej)
    assert math.isclose(abs(w_tip), expected, rel_tol=1e-9)
    moment = g * (p.mass_per_length * L**2 / 2 + p.tip_mass * L)
    assert math.isclose(abs(eq.torque), moment, rel_tol=1e-8)


def _tip_mass_cantilever_frequencies(p, count):
    """Roots lambda = beta L of 1 + cos(l) cosh(l) + mu l (cos(l) sinh(l) - sin(l) cosh(l)) = 0,
    mu = m_t / (m L): the Euler-Bernoulli cantilever carrying a point mass at its tip."""
    mu = p.tip_mass / (p.mass_per_length * p.length)

    def f(lam):
        return (1 + math.cos(lam) * math.cosh(lam)
                + mu * lam * (math.cos(lam) * math.sinh(lam) - math.sin(lam) * math.cosh(lam)))

    grid = np.linspace(0.5, 12.0, 2000)
    vals = [f(x) for x in grid]
    roots = [scipy.optimize.brentq(f, a, b) for a, b, fa, fb in zip(grid, grid[1:], vals, vals[1:])
             if fa * fb < 0][:count]
    scale = math.sqrt(p.flexural_stiffness / p.mass_per_length) / (2 * math.pi * p.length**2)
    return np.array(roots) ** 2 * scale


def test_tip_mass_lowers_the_cantilever_modes_as_the_frequency_equation_says():
    """Hub clamped, tip mass = the link's own mass: the first three bending frequencies against
    the analytic ones. Tolerance 0.1 %: the 12-element mesh's own discretisation error for
    the third mode (h^4 convergence of Hermite elements) is below 0.01 %."""
    p = LinkParameters(n_elements=12, tip_mass=0.788 * 1.5)
    got = hub_clamped_modes(FlexibleLinkModel(p)).bending_hz[:3]
    expected = _tip_mass_cantilever_frequencies(p, 3)
    assert expected[0] < 0.6 * 3.88      # the mass halves the first mode: the check has teeth
    np.testing.assert_allclose(got, expected, rtol=1e-3)


def _run(model, x0, torque, seconds, dt=5e-4):
    integ = FixedStepIntegrator(model, dt)
    x = np.array(x0, dtype=float)
    integ.reset(x, torque)
    out = [x]
    for _ in range(int(round(seconds / dt))):
        x = integ.step(x, torque)
        out.append(x)
    return np.array(out)


def test_payload_adds_its_inertia_to_the_rigid_body():
    """Gravity off, stiff link, constant torque from rest: q(T) = tau T^2 / (2 J) with
    J = J_hub + m L^3 / 3 + m_t L^2 + J_t. Tolerance 0.1 %: the elastic lag of the stiff link is
    ~1e-6 rad against q ~ 0.5 rad; the generalised-alpha error on a parabola is nil."""
    p = LinkParameters(**STIFF, tip_mass=0.5, tip_inertia=0.05)
    model = FlexibleLinkModel(p)
    j_total = p.hub_inertia + p.mass_per_length * p.length**3 / 3 + 0.5 * p.length**2 + 0.05
    tau, seconds = 1.0, 1.0
    xs = _run(model, np.zeros(model.n_state), tau, seconds)
    assert math.isclose(xs[-1, model.q_index], tau * seconds**2 / (2 * j_total), rel_tol=1e-3)
    assert math.isclose(p.rigid_inertia, j_total, rel_tol=1e-12)


# -- friction ---------------------------------------------------------------------------------
def test_viscous_friction_decays_the_hub_speed_at_c_over_j():
    """Gravity off, stiff link spinning at 1 rad/s, no torque: q'(t) = exp(-c t / J). Tolerance
    0.5 %: the centrifugal stretch changes J by ~1e-9; the elastic lag is ~1e-6."""
    p = LinkParameters(**STIFF, hub_viscous_friction=0.3)
    model = FlexibleLinkModel(p)
    x0 = np.zeros(model.n_state)
    x0[-1] = 1.0
    xs = _run(model, x0, 0.0, 2.0)
    expected = math.exp(-0.3 * 2.0 / p.rigid_inertia)
    assert expected < 0.6                 # it decays visibly within the run
    assert math.isclose(xs[-1, -1], expected, rel_tol=5e-3)
    # The controllers' linear model keeps the viscous friction: its rigid-body pole is -c / J
    # (1 % for the coupling to the elastic modes through the hub row of the mass matrix).
    poles = np.linalg.eigvals(model.linearize(0.0).A)
    rigid = min((z for z in poles if abs(z) > 1e-9), key=abs)
    assert math.isclose(rigid.real, -0.3 / p.rigid_inertia, rel_tol=1e-2)


def test_coulomb_friction_holds_below_the_breakaway_torque_and_slides_above():
    """Gravity off, stiff link. Below F_c the smoothed friction lets the hub creep at most at
    v_s artanh(tau / F_c), its steady speed: the hub stays within that creep of rest. Above, it
    slides at (tau - F_c) / J; while q' is still of order v_s the friction falls short of F_c,
    which gains at most F_c / J * int (1 - tanh(a t / v_s)) dt = F_c v_s ln 2 / (tau - F_c)
    of speed (a >= (tau - F_c) / J): q'(T) must lie between the slide and the slide plus that."""
    p = LinkParameters(**STIFF, hub_coulomb_friction=0.5)
    model = FlexibleLinkModel(p)
    j = p.rigid_inertia
    xs = _run(model, np.zeros(model.n_state), 0.25, 1.0)
    creep = p.hub_coulomb_velocity * math.atanh(0.5)
    assert np.max(np.abs(xs[:, -1])) <= creep * 1.001
    assert abs(xs[-1, model.q_index]) <= creep * 1.0
    xs = _run(model, np.zeros(model.n_state), 1.0, 1.0)
    slide = (1.0 - 0.5) / j
    gain = 0.5 * p.hub_coulomb_velocity * math.log(2) / (1.0 - 0.5)
    assert slide <= xs[-1, -1] <= slide + gain


def test_coulomb_friction_on_the_table_one_hub_matches_the_reference_solution():
    """The light Table I hub (0.005 kg m^2) against a steep smoothing (F_c / v_s = 50 N m s):
    the Newton iteration must still converge in its three iterations. A free swing from 15 deg
    with Coulomb and viscous friction, fixed step (0.5 ms) vs Radau at tight tolerances: the
    same comparison without friction differs by 6.9e-5 rad (the scheme's second-order error);
    with friction it must stay within twice that (a fixed iteration matrix gave 7.5e-4).
    The torque is constant, so Radau runs in one go (no restart at each sample) at rtol 1e-6,
    atol 1e-9: 5e-11 rad from a run restarted every 1 ms at rtol 1e-8, in a third of its time,
    six orders below the bound."""
    from scipy.integrate import solve_ivp
    p = LinkParameters(hub_coulomb_friction=0.5, hub_viscous_friction=0.05)
    model = FlexibleLinkModel(p)
    x0 = model.equilibrium(math.radians(15)).x
    t = np.arange(0, 0.3 + 1e-9, 1e-3)
    sol = solve_ivp(lambda _t, y: model.state_derivative(y, 0.0), (0.0, t[-1]), x0,
                    method="Radau", rtol=1e-6, atol=1e-9, t_eval=t)
    assert sol.success, sol.message
    ref = sol.y.T
    xs = _run(model, x0, 0.0, 0.3)[::2]
    assert np.max(np.abs(xs[:, model.q_index] - ref[:, model.q_index])) < 1.4e-4


# -- drive calibration ------------------------------------------------------------------------
def test_rig_applies_gain_times_command_plus_offset_and_reports_the_command():
    """Gravity off, stiff link, command 1 N m held for 1 s through the rig: the hub moves as
    under (gain * 1 + offset) N m (closed form as above, 0.5 %: the rig's 1 ms hold and the
    first period's start), while the effort it reports is the command."""
    p = LinkParameters(**STIFF, torque_gain=0.8, torque_offset=0.1)
    rig = SimulatedRig(FlexibleLinkModel(p), RigConfig(strain_noise=False))
    rig.reset(0.0)
    for _ in range(1000):
        s = rig.step(1.0)
    assert s.effort == 1.0
    expected = 0.9 * 1.0**2 / (2 * p.rigid_inertia)
    assert math.isclose(s.true_state[FlexibleLinkModel(p).q_index], expected, rel_tol=5e-3)


def test_rig_with_a_miscalibrated_drive_starts_at_rest():
    """Under gravity at 10 deg the rig starts held: the command it holds with is the one whose
    applied torque balances gravity, so the link stays put (within 1e-9 rad over 0.2 s:
    rounding of the equilibrium solve)."""
    p = LinkParameters(torque_gain=1.2, torque_offset=-0.3)
    model = FlexibleLinkModel(p)
    rig = SimulatedRig(model, RigConfig(strain_noise=False))
    s = rig.reset(math.radians(10))
    held = s.effort
    for _ in range(200):
        s = rig.step(held)
    assert abs(s.true_state[model.q_index] - math.radians(10)) < 1e-9
    assert math.isclose(1.2 * held - 0.3, model.equilibrium(math.radians(10)).torque, rel_tol=1e-12)


def test_compiled_run_equals_stepping_one_period_at_a_time():
    """FixedStepIntegrator.run (one compiled loop over a recording) takes exactly the steps of
    step() called from Python: identical states, bit for bit, with friction on."""
    p = LinkParameters(hub_coulomb_friction=0.2, hub_viscous_friction=0.05, torque_gain=0.9)
    model = FlexibleLinkModel(p)
    x0 = model.equilibrium(0.1).x
    torques = np.sin(np.arange(300) * 0.05) * 2.0
    a = FixedStepIntegrator(model, 5e-4)
    a.reset(x0, torques[0])
    q, strain, x_end = a.run(x0.copy(), torques, 2, model.matrices.strain_row)
    b = FixedStepIntegrator(model, 5e-4)
    b.reset(x0, torques[0])
    x = x0.copy()
    qs = []
    for tk in torques:
        qs.append(x[model.q_index])
        x = b.step(b.step(x, tk), tk)
    np.testing.assert_array_equal(q, np.array(qs))
    np.testing.assert_array_equal(x_end, x)
    with pytest.raises(ValueError, match="finite"):
        a.run(x0.copy(), np.array([0.0, np.nan]), 2, model.matrices.strain_row)
