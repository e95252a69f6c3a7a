"""Modal analysis vs the analytic Euler-Bernoulli beam (the anchors of docs/model.md).

Gravity is off for the comparisons (the analytic values have none); a separate test shows what
gravity does to the linearised model's flexible frequencies.

Tolerances (issue 2): the cubic Hermite element's frequency error grows like (k / N)^4 with the
mode number k and falls like N^-4 with the element count N. With 4 elements the clamped modes
1-2 are within 0.2 % (measured 0.0 %, 0.12 %) and 1-4 within 2 % (measured 0.77 %, 1.45 %);
the pinned-free modes 1-2 within 0.6 % (0.06 %, 0.53 %) and mode 3 within 2 % (1.72 %).
"""
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_model.analytic import (CLAMPED_FREE_BETA_L, PINNED_FREE_BETA_L, beam_frequencies_hz,
                                     pinned_hub_inertia_beta_l)
from flexlink_model.modes import hub_clamped_modes, hub_free_modes

BASE = LinkParameters(gravity=0.0)
CLAMPED = beam_frequencies_hz(CLAMPED_FREE_BETA_L, BASE.length, BASE.flexural_stiffness,
                              BASE.mass_per_length)
PINNED_FREE = beam_frequencies_hz(PINNED_FREE_BETA_L, BASE.length, BASE.flexural_stiffness,
                                  BASE.mass_per_length)


def model(**changes):
    return FlexibleLinkModel(BASE.replace(**changes))


def rel_error(fe, exact):
    return (np.asarray(fe[:len(exact)]) - exact) / exact


def test_analytic_anchors_match_design_values():
    """The closed-form values themselves (docs/model.md): 3.88, 24.3, 68.1, 133.4 / 17.0, 55.1, 115.0."""
    assert np.allclose(CLAMPED, [3.879, 24.31, 68.07, 133.38], rtol=1e-3)
    assert np.allclose(PINNED_FREE, [17.01, 55.12, 115.01], rtol=1e-3)


def test_hub_clamped_four_elements():
    err = rel_error(hub_clamped_modes(model()).bending_hz, CLAMPED)
    assert np.all(np.abs(err[:2]) < 0.002), err
    assert np.all(np.abs(err[:4]) < 0.02), err
    # A consistent-mass FE model is a Rayleigh-Ritz model: it can only over-estimate.
    assert np.all(err > -1e-9), err


def test_hub_free_zero_inertia_four_elements():
    err = rel_error(hub_free_modes(model(hub_inertia=0.0)).bending_hz, PINNED_FREE)
    assert np.all(np.abs(err[:2]) < 0.006), err
    assert abs(err[2]) < 0.02, err
    assert np.all(err > -1e-9), err


@pytest.mark.parametrize("modes, exact, hub_inertia", [
    (hub_clamped_modes, CLAMPED, 0.005),
    (hub_free_modes, PINNED_FREE, 0.0),
])
def test_convergence_with_elements(modes, exact, hub_inertia):
    """Errors fall as 4 -> 8 -> 16 elements; for a cubic element by 2^4 = 16 per doubling in
    the asymptotic range. Measured ratios: 4 -> 8 elements 6.5-16 (clamped mode 4 at 4 elements
    is pre-asymptotic: 6.5), 8 -> 16 elements 14.8-16; asserted > 5 and > 12."""
    errors = np.array([rel_error(modes(model(n_elements=n, hub_inertia=hub_inertia)).bending_hz,
                                 exact) for n in (4, 8, 16)])
    assert np.all(errors > -1e-9)
    # Modes whose 4-element error is above rounding (mode 1 clamped is already ~1e-6).
    checked = errors[0] > 1e-5
    assert checked.sum() >= 2
    assert np.all(errors[1, checked] < errors[0, checked] / 5), errors
    # The analytic roots have 10 digits: ratios of errors below 1e-6 are not meaningful.
    c2 = errors[1] > 1e-6
    assert np.all(errors[2, c2] < errors[1, c2] / 12), errors
    assert np.all(np.abs(errors[2]) < 2e-4)


