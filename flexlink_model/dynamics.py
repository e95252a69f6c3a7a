"""Nonlinear ERLS dynamics of the single flexible link under gravity (paper section II).

A material point at abscissa x sits, in the frame that rotates with the hub (the ERLS), at
s(x) = r0(x) + N(x) u, and in the fixed frame at p = R(q) s. With these kinematics the kinetic
energy of the link plus hub is

    T = 1/2 u'^T M u' + q' (b - G u)^T u' + 1/2 (I0 + Jh + 2 c^T u + u^T M u) q'^2

and the potential energy  V = 1/2 u^T K u - g^T R(q) (d0 + D u)  (see ``fem.LinkMatrices`` for
the symbols). Lagrange's equations give the paper's eq. (4)-(6) in the ERLS frame,

    [ M          b - G u ] [u'']   [ -K u - C u' + q'^2 (c + M u) + 2 q' G u' + D^T R^T g   ]
    [ (b - G u)^T   J(u) ] [q'' ] = [ tau - 2 q' (c + M u)^T u' + g^T R J (d0 + D u)          ]

with J(u) = I0 + Jh + 2 c^T u + u^T M u. For u = 0 the mass matrix is exactly the paper's
[M, MS; S^T M, S^T M S] (b = M S, the ERLS sensitivity); the terms in u are the rigid/elastic
inertia coupling that the paper's M_G (Coriolis) and M S' (centrifugal) terms stand for. We keep
them all, so the model is an exact Lagrangian system: without damping it conserves T + V, which
the tests check.

Damping is Rayleigh's, C = alpha M + beta K, acting on the elastic coordinates through a
dissipation function (always dissipative). The hub sees friction, viscous plus smoothed Coulomb
(``hub_friction``), on the right-hand side of its equation; a payload at the tip is part of the
assembled matrices (``fem``). The paper's eq. (5) also feeds S^T alpha M u' into the
hub equation; that term is not dissipative in general and is left out (docs/model.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .fem import LinkMatrices, assemble
from .parameters import LinkParameters

__all__ = ["FlexibleLinkModel", "Equilibrium", "gravity_vector"]

_J = np.array([[0.0, -1.0], [1.0, 0.0]])


def gravity_vector(params: LinkParameters) -> np.ndarray:
    """Gravity in the fixed frame whose x axis is the link's direction at q = 0."""
    if params.mounting == "below":
        return np.array([params.gravity, 0.0])
    if params.mounting == "above":
        return np.array([-params.gravity, 0.0])
    return np.zeros(2)


def _rotation(q: float) -> np.ndarray:
    c, s = math.cos(q), math.sin(q)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class Equilibrium:
    """Static equilibrium at hub angle q: state (at rest) and the torque that holds it."""

    q: float
    x: np.ndarray
    torque: float


