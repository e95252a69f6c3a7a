"""Closed-form Euler-Bernoulli results used as anchors for the finite-element model."""
from __future__ import annotations

import math

import numpy as np

__all__ = ["CLAMPED_FREE_BETA_L", "PINNED_FREE_BETA_L", "beam_frequencies_hz", "pinned_hub_inertia_beta_l",
           "cantilever_self_weight_tip_deflection"]

#: Roots beta_n L of cos(bL) cosh(bL) = -1 (clamped-free beam).
CLAMPED_FREE_BETA_L = (1.875104069, 4.694091133, 7.854757438, 10.99554073)
#: Roots of tan(bL) = tanh(bL) (pinned-free beam, flexible modes).
PINNED_FREE_BETA_L = (3.926602312, 7.068582745, 10.21017612)


def beam_frequencies_hz(beta_l, length: float, flexural_stiffness: float,
                        mass_per_length: float) -> np.ndarray:
    """f_n = (beta_n L)^2 / (2 pi L^2) sqrt(EJ / m) [Hz]."""
    bl = np.asarray(beta_l, dtype=float)
    return bl**2 / (2.0 * math.pi * length**2) * math.sqrt(flexural_stiffness / mass_per_length)


def cantilever_self_weight_tip_deflection(length: float, flexural_stiffness: float,
                                          mass_per_length: float, gravity: float) -> float:
    """Tip deflection w L^4 / (8 EJ) of a horizontal cantilever under its own weight w = m g [m]."""
    return mass_per_length * gravity * length**4 / (8.0 * flexural_stiffness)


def _hub_inertia_determinant(bl: float, inertia_ratio: float) -> float:
    """Characteristic determinant of the pinned beam with hub inertia, in (A, B, D) of
    w = A (cos - cosh) + B sin + D sinh (w(0) = 0 already used), scaled by 1 / cosh(bL)."""
    c, s = math.cos(bl), math.sin(bl)
    ch, sh = math.cosh(bl), math.sinh(bl)
    gamma = inertia_ratio * bl**3
    m = np.array([[2.0, -gamma, -gamma],
                  [-(c + ch) / ch, -s / ch, sh / ch],
                  [(s - sh) / ch, -c / ch, 1.0]])
    return float(np.linalg.det(m))


def pinned_hub_inertia_beta_l(hub_inertia: float, length: float, mass_per_length: float,
                              count: int = 4) -> np.ndarray:
    """Roots beta_n L of a beam pinned at a hub of inertia ``hub_inertia``, free at the tip.

    Boundary conditions: w(0) = 0, EJ w''(0) = -J_h omega^2 w'(0) (the hub's inertia torque),
    w''(L) = w'''(L) = 0, with omega^2 = EJ beta^4 / m. J_h = 0 gives the pinned-free roots,
    J_h -> infinity the clamped-free ones; the rigid-body root beta = 0 is left out.

    Parameters
    ----------
    hub_inertia : float
        J_h [kg m^2], >= 0.
    length, mass_per_length : float
        L [m] and m [kg/m], > 0.
    count : int
        Number of flexible roots, >= 1.

    Returns
    -------
    ndarray, shape (count,)
    """
    if not (hub_inertia >= 0 and math.isfinite(hub_inertia)):
        raise ValueError(f"hub_inertia: expected a finite number >= 0, got {hub_inertia}")
    if not (length > 0 and mass_per_length > 0):
        raise ValueError("length and mass_per_length: must be > 0")
    if int(count) < 1:
        raise ValueError(f"count: expected >= 1, got {count}")
    from scipy.optimize import brentq
    ratio = hub_inertia / (mass_per_length * length**3)
    roots: list[float] = []
    # Consecutive roots are about pi apart; a 0.01 grid cannot step over one.
    grid = np.arange(0.5, 4.0 * (count + 2), 0.01)
    values = [_hub_inertia_determinant(b, ratio) for b in grid]
    for a, b, fa, fb in zip(grid, grid[1:], values, values[1:]):
        if fa == 0.0 or fa * fb < 0:
            roots.append(brentq(_hub_inertia_determinant, a, b, args=(ratio,), xtol=1e-13))
            if len(roots) == count:
                break
    return np.array(roots)