def test_hub_inertia_moves_free_modes_from_pinned_free_to_clamped():
    """A hub inertia J adds a constraint that tightens as J grows: each free-hub mode falls
    monotonically from its J = 0 (pinned-free) value towards the clamped value of the same
    index, and stays between the two (eigenvalue interlacing)."""
    clamped = hub_clamped_modes(model()).bending_hz[:4]
    inertias = [0.0, 1e-3, 5e-3, 0.02, 0.1, 1.0, 100.0]
    free = np.array([hub_free_modes(model(hub_inertia=j)).bending_hz[:4] for j in inertias])
    assert np.all(np.diff(free, axis=0) < 0), free
    assert np.all(free >= clamped * (1 - 1e-9)) and np.all(free <= free[0] * (1 + 1e-9))
    # At J = 100 kg m^2 (113 x the link's inertia) the hub is nearly clamped: within 1 %.
    assert np.allclose(free[-1], clamped, rtol=0.01)
    # The default 0.005 kg m^2 (0.56 % of the link inertia) already lowers mode 3 by 22 %:
    # the free modes are very sensitive to the unknown rotor inertia (docs/model.md).
    default = free[inertias.index(5e-3)]
    assert default[2] < 0.8 * free[0][2], default


def _hub_inertia_roots(hub_inertia, count):
    """beta_n L of the Euler-Bernoulli beam on a free hub of inertia J_h, written here from the
    four boundary conditions on w = a cos + b sin + c cosh + d sinh (beta x):
    w(0) = 0, EJ w''(0) + J_h omega^2 w'(0) = 0 (with omega^2 = EJ beta^4 / m), w''(L) = 0,
    w'''(L) = 0. Roots of the 4 x 4 determinant (the tip rows scaled by e^-bL so they stay
    O(1)), bracketed on a 0.005 grid and refined with brentq."""
    m, L = BASE.mass_per_length, BASE.length

    def det(bl):
        g = hub_inertia * bl**3 / (m * L**3)      # J_h omega^2 / (EJ beta), beta in units of 1/L
        c, s, ch, sh = np.cos(bl), np.sin(bl), np.cosh(bl), np.sinh(bl)
        e = np.exp(-bl)
        rows = np.array([
            [1.0, 0.0, 1.0, 0.0],                          # w(0)
            [-1.0, g, 1.0, g],                             # w''(0) + g w'(0), over beta^2
            [-c * e, -s * e, ch * e, sh * e],              # w''(L)
            [s * e, -c * e, sh * e, ch * e],               # w'''(L)
        ])
        return np.linalg.det(rows)

    grid = np.arange(0.5, 20.0, 0.005)
    vals = np.array([det(b) for b in grid])
    idx = np.flatnonzero(np.sign(vals[:-1]) * np.sign(vals[1:]) < 0)
    return np.array([scipy.optimize.brentq(det, grid[i], grid[i + 1], xtol=1e-14)
                     for i in idx[:count]])


def test_free_hub_modes_converge_to_the_analytic_beam_with_hub_inertia():
    """The hub-free FE frequencies with the default hub inertia (0.005 kg m^2) against the
    Euler-Bernoulli beam on that hub (solved above). Sixteen elements: the first three modes
    within 0.015 % (cubic elements, error ~ N^-4: 4 elements gave up to 1 %, 16 elements
    1/256 of that). Four elements over-estimate (Rayleigh-Ritz), within 1 % for modes 1-3.
    The zero- and infinite-inertia limits of the same equation are the pinned-free and
    clamped-free roots, a check of the equation itself."""
    exact = beam_frequencies_hz(_hub_inertia_roots(BASE.hub_inertia, 3), BASE.length,
                                BASE.flexural_stiffness, BASE.mass_per_length)
    np.testing.assert_allclose(_hub_inertia_roots(0.0, 3), PINNED_FREE_BETA_L, rtol=1e-8)
    np.testing.assert_allclose(_hub_inertia_roots(1e9, 3), CLAMPED_FREE_BETA_L[:3], rtol=1e-6)
    fine = hub_free_modes(model(n_elements=16)).bending_hz[:3]
    assert np.all(np.abs(fine - exact) / exact < 1.5e-4), (fine, exact)
    coarse = hub_free_modes(model()).bending_hz[:3]
    err = (coarse - exact) / exact
    assert np.all(err > -1e-9) and np.all(err < 0.01), err
    # The CLI's analytic column (flexlink_model.analytic) solves the same problem its own way.
    np.testing.assert_allclose(pinned_hub_inertia_beta_l(BASE.hub_inertia, BASE.length,
                                                         BASE.mass_per_length, 3),
                               _hub_inertia_roots(BASE.hub_inertia, 3), rtol=1e-9)


