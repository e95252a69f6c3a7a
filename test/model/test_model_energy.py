"""Energy: the model is an exact Lagrangian system, so without damping T + V is conserved.

Initial state for all cases: the first two hub-free bending modes with a 1 cm tip deflection,
the hub spinning at 1 rad/s (and, with gravity, started 20 deg from the vertical): every term
of the equations (centrifugal, Coriolis, rigid/elastic coupling, gravity) does work.

Energies are compared relative to the energy of the motion, E0 - V(rest at q = 0), so that the
gravity potential's arbitrary zero does not inflate or deflate the bound.
"""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexlink_model import FixedStepIntegrator, FlexibleLinkModel, LinkParameters
from flexlink_model.modes import hub_free_modes

UNDAMPED = dict(rayleigh_alpha=0.0, rayleigh_beta=0.0)


def initial_state(model, q0_deg=0.0):
    modes = hub_free_modes(model)
    n = model.n_elastic
    phi = modes.bending_shapes[:, 0] + 0.5 * modes.bending_shapes[:, 1]
    x0 = np.zeros(model.n_state)
    x0[:model.n_dof] = phi * 0.01 / abs(phi[n - 2])     # 1 cm at the tip
    x0[n] += math.radians(q0_deg)
    x0[model.n_dof + n] = 1.0                          # hub at 1 rad/s
    return x0


def total(model, x):
    return sum(model.energy(x))


def motion_energy_scale(model, x0):
    rest = model.equilibrium(0.0).x
    return total(model, x0) - total(model, rest)


@pytest.mark.parametrize("gravity, q0_deg", [(0.0, 0.0), (9.81, 20.0)])
def test_reference_integration_conserves_energy(gravity, q0_deg):
    """Tight-tolerance reference (rtol 1e-8, atol 1e-10) over 0.08 s (1.3 periods of the first
    mode, 7 of the 91 Hz mode): drift bound 1e-9 of the motion energy (measured 4e-14 without
    gravity, 4e-13 with; 7e-15 and 5e-15 at rtol 1e-10, which costs 40 % more calls: the step
    is set by the stability of the kHz axial modes as much as by the tolerance). DOP853 is used,
    not Radau: undamped, the kHz axial modes keep ringing and Radau needed 28 s (215 000 calls)
    for 0.2 s. A wrong sign or a missing term in any of the coupling terms shows up as a drift
    of order 1e-3 or more."""
    model = FlexibleLinkModel(LinkParameters(gravity=gravity, **UNDAMPED))
    x0 = initial_state(model, q0_deg)
    e0 = total(model, x0)
    sol = solve_ivp(lambda t, y: model.state_derivative(y, 0.0), (0.0, 0.08), x0,
                    method="DOP853", rtol=1e-8, atol=1e-10, t_eval=np.linspace(0, 0.08, 41))
    assert sol.success
    energies = np.array([total(model, sol.y[:, k]) for k in range(sol.y.shape[1])])
    drift = np.max(np.abs(energies - e0)) / motion_energy_scale(model, x0)
    assert drift < 1e-9, drift
    # The energy really moved between its kinetic and potential forms.
    kinetic = np.array([model.energy(sol.y[:, k])[0] for k in range(sol.y.shape[1])])
    assert np.ptp(kinetic) > 0.01 * motion_energy_scale(model, x0)


@pytest.mark.parametrize("gravity, q0_deg", [(0.0, 0.0), (9.81, 20.0)])
def test_fixed_step_trapezoidal_energy_is_bounded(gravity, q0_deg):
    """rho_inf = 1 (no numerical dissipation) at dt = 1 ms over 20 s. The scheme conserves a
    modified energy, so the true energy error oscillates, bounded, with no drift. Measured:
    within 1e-5 of the motion energy, the means of the first and last 5 s agree to 4e-7.
    Asserted: |error| < 1e-4 and |drift| < 1e-5.

    newton_iterations=4: with the default 2 modified-Newton iterations and no damping of any
    kind, the unconverged solve feeds energy in (the trapezoidal rule diverges after ~9 s at
    2 cm tip amplitude); the default rho_inf = 0.8 outweighs it (see the next test)."""
    model = FlexibleLinkModel(LinkParameters(gravity=gravity, **UNDAMPED))
    x = initial_state(model, q0_deg)
    scale, e0 = motion_energy_scale(model, x), total(model, x)
    integ = FixedStepIntegrator(model, 1e-3, rho_inf=1.0, newton_iterations=4)
    errors = []
    for k in range(20000):
        x = integ.step(x, 0.0)
        if k % 10 == 0:
            errors.append((total(model, x) - e0) / scale)
    errors = np.array(errors)
    assert np.max(np.abs(errors)) < 1e-4
    quarter = len(errors) // 4
    assert abs(errors[-quarter:].mean() - errors[:quarter].mean()) < 1e-5


@pytest.mark.parametrize("gravity, q0_deg", [(0.0, 0.0), (9.81, 20.0)])
def test_default_integrator_never_gains_energy(gravity, q0_deg):
    """The simulator's settings (rho_inf = 0.8, 2 iterations), no physical damping: the
    numerical damping of the kHz mesh modes makes the energy decrease; it must never grow
    (measured max +2e-6 of the motion energy at the first samples, -0.3 % after 20 s)."""
    model = FlexibleLinkModel(LinkParameters(gravity=gravity, **UNDAMPED))
    x = initial_state(model, q0_deg)
    scale, e0 = motion_energy_scale(model, x), total(model, x)
    integ = FixedStepIntegrator(model, 1e-3)
    errors = []
    for k in range(20000):
        x = integ.step(x, 0.0)
        if k % 10 == 0:
            errors.append((total(model, x) - e0) / scale)
    assert max(errors) < 1e-5
    assert errors[-1] < 0.0


@pytest.mark.parametrize("gravity, q0_deg", [(0.0, 0.0), (9.81, 20.0)])
def test_damping_dissipates_monotonically(gravity, q0_deg):
    """Table I Rayleigh damping: dE/dt = -u'^T C u' <= 0, so the energy sampled every 10 ms
    must not increase beyond the integrator's bounded energy error (1e-5 of the motion energy,
    previous tests; measured increase at most 5e-9); over 5 s it falls clearly."""
    model = FlexibleLinkModel(LinkParameters(gravity=gravity))
    x = initial_state(model, q0_deg)
    scale = motion_energy_scale(model, x)
    integ = FixedStepIntegrator(model, 1e-3)
    energies = [total(model, x)]
    for k in range(5000):
        x = integ.step(x, 0.0)
        if k % 10 == 9:
            energies.append(total(model, x))
    steps = np.diff(energies) / scale
    assert np.max(steps) < 1e-5, np.max(steps)
    assert (energies[0] - energies[-1]) / scale > 0.01
