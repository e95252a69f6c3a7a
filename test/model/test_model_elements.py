"""The planar beam element and the assembly: quadrature vs closed form, rigid-body modes, skew G.

Five-point Gauss-Legendre integrates polynomials up to degree 9 exactly; the element integrands
are at most degree 6 (cubic x cubic, or cubic x cubic x linear for the moments), so the
quadrature must reproduce the textbook matrices to rounding: relative tolerance 1e-12 (the
entries are sums of ~10 products of O(1) numbers, rounding is ~1e-15).
"""
import numpy as np
import pytest

from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_model.beam_element import element_integrals
from flexlink_model.fem import assemble

M_LEN, EA, EJ = 0.788, 230e9 * 1e-4, 191.67
ROUNDING = 1e-12

# Element DOFs [a1, w1, th1, a2, w2, th2].
AX = [0, 3]
BEND = [1, 2, 4, 5]


def closed_form_mass(le):
    bend = M_LEN * le / 420.0 * np.array([
        [156, 22 * le, 54, -13 * le],
        [22 * le, 4 * le**2, 13 * le, -3 * le**2],
        [54, 13 * le, 156, -22 * le],
        [-13 * le, -3 * le**2, -22 * le, 4 * le**2]])
    axial = M_LEN * le / 6.0 * np.array([[2, 1], [1, 2]])
    return _place(axial, bend)


def closed_form_stiffness(le):
    bend = EJ / le**3 * np.array([
        [12, 6 * le, -12, 6 * le],
        [6 * le, 4 * le**2, -6 * le, 2 * le**2],
        [-12, -6 * le, 12, -6 * le],
        [6 * le, 2 * le**2, -6 * le, 4 * le**2]])
    axial = EA / le * np.array([[1, -1], [-1, 1]])
    return _place(axial, bend)


def _place(axial, bend):
    out = np.zeros((6, 6))
    out[np.ix_(AX, AX)] = axial
    out[np.ix_(BEND, BEND)] = bend
    return out


def _close(a, b, scale=None):
    scale = np.max(np.abs(b)) if scale is None else scale
    return np.max(np.abs(a - b)) <= ROUNDING * scale


@pytest.mark.parametrize("x0, le", [(0.0, 0.375), (0.75, 0.375), (0.3, 1.5), (1.2, 0.05)])
def test_quadrature_reproduces_closed_form_matrices(x0, le):
    ints = element_integrals(x0, le, M_LEN, EA, EJ)
    assert _close(ints.mass, closed_form_mass(le))
    # Axial (1e8) and bending (1e3..1e5) entries differ by orders of magnitude: compare each
    # block against its own scale so the bending block is really checked.
    k_ref = closed_form_stiffness(le)
    for block in (AX, BEND):
        sub = np.ix_(block, block)
        assert _close(ints.stiffness[sub], k_ref[sub])
    assert np.all(ints.stiffness[np.ix_(AX, BEND)] == 0.0)


@pytest.mark.parametrize("x0, le", [(0.0, 0.375), (1.125, 0.375)])
def test_rigid_motions_are_zero_energy_and_moments_are_mass_products(x0, le):
    ints = element_integrals(x0, le, M_LEN, EA, EJ)
    rotation = np.array([0.0, x0, 1.0, 0.0, x0 + le, 1.0])      # w = x, th = 1 (small angle)
    translation_w = np.array([0.0, 1.0, 0.0, 0.0, 1.0, 0.0])
    translation_a = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    stretch = np.array([x0, 0.0, 0.0, x0 + le, 0.0, 0.0])        # a = x: not rigid
    k_scale = np.max(np.abs(ints.stiffness))
    for mode in (rotation, translation_w, translation_a):
        # K v relative to |K| |v|: exact zero up to rounding of the 1e8 axial entries.
        assert np.max(np.abs(ints.stiffness @ mode)) <= ROUNDING * k_scale * np.max(np.abs(mode))
    assert stretch @ ints.stiffness @ stretch > 0.0
    # Because the shape functions interpolate x exactly, the moment vectors are mass products:
    # b = int m N^T J r0 = M (rotation), c = int m N^T r0 = M (stretch), D (translation) = m le.
    assert _close(ints.rotation_moment, ints.mass @ rotation)
    assert _close(ints.axial_moment, ints.mass @ stretch)
    assert np.allclose(ints.first_moment @ translation_a, [M_LEN * le, 0.0], rtol=ROUNDING)
    assert np.allclose(ints.first_moment @ translation_w, [0.0, M_LEN * le], rtol=ROUNDING)


