"""Known states of the link for the display tests, built independently of the code under test."""
from __future__ import annotations

import scipy.linalg


def first_mode_state(model, q: float, tip: float):
    """Gravity equilibrium at hub angle ``q`` [rad] plus the first mode of the clamped link
    (K v = w^2 M v, solved here with scipy), scaled so its tip transverse displacement is
    ``tip`` [m]."""
    m = model.matrices
    _, vectors = scipy.linalg.eigh(m.stiffness, m.mass)
    x = model.equilibrium(q).x.copy()
    x[:model.n_elastic] += vectors[:, 0] / vectors[-2, 0] * tip
    return x
