"""Static equilibrium under gravity vs the closed-form beam solutions.

For Euler-Bernoulli elements with cubic Hermite interpolation and consistent (work-equivalent)
loads, the finite-element solution of a uniformly loaded beam is exact at the nodes (the
Green's function of the 4th-order problem is a cubic between nodes), and so is the linear bar
element for the axial problem. Nodal values must therefore match the formulas to rounding:
relative tolerance 1e-9 (the solve is conditioned ~1e6 by the axial/bending stiffness ratio).
Between the nodes the cubic interpolant of a quartic deflection is not exact; its error is
bounded by h^4 max|w''''| / 384 = w h^4 / (384 EJ), which we also check.
"""
import math

import numpy as np
import pytest

from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_model.analytic import cantilever_self_weight_tip_deflection
from flexlink_model.fem import displacement_field

NODAL = 1e-9


def exact_deflection(x, p, load):
    """Cantilever under a uniform transverse load ``load`` [N/m]: w(x) = load x^2 (6 L^2 - 4 L x
    + x^2) / (24 EJ) and its slope."""
    L, ej = p.length, p.flexural_stiffness
    w = load * x**2 * (6 * L**2 - 4 * L * x + x**2) / (24 * ej)
    slope = load * x * (3 * L**2 - 3 * L * x + x**2) / (6 * ej)
    return w, slope


@pytest.mark.parametrize("n_elements", [1, 4, 7])
def test_horizontal_link_self_weight_deflection(n_elements):
    """Mounting 'below', q = pi/2: the link is horizontal, gravity is transverse to it."""
    p = LinkParameters(n_elements=n_elements)
    model = FlexibleLinkModel(p)
    eq = model.equilibrium(math.pi / 2)
    u = eq.x[:model.n_elastic]
    # In the ERLS frame the weight m g acts towards -w (the link frame is rotated by +90 deg
    # from the hanging direction, so gravity points along -y_link).
    load = -p.mass_per_length * p.gravity
    tip = cantilever_self_weight_tip_deflection(p.length, p.flexural_stiffness,
                                                p.mass_per_length, p.gravity)
    assert np.isclose(tip, 0.788 * 9.81 * 1.5**4 / (8 * 191.67))     # 25.5 mm
    nodes = model.matrices.node_positions[1:]
    w_exact, slope_exact = exact_deflection(nodes, p, load)
    assert np.allclose(u[1::3], w_exact, rtol=NODAL, atol=0)
    assert np.allclose(u[2::3], slope_exact, rtol=NODAL, atol=0)
    assert np.isclose(u[-2], -tip, rtol=NODAL)
    # No axial load when the link is horizontal (q = pi/2 is exact up to cos(pi/2) = 6e-17).
    assert np.max(np.abs(u[0::3])) < 1e-15
    # Between nodes: the cubic interpolant's error bound w h^4 / (384 EJ).
    x = np.linspace(0.0, p.length, 301)
    field = displacement_field(p, u, x)
    bound = abs(load) * p.element_length**4 / (384 * p.flexural_stiffness)
    assert np.max(np.abs(field[1] - exact_deflection(x, p, load)[0])) <= bound * (1 + 1e-6) + 1e-15
    # The hub holds the weight's moment m g L^2 / 2 (the lever arm is along the undeformed link,
    # which the transverse deflection does not change): 8.70 N m.
    assert np.isclose(eq.torque, p.mass_per_length * p.gravity * p.length**2 / 2, rtol=1e-12)


def test_mountings_and_sign_of_the_deflection():
    """'above' at q = pi/2 is the same horizontal link pointing the other way: the weight
    bends it towards +w and the hub torque changes sign; 'horizontal' has no gravity load."""
    below = FlexibleLinkModel(LinkParameters()).equilibrium(math.pi / 2)
    above = FlexibleLinkModel(LinkParameters(mounting="above")).equilibrium(math.pi / 2)
    flat = FlexibleLinkModel(LinkParameters(mounting="horizontal")).equilibrium(math.pi / 2)
    n = 12
    assert np.allclose(above.x[:n], -below.x[:n], rtol=1e-12, atol=1e-18)
    assert np.isclose(above.torque, -below.torque)
    assert np.all(flat.x[:n] == 0.0) and flat.torque == 0.0


def test_hanging_link_stretches_under_its_own_weight():
    """q = 0, mounting 'below': an axial load m g; bar solution a(x) = m g (L x - x^2 / 2) / EA
    (exact at the nodes for linear elements), no bending, no hub torque."""
    p = LinkParameters()
    model = FlexibleLinkModel(p)
    eq = model.equilibrium(0.0)
    u = eq.x[:model.n_elastic]
    x = model.matrices.node_positions[1:]
    axial = p.mass_per_length * p.gravity * (p.length * x - x**2 / 2) / p.axial_stiffness
    assert np.allclose(u[0::3], axial, rtol=NODAL, atol=0)
    assert np.all(u[1::3] == 0.0) and np.all(u[2::3] == 0.0)
    assert abs(eq.torque) < 1e-15


@pytest.mark.parametrize("mounting", ["below", "above"])
@pytest.mark.parametrize("q_deg", [0.0, 15.0, -20.0, 90.0])
def test_equilibrium_is_an_equilibrium(mounting, q_deg):
    """state_derivative at (x_e, torque_e) is zero: accelerations below 1e-9 of the gravity
    acceleration scale (rounding of K u with K ~ 1e8 and u ~ 1e-7 axial)."""
    model = FlexibleLinkModel(LinkParameters(mounting=mounting))
    eq = model.equilibrium(math.radians(q_deg))
    dx = model.state_derivative(eq.x, eq.torque)
    assert np.all(dx[:model.n_dof] == 0.0)      # at rest
    assert np.max(np.abs(dx[model.n_dof:])) < 1e-9 * model.params.gravity
    # The holding torque: the rigid moment m g L^2 / 2 sin q, minus the moment of the weight's
    # axial component m g cos q on the transverse deflection (which moves the centre of mass
    # towards the vertical): int w dx = m g sin q L^5 / (20 EJ), a 1.3 % correction at 15 deg.
    # The FE integral of w is that of the cubic interpolant: its error is at most
    # L * w h^4 / (384 EJ) times m g cos q (6e-6 N m for 4 elements; measured 4-5e-6).
    mg, L, ej, q = 0.788 * 9.81, 1.5, 191.67, math.radians(q_deg)
    sign = 1 if mounting == "below" else -1
    expected = sign * mg * L**2 / 2 * math.sin(q) - mg**2 * math.cos(q) * math.sin(q) * L**5 / (20 * ej)
    h = L / model.params.n_elements
    bound = abs(math.cos(q)) * mg * L * mg * abs(math.sin(q)) * h**4 / (384 * ej)
    assert abs(eq.torque - expected) <= 1.5 * bound + 1e-12, (eq.torque, expected, bound)


def test_equilibrium_rejects_non_finite_angle():
    with pytest.raises(ValueError, match="finite"):
        FlexibleLinkModel().equilibrium(float("nan"))


def test_displacement_field_checks_shape():
    with pytest.raises(ValueError, match=r"u must have shape \(12,\)"):
        displacement_field(LinkParameters(), np.zeros(11), np.array([0.5]))