def test_gyro_is_skew_and_couples_axial_with_transverse():
    ints = element_integrals(0.375, 0.375, M_LEN, EA, EJ)
    g = ints.gyro
    assert np.max(np.abs(g + g.T)) <= ROUNDING * np.max(np.abs(g))
    assert np.max(np.abs(g)) > 0.01 * M_LEN * 0.375   # not trivially zero
    # G = int m N^T J^T N: J swaps axial and transverse, so G has no axial-axial block.
    assert np.all(g[np.ix_(AX, AX)] == 0.0)


def test_element_length_must_be_positive():
    with pytest.raises(ValueError, match="element length must be > 0"):
        element_integrals(0.0, 0.0, M_LEN, EA, EJ)


@pytest.mark.parametrize("n_el", [1, 4, 9])
def test_assembly_totals(n_el):
    """The assembled (hub-clamped) matrices are symmetric, positive definite, and carry the
    link's total mass and inertia; the state layout is [u (3N), q, du (3N), dq]."""
    p = LinkParameters(n_elements=n_el)
    mats = assemble(p)
    n = 3 * n_el
    assert mats.mass.shape == mats.stiffness.shape == (n, n)
    for a in (mats.mass, mats.stiffness):
        assert np.allclose(a, a.T, rtol=0, atol=ROUNDING * np.max(np.abs(a)))
        assert np.all(np.linalg.eigvalsh(a) > 0)   # the clamped hub removes the rigid modes
    # A field the clamped hub allows and the cubic elements represent exactly: w = x^2
    # (w = 0 and w' = 0 at the hub). Its integrals are known in closed form.
    x_nodes = mats.node_positions[1:]
    quad = np.zeros(n)
    quad[1::3], quad[2::3] = x_nodes**2, 2 * x_nodes
    length = p.length
    assert np.isclose(mats.first_moment[1] @ quad, M_LEN * length**3 / 3, rtol=ROUNDING)
    assert np.isclose(mats.first_moment[0] @ quad, 0.0, atol=ROUNDING)
    assert np.isclose(quad @ mats.mass @ quad, M_LEN * length**5 / 5, rtol=ROUNDING)
    assert np.isclose(mats.rotation_moment @ quad, M_LEN * length**4 / 4, rtol=ROUNDING)
    # Elastic energy of w = x^2 (curvature 2): EJ * 4 * l.
    assert np.isclose(quad @ mats.stiffness @ quad, EJ * 4 * length, rtol=1e-10)
    assert np.isclose(mats.rigid_inertia, M_LEN * length**3 / 3)
    assert np.allclose(mats.rigid_first_moment, [M_LEN * length**2 / 2, 0.0])
    model = FlexibleLinkModel(p)
    assert model.n_state == 2 * n + 2 and model.q_index == n
    assert model.state_names()[n] == "q" and model.state_names()[-1] == "dq"


def test_mid_span_rotation_is_u6_for_four_elements():
    """The paper's output u6 is the rotation of node 2 (x = 0.75 m): index 5 of u."""
    mats = assemble(LinkParameters())
    expected = np.zeros(12)
    expected[5] = 1.0
    assert np.allclose(mats.mid_rotation_row, expected)


def test_strain_row_of_a_pure_bending_field():
    """A constant curvature kappa (w = kappa x^2 / 2 is cubic, so it is represented exactly)
    gives surface strain -kappa b / 2 at the gauge, for a gauge on a node and between nodes."""
    kappa = 1e-3
    for n_el, pos in ((4, 0.75), (5, 0.75), (3, 0.2)):
        p = LinkParameters(n_elements=n_el, sensor_position=pos)
        mats = assemble(p)
        x = mats.node_positions[1:]
        u = np.zeros(3 * n_el)
        u[1::3], u[2::3] = kappa * x**2 / 2, kappa * x
        assert np.isclose(mats.strain_row @ u, -kappa * p.thickness / 2, rtol=1e-10)
