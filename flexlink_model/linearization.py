"""Linearisation around a static equilibrium (paper section V, eq. 19-25) and ZOH discretisation.

At an equilibrium the velocities are zero and h(x_e, z_e) = 0, so the derivative of the
accelerations M(u)^-1 h reduces to M(u_e)^-1 dh/dx: the quadratic velocity terms (centrifugal,
Coriolis) and the derivative of the mass matrix drop out. What is left is the paper's A_lin, B_lin:
the elastic stiffness K, the damping C, the gravity coupling dh/dq (their B_14, B_24) and the
hub torque input, and the viscous hub friction. Left out: the Coulomb friction and the drive's
calibration (gain and offset), which a controller's model does not know.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

__all__ = ["LinearModel", "DiscreteLinearModel", "linearize"]

_J = np.array([[0.0, -1.0], [1.0, 0.0]])


@dataclass(frozen=True)
class LinearModel:
    """x' = A dx + B dz, y = y_e + C dx + D dz around (x_e, z_e); continuous time.

    Attributes
    ----------
    A : (n_x, n_x)   B : (n_x, 1)   C : (2, n_x)   D : (2, 1)
    C_strain : (1, n_x)
        Extra output row: surface strain at the gauge.
    x_e : (n_x,)   z_e : float   y_e : (2,)   strain_e : float
        The operating point (state, torque, outputs [u_mid, q], strain).
    q_e : float
        Hub angle of the operating point [rad].
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    C_strain: np.ndarray
    x_e: np.ndarray
    z_e: float
    y_e: np.ndarray
    strain_e: float
    q_e: float
    state_names: tuple = field(default=())

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def discretize(self, Ts: float) -> "DiscreteLinearModel":
        """Zero-order-hold discretisation at sample time ``Ts`` [s] (exact for piecewise
        constant torque), through the exponential of the augmented matrix [[A, B], [0, 0]]."""
        if not (isinstance(Ts, (int, float)) and math.isfinite(Ts) and Ts > 0):
            raise ValueError(f"sample time Ts must be a positive number of seconds, got {Ts!r}")
        n = self.n_states
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n] = self.A
        aug[:n, n:] = self.B
        phi = scipy.linalg.expm(aug * Ts)
        return DiscreteLinearModel(
            A=phi[:n, :n], B=phi[:n, n:], C=self.C, D=self.D, C_strain=self.C_strain,
            x_e=self.x_e, z_e=self.z_e, y_e=self.y_e, strain_e=self.strain_e, q_e=self.q_e,
            state_names=self.state_names, Ts=float(Ts))


@dataclass(frozen=True)
class DiscreteLinearModel(LinearModel):
    """dx(k+1) = A dx(k) + B dz(k), y(k) = y_e + C dx(k); ``Ts`` the sample time [s]."""

    Ts: float = 0.0


def linearize(model, q_e: float = 0.0) -> LinearModel:
    """Linear model of ``model`` (a ``FlexibleLinkModel``) around its equilibrium at ``q_e``.

    Returns a :class:`LinearModel` with states x = [u, q, u', q'] (deviations from the
    equilibrium), input the hub torque deviation and outputs y = [u_mid, q].
    """
    eq = model.equilibrium(q_e)
    mats = model.matrices
    n, nd = model.n_elastic, model.n_dof
    u_e = eq.x[:n]
    c, s = math.cos(q_e), math.sin(q_e)
    rot = np.array([[c, -s], [s, c]])
    g_local = rot.T @ model.g
    # dh/d(position): elastic stiffness and the gravity terms (paper's B_14, B_24).
    h_pos = np.zeros((nd, nd))
    h_pos[:n, :n] = -mats.stiffness
    # d/dq of D^T R(q)^T g = D^T (R J)^T g = D^T J^T g_local
    h_pos[:n, n] = mats.first_moment.T @ (_J.T @ g_local)
    # d/du of g^T R J (d0 + D u) and d/dq of it (= g^T R J J (d0 + D u) = -g_local^T (d0 + D u))
    h_pos[n, :n] = g_local @ _J @ mats.first_moment
    h_pos[n, n] = -g_local @ (mats.rigid_first_moment + mats.first_moment @ u_e)
    h_vel = np.zeros((nd, nd))
    h_vel[:n, :n] = -mats.damping
    # Viscous hub friction is linear and kept; the Coulomb friction is not (its slope at rest,
    # F_c / v_s, is an artefact of the smoothing, and away from rest it is a constant torque).
    if model.params.hub_viscous_friction:
        h_vel[n, n] = -model.params.hub_viscous_friction
    m_e = model.mass_matrix(u_e)
    m_inv = np.linalg.inv(m_e)
    A = np.zeros((2 * nd, 2 * nd))
    A[:nd, nd:] = np.eye(nd)
    A[nd:, :nd] = m_inv @ h_pos
    A[nd:, nd:] = m_inv @ h_vel
    B = np.zeros((2 * nd, 1))
    B[nd:, 0] = m_inv[:, n]
    C = np.zeros((2, 2 * nd))
    C[0, :n] = mats.mid_rotation_row
    C[1, n] = 1.0
    C_strain = np.zeros((1, 2 * nd))
    C_strain[0, :n] = mats.strain_row
    return LinearModel(A=A, B=B, C=C, D=np.zeros((2, 1)), C_strain=C_strain, x_e=eq.x.copy(),
                       z_e=eq.torque, y_e=C @ eq.x, strain_e=float(C_strain[0] @ eq.x), q_e=float(q_e),
                       state_names=tuple(model.state_names()))
