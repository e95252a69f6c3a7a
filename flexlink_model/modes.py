"""Modal analysis of the link: natural frequencies and mode shapes, hub clamped and hub free.

Gravity is left out of both problems unless asked for: in the linearised model it adds the
pendulum stiffness of the rigid mode (hub free) and nothing to the elastic stiffness (the model
has no geometric stiffening, see docs/model.md), so the flexible frequencies do not depend on it.

- Hub clamped: q held fixed, eigenproblem K phi = w^2 M phi on the elastic DOFs.
- Hub free: the hub turns freely with its inertia (torque-driven, zero torque): eigenproblem of
  [[K, 0], [0, 0]] and the full mass matrix [[M, b], [b^T, I0 + Jh]] at u = 0; the zero-frequency
  rigid-body mode is removed.
Modes are classified as bending or axial by where their kinetic energy sits (for a straight link
the two families decouple exactly).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

__all__ = ["ModalResult", "hub_clamped_modes", "hub_free_modes"]


@dataclass(frozen=True)
class ModalResult:
    """Frequencies [Hz] (ascending) and mass-normalised shapes (columns) of one family."""

    bending_hz: np.ndarray
    bending_shapes: np.ndarray
    axial_hz: np.ndarray
    axial_shapes: np.ndarray


def _classify(model, omega2, shapes, n_rows):
    axial = model.matrices.axial_dofs()
    mass = model.mass_matrix(np.zeros(model.n_elastic))[:n_rows, :n_rows]
    f = np.sqrt(np.clip(omega2, 0.0, None)) / (2.0 * np.pi)
    bend, ax = [], []
    for k in range(len(f)):
        phi = shapes[:, k]
        total = phi @ mass @ phi
        axial_share = phi[axial] @ mass[np.ix_(axial, axial)] @ phi[axial] / total
        (ax if axial_share > 0.5 else bend).append(k)
    return ModalResult(f[bend], shapes[:, bend], f[ax], shapes[:, ax])


def hub_clamped_modes(model) -> ModalResult:
    """Flexible modes with the hub angle held fixed (cantilever)."""
    m = model.matrices
    omega2, shapes = scipy.linalg.eigh(m.stiffness, m.mass)
    return _classify(model, omega2, shapes, model.n_elastic)


def hub_free_modes(model) -> ModalResult:
    """Flexible modes with the hub free to turn on its inertia; the rigid-body mode is left out."""
    n = model.n_elastic
    stiffness = np.zeros((n + 1, n + 1))
    stiffness[:n, :n] = model.matrices.stiffness
    omega2, shapes = scipy.linalg.eigh(stiffness, model.mass_matrix(np.zeros(n)))
    # The rigid-body mode has omega^2 = 0 up to rounding; drop the one closest to zero.
    rigid = int(np.argmin(np.abs(omega2)))
    keep = np.array([k for k in range(n + 1) if k != rigid])
    return _classify(model, omega2[keep], shapes[:, keep], n + 1)