def test_axial_modes_are_separated():
    """Axial modes are classified apart (kHz); the first is near the analytic fixed-free rod
    value c / (4 L), c = sqrt(EA / m) (900.4 Hz). Linear consistent-mass elements over-estimate
    it by (k h)^2 / 24 = ((pi / 2) / N)^2 / 24 = 0.64 % for N = 4: asserted within 10 % of that."""
    m = model()
    axial = hub_clamped_modes(m).axial_hz
    rod = np.sqrt(BASE.axial_stiffness / BASE.mass_per_length) / (4 * BASE.length)
    assert len(axial) == BASE.n_elements
    predicted = (np.pi / 2 / BASE.n_elements) ** 2 / 24
    assert np.isclose((axial[0] - rod) / rod, predicted, rtol=0.1)
    # Straight link: the hub's rotation does not involve axial motion, axial modes are the same.
    assert np.allclose(hub_free_modes(m).axial_hz, axial)


def test_mode_shapes_are_mass_normalised():
    m = model()
    res = hub_clamped_modes(m)
    shapes = res.bending_shapes
    gram = shapes.T @ m.matrices.mass @ shapes
    assert np.allclose(gram, np.eye(shapes.shape[1]), atol=1e-9)


def _flexible_hz(lin):
    """Undamped natural frequencies [Hz] from a linearised A (rigid/pendulum mode included)."""
    ev = np.linalg.eigvals(lin.A)
    return np.sort(np.abs(ev))[::2] / (2 * np.pi)


@pytest.mark.parametrize("mounting", ["below", "above"])
def test_gravity_effect_on_linearised_frequencies(mounting):
    """With gravity, the linearisation at q = 0 adds the pendulum stiffness of the rigid mode
    (0.50 Hz) and couples it with the flexible modes through the transverse weight; there is no
    geometric (tension) stiffening in the model. Measured: the hub-free flexible modes move by
    -0.31 % (below) / +0.30 % (above), under the 0.6 % tolerance of the free-mode comparison;
    the hub-clamped elastic block has no gravity term at all (frequencies unchanged)."""
    undamped = dict(rayleigh_alpha=0.0, rayleigh_beta=0.0, mounting=mounting)
    without = _flexible_hz(model(**undamped).linearize(0.0))
    with_g = _flexible_hz(FlexibleLinkModel(BASE.replace(gravity=9.81, **undamped)).linearize(0.0))
    assert without[0] < 1e-3                       # free rigid-body mode
    pendulum = np.sqrt(BASE.mass_per_length * 9.81 * BASE.length**2 / 2
                       / (BASE.link_inertia + BASE.hub_inertia)) / (2 * np.pi)
    assert np.isclose(with_g[0], pendulum, rtol=0.01)   # 0.50 Hz, small coupling shift
    shift = (with_g[1:5] - without[1:5]) / without[1:5]
    assert np.all(np.abs(shift) < 0.004), shift
    assert np.all(np.sign(shift) == (-1 if mounting == "below" else 1)), shift
    # Hub clamped: delete q from the linearised model. Recovering the stiffness as
    # -M(u_e) A[v, x] loses ~cond(M) eps |K_axial| = 2e4 * 2e-16 * 1.2e8 = 0.5 N/m to rounding, so
    # compare the frequencies it gives (well conditioned), to 1e-6.
    clamped = hub_clamped_modes(model()).bending_hz[:4]
    for m in (model(**undamped), FlexibleLinkModel(BASE.replace(gravity=9.81, **undamped))):
        lin = m.linearize(0.0)
        n, nd = m.n_elastic, m.n_dof
        stiff = -(m.mass_matrix(lin.x_e[:n]) @ lin.A[nd:, :nd])[:n, :n]
        omega2 = scipy.linalg.eigh(0.5 * (stiff + stiff.T), m.matrices.mass, eigvals_only=True)
        hz = np.sqrt(omega2) / (2 * np.pi)
        bending = np.sort(hz)[:4]   # the first axial mode is at 906 Hz
        assert np.allclose(bending, clamped, rtol=1e-6)
    # And the undamped gravity-free linearisation reproduces hub_free_modes.
    assert np.allclose(without[1:5], hub_free_modes(model()).bending_hz[:4], rtol=1e-8)
