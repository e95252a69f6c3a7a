"""The planar beam element: axial bar + Euler-Bernoulli bending, 2 nodes, 3 DOF per node.

Element DOFs, in the element's (and, for a straight single link, the link's) local frame:
``[a1, w1, th1, a2, w2, th2]`` = axial displacement, transverse displacement and rotation at the
two nodes. Axial displacement is interpolated linearly, transverse displacement with the cubic
Hermite polynomials, so a rigid rotation of the element (w = x, th = 1) is represented exactly.

All element integrals are computed by Gauss-Legendre quadrature from the shape functions; five
points integrate the degree-6 mass integrand exactly, so the classic closed-form consistent mass
and stiffness matrices are reproduced to rounding (a test checks this).
"""
from __future__ import annotations

import numpy as np

__all__ = ["shape_functions", "shape_derivatives", "shape_second_derivatives",
           "ElementIntegrals", "element_integrals", "GAUSS_POINTS"]

_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(5)
#: Quadrature abscissae on [0, 1] and their weights.
GAUSS_POINTS = (0.5 * (_GAUSS_X + 1.0), 0.5 * _GAUSS_W)


def shape_functions(xi: float, le: float) -> np.ndarray:
    """N(xi), shape (2, 6): row 0 axial displacement, row 1 transverse displacement.

    Parameters
    ----------
    xi : float
        Normalised abscissa along the element, 0 <= xi <= 1.
    le : float
        Element length [m].
    """
    n = np.zeros((2, 6))
    n[0, 0], n[0, 3] = 1.0 - xi, xi
    n[1, 1] = 1.0 - 3.0 * xi**2 + 2.0 * xi**3
    n[1, 2] = le * (xi - 2.0 * xi**2 + xi**3)
    n[1, 4] = 3.0 * xi**2 - 2.0 * xi**3
    n[1, 5] = le * (-xi**2 + xi**3)
    return n


def shape_derivatives(xi: float, le: float) -> np.ndarray:
    """dN/dx, shape (2, 6): axial strain row and cross-section rotation (w') row."""
    d = np.zeros((2, 6))
    d[0, 0], d[0, 3] = -1.0 / le, 1.0 / le
    d[1, 1] = (-6.0 * xi + 6.0 * xi**2) / le
    d[1, 2] = 1.0 - 4.0 * xi + 3.0 * xi**2
    d[1, 4] = (6.0 * xi - 6.0 * xi**2) / le
    d[1, 5] = -2.0 * xi + 3.0 * xi**2
    return d


def shape_second_derivatives(xi: float, le: float) -> np.ndarray:
    """d2N/dx2 for the transverse displacement, shape (6,): the curvature row w''."""
    d = np.zeros(6)
    d[1] = (-6.0 + 12.0 * xi) / le**2
    d[2] = (-4.0 + 6.0 * xi) / le
    d[4] = (6.0 - 12.0 * xi) / le**2
    d[5] = (-2.0 + 6.0 * xi) / le
    return d


class ElementIntegrals:
    """Integrals over one element that the ERLS equations need (see ``docs/model.md``).

    With N(x) the (2, 6) shape matrix, r0(x) = [x, 0] the undeformed position of a point in the
    link frame, J the 90-degree rotation [[0, -1], [1, 0]] and m the mass per length:

    - ``mass``      M  = int m N^T N dx                      (6, 6) consistent mass
    - ``stiffness`` K  = int EA N_a'^T N_a' + EJ N_w''^T N_w'' dx   (6, 6)
    - ``gyro``      G  = int m N^T J^T N dx                  (6, 6) skew: Coriolis coupling
    - ``axial_moment``   c = int m N^T r0 dx                 (6,)   centrifugal load
    - ``rotation_moment`` b = int m N^T J r0 dx              (6,)   rigid-elastic inertia coupling
    - ``first_moment``   D = int m N dx                      (2, 6) gravity load
    """

    __slots__ = ("mass", "stiffness", "gyro", "axial_moment", "rotation_moment", "first_moment")

    def __init__(self, mass, stiffness, gyro, axial_moment, rotation_moment, first_moment):
        self.mass = mass
        self.stiffness = stiffness
        self.gyro = gyro
        self.axial_moment = axial_moment
        self.rotation_moment = rotation_moment
        self.first_moment = first_moment


_J = np.array([[0.0, -1.0], [1.0, 0.0]])


def element_integrals(x0: float, le: float, mass_per_length: float, axial_stiffness: float,
                      flexural_stiffness: float) -> ElementIntegrals:
    """Integrals of one element that starts at abscissa ``x0`` [m] from the hub.

    Parameters
    ----------
    x0 : float
        Abscissa of the element's first node [m].
    le : float
        Element length [m], > 0.
    mass_per_length, axial_stiffness, flexural_stiffness : float
        m [kg/m], EA [N], EJ [N m^2].
    """
    if le <= 0.0:
        raise ValueError(f"element length must be > 0, got {le}")
    mass = np.zeros((6, 6))
    stiffness = np.zeros((6, 6))
    gyro = np.zeros((6, 6))
    c = np.zeros(6)
    b = np.zeros(6)
    d = np.zeros((2, 6))
    points, weights = GAUSS_POINTS
    for xi, w in zip(points, weights):
        dx = w * le
        n = shape_functions(xi, le)
        r0 = np.array([x0 + xi * le, 0.0])
        mass += mass_per_length * dx * n.T @ n
        gyro += mass_per_length * dx * n.T @ _J.T @ n
        c += mass_per_length * dx * n.T @ r0
        b += mass_per_length * dx * n.T @ (_J @ r0)
        d += mass_per_length * dx * n
        na = shape_derivatives(xi, le)[0]
        nw = shape_second_derivatives(xi, le)
        stiffness += dx * (axial_stiffness * np.outer(na, na) + flexural_stiffness * np.outer(nw, nw))
    return ElementIntegrals(mass, stiffness, gyro, c, b, d)