class FlexibleLinkModel:
    """The nonlinear model of one flexible link on a torque-driven hub.

    Immutable: it holds the parameters and the assembled matrices; integrators and observers
    keep their own mutable state.

    State layout ``x = [u (n), q, u' (n), q']``, n = 3 * n_elements (26 entries for 4 elements).

    Parameters
    ----------
    params : LinkParameters
        Validated link parameters.
    """

    def __init__(self, params: LinkParameters | None = None):
        self.params = params if params is not None else LinkParameters()
        self.matrices: LinkMatrices = assemble(self.params)
        self.n_elastic = self.matrices.n
        self.n_dof = self.n_elastic + 1
        self.n_state = 2 * self.n_dof
        self.g = gravity_vector(self.params)
        mats = self.matrices
        self._hub_inertia0 = mats.rigid_inertia + self.params.hub_inertia
        self._friction = (self.params.hub_viscous_friction, self.params.hub_coulomb_friction,
                          self.params.hub_coulomb_velocity)
        # Stacked constant matrices so one product gives every u-dependent vector an evaluation
        # needs (numpy call overhead, not flops, dominates at this size).
        self._stack = np.vstack([mats.stiffness, mats.damping, mats.gyro, mats.mass,
                                 mats.first_moment, mats.axial_moment[None, :]])
        for name, arr in vars(mats).items():
            if isinstance(arr, np.ndarray):
                arr.setflags(write=False)

    # -- layout helpers ----------------------------------------------------------------------
    @property
    def q_index(self) -> int:
        """Index of q in the state vector (12 for 4 elements)."""
        return self.n_elastic

    def state_names(self) -> list[str]:
        n = self.n_elastic
        return ([f"u{i + 1}" for i in range(n)] + ["q"] + [f"du{i + 1}" for i in range(n)] + ["dq"])

    def _check_state(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_state,):
            raise ValueError(f"state must have shape ({self.n_state},) = [u (n={self.n_elastic}), q, "
                             f"du, dq], got {x.shape}")
        return x

    def split(self, x):
        """(u, q, du, dq) views of a state vector."""
        n = self.n_elastic
        return x[:n], x[n], x[n + 1:2 * n + 1], x[2 * n + 1]

    # -- dynamics ----------------------------------------------------------------------------
    def mass_matrix(self, u: np.ndarray) -> np.ndarray:
        """Generalised mass matrix of (u, q), shape (n+1, n+1), at elastic displacement u."""
        m = self.matrices
        coupling = m.rotation_moment - m.gyro @ u
        out = np.empty((self.n_dof, self.n_dof))
        out[:-1, :-1] = m.mass
        out[:-1, -1] = coupling
        out[-1, :-1] = coupling
        out[-1, -1] = self._hub_inertia0 + 2.0 * m.axial_moment @ u + u @ m.mass @ u
        return out

    def generalized_forces(self, x: np.ndarray, torque: float) -> np.ndarray:
        """Right-hand side h(x, tau) of M(u) [u''; q''] = h, shape (n+1,)."""
        n = self.n_elastic
        u, q, du, dq = self.split(x)
        m = self.matrices
        prod = self._stack @ np.column_stack([u, du])
        ku, cdu = prod[:n, 0], prod[n:2 * n, 1]
        gdu = prod[2 * n:3 * n, 1]
        mu, mdu = prod[3 * n:4 * n, 0], prod[3 * n:4 * n, 1]
        du_first = prod[4 * n:4 * n + 2, 0]
        cu, cdu_scalar = prod[4 * n + 2, 0], prod[4 * n + 2, 1]
        g_local = _rotation(q).T @ self.g          # gravity seen in the ERLS frame
        centrifugal = m.axial_moment + mu
        h = np.empty(self.n_dof)
        h[:n] = -ku - cdu + dq * dq * centrifugal + 2.0 * dq * gdu + m.first_moment.T @ g_local
        # g^T R J s = (R^T g)^T J s = g_local^T J s
        js = _J @ (m.rigid_first_moment + du_first)
        h[n] = (torque - 2.0 * dq * (cdu_scalar + mdu @ u) + g_local @ js
                - self.hub_friction(dq))
        return h

    def hub_friction(self, dq: float) -> float:
        """Friction torque [N m] opposing the hub at speed ``dq`` [rad/s]:
        c_v dq + F_c tanh(dq / v_s) (exactly 0.0 when both coefficients are 0)."""
        viscous, coulomb, v_s = self._friction
        return viscous * dq + coulomb * math.tanh(dq / v_s)

    def applied_torque(self, command: float) -> float:
        """Torque the drive applies at the hub for ``command`` [N m] (its calibration)."""
        return self.params.applied_torque(command)

    def accelerations(self, x, torque: float) -> np.ndarray:
        """[u'', q''] at state x under hub torque ``torque`` [N m], shape (n+1,)."""
        x = self._check_state(x)
        u = x[:self.n_elastic]
        return np.linalg.solve(self.mass_matrix(u), self.generalized_forces(x, float(torque)))

    def state_derivative(self, x, torque: float) -> np.ndarray:
        """dx/dt for x = [u, q, u', q'] (the form scipy's integrators take)."""
        x = self._check_state(x)
        return np.concatenate([x[self.n_dof:], self.accelerations(x, torque)])

    # -- energy and outputs ------------------------------------------------------------------
    def energy(self, x) -> tuple[float, float]:
        """(kinetic, potential) energy [J]; potential = elastic + gravity (zero at u = 0 with the
        link's centre of mass at the hub height)."""
        x = self._check_state(x)
        u, q, du, dq = self.split(x)
        v = x[self.n_dof:]
        kinetic = 0.5 * v @ self.mass_matrix(u) @ v
        m = self.matrices
        gravity = -self.g @ _rotation(q) @ (m.rigid_first_moment + m.first_moment @ u)
        return float(kinetic), float(0.5 * u @ m.stiffness @ u + gravity)

    def outputs(self, x) -> np.ndarray:
        """y = [u_mid, q]: cross-section rotation at mid-span [rad] and hub angle [rad]."""
        x = self._check_state(x)
        return np.array([self.matrices.mid_rotation_row @ x[:self.n_elastic], x[self.n_elastic]])

    def strain(self, x) -> float:
        """Surface strain at the gauge (dimensionless), from the elastic displacements."""
        x = self._check_state(x)
        return float(self.matrices.strain_row @ x[:self.n_elastic])

    # -- statics -------------------------------------------------------------------------------
    def equilibrium(self, q: float) -> Equilibrium:
        """Static equilibrium at hub angle ``q`` [rad] under gravity.

        At rest the elastic equations reduce to K u = D^T R(q)^T g, which is linear, so the
        equilibrium is exact (no iteration); the hub torque balances the gravity moment.
        """
        if not math.isfinite(q):
            raise ValueError(f"equilibrium angle must be finite, got {q}")
        m = self.matrices
        g_local = _rotation(q).T @ self.g
        u = np.linalg.solve(m.stiffness, m.first_moment.T @ g_local)
        torque = -float(g_local @ (_J @ (m.rigid_first_moment + m.first_moment @ u)))
        x = np.zeros(self.n_state)
        x[:self.n_elastic] = u
        x[self.n_elastic] = q
        return Equilibrium(q=float(q), x=x, torque=torque)

    def linearize(self, q_e: float = 0.0):
        """Continuous-time linear model around the equilibrium at ``q_e`` (paper eq. 19-25)."""
        from .linearization import linearize
        return linearize(self, q_e)
