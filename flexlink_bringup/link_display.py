"""What the visualiser draws for one state: points along the deflected link and their colours.

ROS-free (numpy only): ``visualizer_node`` turns the result into a ``visualization_msgs/Marker``.
The points are in the URDF's ``base`` frame (z up, hub at the origin,
:mod:`flexlink_bringup.robot_description`), so a viewer needs no transform to place them.
"""
from __future__ import annotations

import math

import numpy as np

from flexlink_model.deflection import LinkShape, plane_axes
from flexlink_model.parameters import LinkParameters

__all__ = ["LinkDisplay"]

# Colour ramp for strain: blue (compression side) - grey (zero) - red.
_NEGATIVE = np.array([0.1, 0.3, 1.0])
_ZERO = np.array([0.8, 0.8, 0.8])
_POSITIVE = np.array([1.0, 0.15, 0.1])


class LinkDisplay:
    """Points and colours of the deflected link for states ``x = [u, q, du, dq]``.

    Parameters
    ----------
    params : LinkParameters
    points_per_element : int
        >= 2; see :class:`flexlink_model.deflection.LinkShape`.
    magnification : float
        Factor on the elastic displacements u (1 = true scale), > 0. The rigid motion (q) is
        never scaled.
    strain_full_scale : float
        Strain magnitude drawn at full colour, > 0; 0 draws the link in one colour.
    """

    def __init__(self, params: LinkParameters, points_per_element: int = 8,
                 magnification: float = 1.0, strain_full_scale: float = 0.0):
        if not (math.isfinite(magnification) and magnification > 0.0):
            raise ValueError(f"magnification must be > 0, got {magnification}")
        if not (math.isfinite(strain_full_scale) and strain_full_scale >= 0.0):
            raise ValueError(f"strain_full_scale must be >= 0 (0: one colour), got {strain_full_scale}")
        self.params = params
        self.shape = LinkShape(params, points_per_element)
        self.magnification = float(magnification)
        self.strain_full_scale = float(strain_full_scale)
        self.n_elastic = 3 * params.n_elements
        self.n_state = 2 * (self.n_elastic + 1)
        self._axes = plane_axes(params.mounting)[:, :2]   # plane (x, y) -> base, hub at origin

    def _split(self, x) -> tuple[np.ndarray, float]:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_state,):
            raise ValueError(f"state must have shape ({self.n_state},) = [u ({self.n_elastic}), q, "
                             f"du, dq], got {x.shape}")
        return x[:self.n_elastic], float(x[self.n_elastic])

    def points(self, x) -> np.ndarray:
        """Points along the link in the ``base`` frame, shape (3, P) [m]."""
        u, q = self._split(x)
        return self._axes @ self.shape.points(self.magnification * u, q)

    def colors(self, x, rgb_plain=(0.2, 0.8, 0.2)) -> np.ndarray:
        """RGB per point, shape (P, 3): by surface strain, or ``rgb_plain`` everywhere."""
        u, _ = self._split(x)
        if self.strain_full_scale == 0.0:
            return np.tile(np.asarray(rgb_plain, dtype=float), (self.shape.n_points, 1))
        level = np.clip(self.shape.strain(u) / self.strain_full_scale, -1.0, 1.0)[:, None]
        return np.where(level >= 0, _ZERO + level * (_POSITIVE - _ZERO),
                        _ZERO - level * (_NEGATIVE - _ZERO))
