"""Assembly of the link's finite-element matrices with the hub node clamped to the ERLS.

The link is a straight chain of ``n_elements`` equal elements from the hub (node 0) to the tip
(node N). The hub node's three DOFs are forced to zero: the ERLS is the rigid link attached to the
motor shaft, so q is the hub angle the encoder measures (paper section II: "forcing to zero as many
elastic displacements as ... the ERLS position is defined univocally"). What is left are the
n = 3 N elastic coordinates u1..un, node j holding u(3j-2), u(3j-1), u(3j) = axial, transverse,
rotation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .beam_element import (element_integrals, shape_derivatives, shape_functions,
                           shape_second_derivatives)
from .parameters import LinkParameters

__all__ = ["LinkMatrices", "assemble", "displacement_field"]


@dataclass(frozen=True)
class LinkMatrices:
    """Assembled matrices on the free (non-hub) DOFs. Shapes use n = 3 * n_elements.

    Attributes
    ----------
    mass, stiffness, gyro : (n, n)
        Consistent mass M, stiffness K, skew Coriolis matrix G (see ``ElementIntegrals``).
    damping : (n, n)
        Rayleigh damping alpha M + beta K.
    axial_moment, rotation_moment : (n,)
        c and b: the centrifugal load vector and the rigid/elastic inertia coupling.
    first_moment : (2, n)
        D: the first mass moment of the elastic displacement (gravity load).
    rigid_first_moment : (2,)
        d0 = int m r0 dx = [m l^2 / 2, 0].
    rigid_inertia : float
        I0 = int m x^2 dx = m l^3 / 3 (without the hub).
    mid_rotation_row : (n,)
        Row mapping u to the cross-section rotation at mid-span (the paper's output u6).
    strain_row : (n,)
        Row mapping u to the surface strain at the gauge (axial strain minus b/2 times
        curvature; at a node the two elements' curvatures are averaged).
    node_positions : (N + 1,)
        Abscissae of the nodes [m].
    """

    mass: np.ndarray
    stiffness: np.ndarray
    gyro: np.ndarray
    damping: np.ndarray
    axial_moment: np.ndarray
    rotation_moment: np.ndarray
    first_moment: np.ndarray
    rigid_first_moment: np.ndarray
    rigid_inertia: float
    mid_rotation_row: np.ndarray
    strain_row: np.ndarray
    node_positions: np.ndarray

    @property
    def n(self) -> int:
        return self.mass.shape[0]

    def axial_dofs(self) -> np.ndarray:
        return np.arange(0, self.n, 3)


def _element_dofs(e: int) -> np.ndarray:
    """Global DOF indices (hub node included, 3 (N+1) in all) of element e."""
    return np.arange(3 * e, 3 * e + 6)


def _field_row(params: LinkParameters, x: float, row_of_element) -> np.ndarray:
    """Row over all DOFs (hub included) of a field evaluated at abscissa x.

    ``row_of_element(xi, le)`` gives the 6-entry row on one element. Where x is a node shared by
    two elements, the two one-sided values are averaged (curvature is discontinuous there).
    """
    n_el, le = params.n_elements, params.element_length
    full = np.zeros(3 * (n_el + 1))
    s = x / le
    k = int(round(s))
    if abs(s - k) < 1e-9 and 0 < k < n_el:
        for e, xi in ((k - 1, 1.0), (k, 0.0)):
            full[_element_dofs(e)] += 0.5 * row_of_element(xi, le)
        return full
    e = min(max(int(np.floor(s)), 0), n_el - 1)
    full[_element_dofs(e)] += row_of_element(s - e, le)
    return full


def assemble(params: LinkParameters) -> LinkMatrices:
    """Assemble the link matrices for ``params.n_elements`` elements, hub node clamped."""
    n_el, le = params.n_elements, params.element_length
    n_all = 3 * (n_el + 1)
    mass = np.zeros((n_all, n_all))
    stiffness = np.zeros((n_all, n_all))
    gyro = np.zeros((n_all, n_all))
    c = np.zeros(n_all)
    b = np.zeros(n_all)
    d = np.zeros((2, n_all))
    for e in range(n_el):
        ints = element_integrals(e * le, le, params.mass_per_length, params.axial_stiffness,
                                 params.flexural_stiffness)
        idx = _element_dofs(e)
        mass[np.ix_(idx, idx)] += ints.mass
        stiffness[np.ix_(idx, idx)] += ints.stiffness
        gyro[np.ix_(idx, idx)] += ints.gyro
        c[idx] += ints.axial_moment
        b[idx] += ints.rotation_moment
        d[:, idx] += ints.first_moment

    if params.tip_mass > 0.0 or params.tip_inertia > 0.0:
        _add_tip_payload(params, mass, gyro, c, b, d)
    mid = _field_row(params, 0.5 * params.length, lambda xi, l: shape_derivatives(xi, l)[1])

    def strain_of_element(xi, l):
        # Surface strain on the gauge side: axial strain minus (b/2) * curvature.
        return shape_derivatives(xi, l)[0] - 0.5 * params.thickness * shape_second_derivatives(xi, l)

    strain = _field_row(params, params.sensor_position, strain_of_element)

    free = slice(3, n_all)
    m_free = mass[free, free]
    k_free = stiffness[free, free]
    m_len = params.mass_per_length
    return LinkMatrices(
        mass=m_free,
        stiffness=k_free,
        gyro=gyro[free, free],
        damping=params.rayleigh_alpha * m_free + params.rayleigh_beta * k_free,
        axial_moment=c[free],
        rotation_moment=b[free],
        first_moment=d[:, free],
        rigid_first_moment=np.array([m_len * params.length**2 / 2.0 + params.tip_mass * params.length,
                                     0.0]),
        rigid_inertia=(m_len * params.length**3 / 3.0 + params.tip_mass * params.length**2
                       + params.tip_inertia),
        mid_rotation_row=mid[free],
        strain_row=strain[free],
        node_positions=np.linspace(0.0, params.length, n_el + 1),
    )


def _add_tip_payload(params: LinkParameters, mass, gyro, c, b, d) -> None:
    """Add the payload at the tip node to the assembled (hub-included) arrays, in place.

    The point mass ``tip_mass`` moves with the tip node, s = r0(l) + N(l) u, so its terms are
    the element integrands of ``element_integrals`` evaluated once at x = l with weight
    tip_mass instead of integrated with m dx: exact, not an approximation. Its gravity load
    enters through D, its rigid moment and inertia through d0 and I0 (in :func:`assemble`).

    The payload's own inertia ``tip_inertia`` turns with the tip cross-section, at q + theta_tip
    (theta_tip the tip rotation DOF), so its kinetic energy 1/2 J_t (q' + theta')^2 adds J_t to
    M[theta, theta], to the coupling b[theta] and to I0. Through the ERLS structure of the hub
    inertia, J(u) = I0 + 2 c^T u + u^T M u, it also adds J_t theta^2 to the hub inertia, a
    term the exact kinetic energy lacks: relative size theta^2 (< 1e-3 for any tip rotation
    below 1.8 deg). The model stays an exact Lagrangian system of that kinetic energy.
    """
    n_el, length = params.n_elements, params.length
    idx = _element_dofs(n_el - 1)
    shape = shape_functions(1.0, params.element_length)
    r0 = np.array([length, 0.0])
    m_t = params.tip_mass
    mass[np.ix_(idx, idx)] += m_t * shape.T @ shape
    gyro[np.ix_(idx, idx)] += m_t * shape.T @ _J.T @ shape
    c[idx] += m_t * shape.T @ r0
    b[idx] += m_t * shape.T @ (_J @ r0)
    d[:, idx] += m_t * shape
    rotation = 3 * n_el + 2     # the tip node's rotation DOF, hub DOFs included
    mass[rotation, rotation] += params.tip_inertia
    b[rotation] += params.tip_inertia


_J = np.array([[0.0, -1.0], [1.0, 0.0]])


def displacement_field(params: LinkParameters, u: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Axial and transverse displacement [m] at abscissae ``x``, shape (2, len(x)).

    Used for plots and for the static-deflection check; ``u`` has shape (3 * n_elements,).
    """
    n_el, le = params.n_elements, params.element_length
    u = np.asarray(u, dtype=float)
    if u.shape != (3 * n_el,):
        raise ValueError(f"u must have shape ({3 * n_el},), got {u.shape}")
    full = np.concatenate([np.zeros(3), u])
    out = np.zeros((2, len(x)))
    for i, xi_abs in enumerate(np.asarray(x, dtype=float)):
        e = min(max(int(np.floor(xi_abs / le)), 0), n_el - 1)
        out[:, i] = shape_functions(xi_abs / le - e, le) @ full[_element_dofs(e)]
    return out
