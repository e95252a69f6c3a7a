"""Closed-form Euler-Bernoulli results used as anchors for the finite-element model."""
from __future__ import annotations

import math

import numpy as np

__all__ = ["CLAMPED_FREE_BETA_L", "PINNED_FREE_BETA_L", "beam_frequencies_hz",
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
