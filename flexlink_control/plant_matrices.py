"""Shape-checked access to a discrete linear model (the `DiscreteLinearModel` of flexlink_model).

The controllers and observers accept any object with the fields of ``docs/interfaces.md``
(``A, B, C, x_e, z_e, y_e``, optionally ``C_strain, strain_e, Ts``), so they can be tested on small
hand-made systems too. This module turns such an object into float arrays once and says exactly
which field has the wrong shape.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["PlantMatrices", "plant_matrices", "linear_equilibrium"]


@dataclass(frozen=True)
class PlantMatrices:
    """Deviation-coordinate model dx(k+1) = A dx(k) + B dz(k), y = y_e + C dx.

    Attributes
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n,)  (single input: the hub torque)
    C : ndarray, shape (2, n)  outputs [u_mid, q]
    x_e : ndarray, shape (n,)
    z_e : float
    y_e : ndarray, shape (2,)
    C_strain : ndarray, shape (n,) or None
    strain_e : float
    Ts : float or None
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    x_e: np.ndarray
    z_e: float
    y_e: np.ndarray
    C_strain: np.ndarray | None
    strain_e: float
    Ts: float | None

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def q_row(self) -> np.ndarray:
        """Row of C that gives the hub angle (second output), shape (n,)."""
        return self.C[1]


def _array(model: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
    if not hasattr(model, name):
        raise ValueError(f"linear model: missing field {name!r} (see docs/interfaces.md)")
    value = np.asarray(getattr(model, name), dtype=float)
    if value.size == int(np.prod(shape)) and value.shape != shape:
        value = value.reshape(shape)
    if value.shape != shape:
        raise ValueError(f"linear model: {name} must have shape {shape}, got {value.shape}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"linear model: {name} contains NaN or Inf")
    return value


def plant_matrices(model: Any) -> PlantMatrices:
    """Validate a discrete linear model and return its matrices as `PlantMatrices`.

    Raises
    ------
    ValueError
        When a field is missing, has the wrong shape, or is not finite.
    """
    if isinstance(model, PlantMatrices):
        return model
    A = np.asarray(getattr(model, "A", None), dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
        raise ValueError(f"linear model: A must be square (n, n), got shape {A.shape}")
    n = A.shape[0]
    A = _array(model, "A", (n, n))
    B = _array(model, "B", (n,))
    C = _array(model, "C", (2, n))
    x_e = _array(model, "x_e", (n,))
    z_e = float(_array(model, "z_e", (1,))[0])
    y_e = _array(model, "y_e", (2,))
    c_strain = getattr(model, "C_strain", None)
    C_strain = None if c_strain is None else _array(model, "C_strain", (n,))
    strain_e = float(np.asarray(getattr(model, "strain_e", 0.0), dtype=float).reshape(-1)[0])
    Ts = getattr(model, "Ts", None)
    Ts = None if Ts is None else float(Ts)
    return PlantMatrices(A, B, C, x_e, z_e, y_e, C_strain, strain_e, Ts)


def linear_equilibrium(plant: PlantMatrices, q_ref: float) -> tuple[np.ndarray, float]:
    """Absolute equilibrium (x_ref, z_ref) of the *linear* model at hub angle ``q_ref``."""
    n = plant.n
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = plant.A - np.eye(n)
    M[:n, n] = plant.B
    M[n, :n] = plant.q_row
    rhs = np.zeros(n + 1)
    rhs[n] = q_ref - plant.y_e[1]
    sol = np.linalg.lstsq(M, rhs, rcond=None)[0]
    return plant.x_e + sol[:n], plant.z_e + float(sol[n])
