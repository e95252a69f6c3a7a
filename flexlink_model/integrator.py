"""Fixed-step integrator for the nonlinear link model: generalised-alpha (Chung & Hulbert 1993).

Why this scheme: with 4 elements the axial and highest bending modes of the mesh are at 1-7.5 kHz
(omega * dt up to 47 at dt = 1 ms), so any explicit scheme (RK4 included) is unstable at the
control period, and the trapezoidal rule, although A-stable, keeps the stiff, over-damped mesh
modes ringing at the Nyquist rate. Generalised-alpha is the structural-dynamics standard for this:
implicit, second-order accurate, unconditionally stable, with a user-set spectral radius
``rho_inf`` at infinite frequency that damps the mesh modes while leaving the low modes (the
physical 4-120 Hz ones, omega * dt <= 0.75) almost untouched.

Each step solves the equations of motion at the end of the step with a few Newton iterations that
reuse one iteration matrix, factorised once from the model at rest (modified Newton). Only the
mass matrix's small dependence on u (the rigid/elastic coupling, about 1 % at the largest
deflections) and the gravity/velocity terms are missing from it, so each iteration contracts the
error by about 100. The iteration count still matters for the energy of an undamped link: with two
iterations and rho_inf > 0.8 the unconverged remainder can feed energy into the mesh modes (19 %
over 20 s at rho_inf = 0.9, divergence at 1.0; tests in test_model_energy.py), with three the
scheme is dissipative for every rho_inf tried, so three is the default (0.4 us more per step).
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from flexlink_common.compiled_calls import compiled_for

from . import _kernels

__all__ = ["FixedStepIntegrator"]

#: hold's strain row when it reads none (the kernel then skips the reading).
_NO_ROW = np.zeros(0)


class FixedStepIntegrator:
    """Generalised-alpha stepping of ``FlexibleLinkModel`` at a fixed time step.

    Parameters
    ----------
    model : FlexibleLinkModel
        The nonlinear model (immutable).
    dt : float
        Time step [s]; the torque is held constant over a step (zero-order hold).
    rho_inf : float, optional
        Spectral radius at infinite frequency, 0 <= rho_inf <= 1. 1 is the trapezoidal rule (no
        numerical damping); 0 annihilates the highest frequencies in one step. The default 0.8
        damps the kHz mesh modes and changes the amplitude of a 100 Hz mode by < 0.1 % per second.
    newton_iterations : int, optional
        Modified-Newton iterations per step (>= 1).

    Notes
    -----
    The integrator is stateful (it carries the acceleration history the scheme needs); call
    :meth:`reset` after changing the state from outside. :meth:`step` takes and returns the model
    state ``[u, q, u', q']``.
    """

    def __init__(self, model, dt: float, *, rho_inf: float = 0.8, newton_iterations: int = 3):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if not (0.0 <= rho_inf <= 1.0):
            raise ValueError(f"rho_inf must be in [0, 1], got {rho_inf!r}")
        if int(newton_iterations) != newton_iterations or newton_iterations < 1:
            raise ValueError(f"newton_iterations must be an integer >= 1, got {newton_iterations!r}")
        self.model = model
        # Read once: hold runs every period of the simulated rig (the model is immutable).
        self._state_shape, self._n_elastic = (model.n_state,), model.n_elastic
        self.dt = float(dt)
        self.newton_iterations = int(newton_iterations)
        self.alpha_m = (2.0 * rho_inf - 1.0) / (rho_inf + 1.0)
        self.alpha_f = rho_inf / (rho_inf + 1.0)
        self.gamma = 0.5 + self.alpha_f - self.alpha_m
        self.beta = 0.25 * (self.gamma + 0.5) ** 2
        h = self.dt
        scale = (1.0 - self.alpha_f) / (1.0 - self.alpha_m)
        # d(position)/d(acceleration) and d(velocity)/d(acceleration) at the end of the step.
        self._dpos = h * h * self.beta * scale
        self._dvel = h * self.gamma * scale
        nd, n = model.n_dof, model.n_elastic
        mats = model.matrices
        stiffness = np.zeros((nd, nd))
        stiffness[:n, :n] = mats.stiffness
        damping = np.zeros((nd, nd))
        damping[:n, :n] = mats.damping
        # The hub friction is not in this matrix: the kernel adds its current slope to it at
        # every iteration (a rank-one update), since that slope varies by F_c / v_s.
        iteration_matrix = (model.mass_matrix(np.zeros(n)) + self._dvel * damping
                            + self._dpos * stiffness)
        # A dense inverse: one 13x13 matrix-vector product per iteration is the cheapest solve
        # at this size, and the matrix is symmetric positive definite, well conditioned.
        self._iteration_inverse = scipy.linalg.inv(iteration_matrix)
        self._packed = _kernels.pack(model, h * h * self.beta, h * self.gamma, scale, h, self.beta,
                                     self.gamma, self.alpha_m, self.alpha_f)
        self._mass_inverse = np.ascontiguousarray(scipy.linalg.inv(mats.mass))
        self._torque = 0.0     # torque held over the previous step
        self._acc = None       # true acceleration at the current time
        self._acc_like = None  # the scheme's acceleration-like variable a_n
        # hold() writes the next period's (acc, acc_like) into this pair and swaps it with the
        # current one only once the period succeeded (a diverged period leaves the history as
        # it was), so a period allocates only its new state.
        nd = model.n_dof
        self._spare = (np.empty(nd), np.empty(nd))
        self._work = np.empty((_kernels.STEP_WORK_ROWS, nd))
        # hold's kernel called without numba's per-call type resolution (~0.4 us a period):
        # valid while hold is given the state it returned last (its own array) and the strain
        # row it was resolved with; every other argument is the integrator's own.
        self._compiled_hold = None
        self._compiled_state = self._compiled_row = None

    def reset(self, x: np.ndarray | None = None, torque: float = 0.0) -> None:
        """Forget the acceleration history; it restarts from the accelerations at ``x``."""
        if x is None:
            self._acc = self._acc_like = None
            return
        acc = self.model.accelerations(x, torque)
        self._acc = acc
        self._acc_like = acc.copy()
        self._torque = float(torque)

    @property
    def accelerations(self) -> np.ndarray | None:
        """True accelerations [u'', q''] at the current state (None before the first step);
        the integrator's own array, which a later :meth:`hold` overwrites: copy it to keep it."""
        return self._acc

    def restart(self, accelerations: np.ndarray) -> None:
        """Restart the history from ``accelerations`` of a state changed from outside, under
        the torque held over the last step: :meth:`reset` when the caller knows them (a
        filter's correction moves them to first order), without computing them."""
        accelerations = np.array(accelerations, dtype=float)
        if accelerations.shape != (self.model.n_dof,):
            raise ValueError(f"accelerations must have shape ({self.model.n_dof},), "
                             f"got {accelerations.shape}")
        self._acc = accelerations
        self._acc_like = accelerations.copy()

    def step(self, x: np.ndarray, torque: float) -> np.ndarray:
        """Advance the state ``x`` by one step ``dt`` under the constant hub torque ``torque``.

        Returns a new state array; raises ``FloatingPointError`` if the step produced a
        non-finite state (a diverging simulation must stop, not propagate NaN).
        """
        model = self.model
        nd = model.n_dof
        if x.shape != (model.n_state,):
            raise ValueError(f"state must have shape ({model.n_state},), got {x.shape}")
        torque = float(torque)
        if not math.isfinite(x.sum() + torque):
            # checked here too: before the first step, reset() would fail on it with a
            # misleading "singular matrix"
            raise FloatingPointError("the simulation diverged: step was given a non-finite "
                                     "state or torque")
        if self._acc is None:
            self.reset(x, torque)
        state, acc, a_next = _kernels.generalized_alpha_step(
            x, self._acc, self._acc_like, torque, torque - self._torque, self.newton_iterations,
            self._iteration_inverse, self._mass_inverse, *self._packed)
        if not math.isfinite(state.sum()):
            raise FloatingPointError("the simulation diverged: the integrator produced a "
                                     "non-finite state")
        self._acc, self._acc_like, self._torque = acc, a_next, torque
        return state

    def hold(self, x: np.ndarray, torque: float, substeps: int,
             strain_row: np.ndarray | None = None) -> tuple:
        """Advance ``x`` by ``substeps`` steps under one held ``torque`` (one compiled call).

        The same steps, bit for bit, as ``substeps`` calls of :meth:`step`; the simulated rig
        takes one control period this way.

        Parameters
        ----------
        strain_row : ndarray, shape (n_elastic,), optional
            Also read the new state's hub angle and gauge strain ``strain_row @ u`` in the same
            compiled call (the simulated rig's sample; contiguous float64).

        Returns
        -------
        state : ndarray, shape (n_state,)
            A new array.
        largest_displacement : float
            The largest elastic displacement magnitude of ``state`` [m] (the rig's divergence
            check, computed in the same pass).
        angle, strain : float
            Only with ``strain_row``: the hub angle [rad] and ``strain_row @ u`` of ``state``.

        Raises ``FloatingPointError`` if the state or torque given, or a step, is not finite
        (the kernel's own finiteness test covers both: a non-finite start gives a non-finite
        first step).
        """
        if x.shape != self._state_shape:
            raise ValueError(f"state must have shape ({self.model.n_state},), got {x.shape}")
        torque = float(torque)
        if self._acc is None:
            if not math.isfinite(x.sum() + torque):
                raise FloatingPointError("the simulation diverged: hold was given a non-finite "
                                         "state or torque")
            self.reset(x, torque)
        matrices, vectors, constants = self._packed
        state = np.empty(self._state_shape)
        acc, a_next = self._spare
        row = _NO_ROW if strain_row is None else strain_row
        if row is not _NO_ROW and row.shape != (self._n_elastic,):
            raise ValueError(f"strain_row must have shape ({self._n_elastic},), "
                             f"got {row.shape}")
        compiled = self._compiled_hold
        same_row = row is self._compiled_row
        kernel = (compiled if compiled is not None and same_row and x is self._compiled_state
                  else _kernels.hold_torque_read)
        substeps = int(substeps)
        largest, angle, strain = kernel(
            x, self._acc, self._acc_like, self._torque, torque, substeps,
            self.newton_iterations, self._iteration_inverse, self._mass_inverse, matrices,
            vectors, constants, self._n_elastic, state, acc, a_next, self._work, row)
        if not math.isfinite(largest):
            raise FloatingPointError("the simulation diverged: the integrator produced a "
                                     "non-finite state")
        if compiled is None or not same_row:
            # Resolved once per row, for the next call's x, `state` (np.empty, like every
            # array after it), not for this call's x, which may be any float array.
            self._compiled_hold = compiled_for(_kernels.hold_torque_read, (
                state, self._acc, self._acc_like, self._torque, torque, substeps,
                self.newton_iterations, self._iteration_inverse, self._mass_inverse, matrices,
                vectors, constants, self._n_elastic, state, acc, a_next, self._work, row))
            self._compiled_row = row
        self._compiled_state = state
        self._spare = self._acc, self._acc_like
        self._acc, self._acc_like, self._torque = acc, a_next, torque
        if strain_row is None:
            return state, largest
        return state, largest, angle, strain

    def run(self, x: np.ndarray, torques: np.ndarray, substeps: int,
            strain_row: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hold each of ``torques`` for ``substeps`` steps from state ``x``.

        Returns
        -------
        q, strain : (len(torques),) arrays
            Hub angle and ``strain_row @ u`` at the start of each period.
        x : (n_state,) array
            The final state.

        Raises ``FloatingPointError`` if the simulation diverged. Same steps as :meth:`step`.
        """
        torques = np.ascontiguousarray(torques, dtype=float)
        if torques.ndim != 1 or not np.all(np.isfinite(torques)):
            raise ValueError("torques must be a 1-D array of finite values [N m]")
        if x.shape != (self.model.n_state,):
            raise ValueError(f"state must have shape ({self.model.n_state},), got {x.shape}")
        if self._acc is None:
            self.reset(x, float(torques[0]) if len(torques) else 0.0)
        q, strain, x_end = _kernels.run_held_torques(
            np.ascontiguousarray(x, dtype=float), self._acc, self._acc_like, self._torque, torques,
            int(substeps), self.newton_iterations, self._iteration_inverse, self._mass_inverse,
            *self._packed, np.ascontiguousarray(strain_row, dtype=float))
        if not math.isfinite(x_end.sum()):
            raise FloatingPointError("the simulation diverged: the integrator produced a "
                                     "non-finite state")
        # The acceleration history is not handed back by the kernel: the next call restarts it.
        self._acc = None
        return q, strain, x_end
