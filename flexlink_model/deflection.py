"""Where the deflected link is: points along it from a state, with the model's own shape functions.

A material point at abscissa x sits, in the ERLS frame, at s(x) = r0(x) + N(x) u (see
``dynamics``), and in the plane of motion at p = R(q) s(x). This module evaluates p along the
link, element by element, with the FEM shape functions of ``beam_element`` (axial linear,
transverse cubic Hermite), so the curve drawn between the nodes is the model's own, not a spline
through the nodes. It also gives the surface strain along the link (for colouring) and the map
from the plane of motion to a 3-D frame with z up (for URDF, TF and markers).

Plane coordinates: the x axis is the link's direction at q = 0, y is x turned by +90 deg
(``dynamics.gravity_vector``); q is positive from x to y. numpy only.
"""
from __future__ import annotations

import math

import numpy as np

from .beam_element import shape_functions, shape_second_derivatives
from .parameters import MOUNTINGS, LinkParameters

__all__ = ["LinkShape", "link_points", "link_strain", "tip_position", "plane_axes",
           "to_base_frame"]


class LinkShape:
    """Precomputed interpolation rows for points along the link (immutable after construction).

    Parameters
    ----------
    params : LinkParameters
        The link (length, element count, thickness).
    points_per_element : int
        Points evaluated inside each element, ends included; >= 2. The curve has
        ``n_elements * (points_per_element - 1) + 1`` points, the nodes among them.
    """

    def __init__(self, params: LinkParameters, points_per_element: int = 8):
        if int(points_per_element) != points_per_element or points_per_element < 2:
            raise ValueError(f"points_per_element must be an integer >= 2, got {points_per_element!r}")
        self.params = params
        n_el, le = params.n_elements, params.element_length
        ppe = int(points_per_element)
        xis = np.linspace(0.0, 1.0, ppe)
        n_all = 3 * (n_el + 1)
        rows_a, rows_w, rows_k, abscissae, elements = [], [], [], [], []
        for e in range(n_el):
            for j, xi in enumerate(xis):
                if e > 0 and j == 0:
                    continue        # the node is already the last point of the previous element
                n = shape_functions(xi, le)
                ra, rw, rk = np.zeros(n_all), np.zeros(n_all), np.zeros(n_all)
                ra[3 * e:3 * e + 6] = n[0]
                rw[3 * e:3 * e + 6] = n[1]
                rk[3 * e:3 * e + 6] = shape_second_derivatives(xi, le)
                rows_a.append(ra[3:])     # the hub node's DOFs are clamped to the ERLS
                rows_w.append(rw[3:])
                rows_k.append(rk[3:])
                abscissae.append((e + xi) * le)
                elements.append(e)
        self.abscissae = np.array(abscissae)              # (P,) [m]
        self._axial = np.array(rows_a)                     # (P, n)
        self._transverse = np.array(rows_w)                # (P, n)
        self._curvature = np.array(rows_k)                 # (P, n)
        self._element = np.array(elements)                 # (P,) element each point is on
        for arr in (self.abscissae, self._axial, self._transverse, self._curvature):
            arr.setflags(write=False)

    @property
    def n_points(self) -> int:
        return self.abscissae.shape[0]

    def _check_u(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        n = 3 * self.params.n_elements
        if u.shape != (n,):
            raise ValueError(f"u must have shape ({n},) (3 DOF per non-hub node), got {u.shape}")
        return u

    def points(self, u, q: float) -> np.ndarray:
        """Positions in the plane of motion, shape (2, P) [m].

        Parameters
        ----------
        u : (3 * n_elements,) array
            Elastic nodal displacements (axial, transverse, rotation per node).
        q : float
            Hub angle [rad].
        """
        u = self._check_u(u)
        if not math.isfinite(q):
            raise ValueError(f"hub angle must be finite, got {q}")
        local = np.vstack([self.abscissae + self._axial @ u, self._transverse @ u])
        c, s = math.cos(q), math.sin(q)
        return np.array([[c, -s], [s, c]]) @ local

    def strain(self, u) -> np.ndarray:
        """Surface strain (axial strain minus b/2 times curvature) at each point, shape (P,).

        The axial part is constant on an element; at a node the curvature of the element on
        the hub side is used (it is discontinuous there; a display does not mind).
        """
        u = self._check_u(u)
        le = self.params.element_length
        full = np.concatenate([np.zeros(3), u])
        element = self._element
        axial = (full[3 * element + 3] - full[3 * element]) / le
        return axial - 0.5 * self.params.thickness * (self._curvature @ u)


def link_points(params: LinkParameters, u, q: float, points_per_element: int = 8) -> np.ndarray:
    """Positions along the deflected link in the plane of motion, shape (2, P) [m]."""
    return LinkShape(params, points_per_element).points(u, q)


def link_strain(params: LinkParameters, u, points_per_element: int = 8) -> np.ndarray:
    """Surface strain along the link, shape (P,) (see :meth:`LinkShape.strain`)."""
    return LinkShape(params, points_per_element).strain(u)


def tip_position(params: LinkParameters, u, q: float) -> np.ndarray:
    """Tip position in the plane of motion, shape (2,) [m]: the last point of the curve."""
    return LinkShape(params, 2).points(u, q)[:, -1]


def plane_axes(mounting: str) -> np.ndarray:
    """Columns: the plane's x, y axes and the hub axis (x cross y), in a base frame with z up.

    The plane of motion is the base's x-z plane (vertical) for ``below`` and ``above``: at
    q = 0 the link points down (-z) or up (+z), and y = x turned by +90 deg; the hub axis is then
    -y of the base. For ``horizontal`` the plane of motion is the base's x-y plane. Shape (3, 3),
    a rotation matrix.
    """
    if mounting not in MOUNTINGS:
        raise ValueError(f"mounting must be one of {MOUNTINGS}, got {mounting!r}")
    if mounting == "below":
        x, y = (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)
    elif mounting == "above":
        x, y = (0.0, 0.0, 1.0), (-1.0, 0.0, 0.0)
    else:
        x, y = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)
    x, y = np.array(x), np.array(y)
    return np.column_stack([x, y, np.cross(x, y)])


def to_base_frame(points: np.ndarray, mounting: str, hub_height: float = 0.0) -> np.ndarray:
    """Plane points (2, P) -> base-frame points (3, P); the hub sits at (0, 0, ``hub_height``)."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[0] != 2:
        raise ValueError(f"points must have shape (2, P), got {points.shape}")
    out = plane_axes(mounting)[:, :2] @ points
    out[2] += hub_height
    return out
