"""Incremental-form model predictive control of the flexible link (paper section IV, eq. 8-16).

The plant model is the discretised linearisation in deviation coordinates,
dx(k+1) = A dx(k) + B dz(k), y = y_e + C dx, rewritten in the incremental form of eq. (8) with the
augmented state xi(k) = [x(k) - x(k-1); y(k)]:

    xi(k+1) = [[A, 0], [C A, I]] xi(k) + [[B], [C B]] dz(k),   y(k) = [0 I] xi(k).

Because only increments enter, a constant offset (gravity-model error, a torque bias) does not
bias the prediction: at rest the predicted y stays at the measured y(k) and the cost pulls it to
the reference, which gives zero steady-state error without an explicit integrator.

The decision variables are the Hc torque increments dZ plus one slack per output for the soft
output bounds. The prediction matrices Gamma and Phi (eq. 14) and the condensed QP (Hessian,
constraint matrix, the gradient's linear maps) are built once in the constructor; every step only
writes the gradient vector and the bounds into preallocated arrays. If the unconstrained optimum
meets every bound it is the solution (``qp_status`` ``unconstrained_optimum``, no solver call);
otherwise the QP back-end chosen by ``MPCSettings.qp_backend`` (`flexlink_control.qp_backends`:
DAQP or OSQP), set up once, solves it warm-started from the last step. With DAQP on its C API
(`flexlink_control.daqp_capi`) the whole step's arithmetic and the solve are one compiled call
(`flexlink_control.mpc_step_kernels.daqp_step`).

Every solution that is applied is certified first (`flexlink_control.qp_certificate`): primal
feasibility, stationarity and complementarity to ``qp_certificate_tol``. A solution that fails the
certificate is still applied (the failure policy is unchanged), but it is counted:
``diagnostics["certified"]`` per step and ``uncertified_total`` over the run.

Failure policy (also in ``docs/control.md``): when the back-end does not return a solution (any
status other than optimal: for OSQP also solved-inaccurate, iteration or time budget hit,
infeasible, numerical trouble, a solver exception) or the input is not finite, the controller

1. applies the next move of the last successful plan while one is left (status ``previous_plan``),
2. then holds the last torque (status ``hold``),
3. and once ``fallback_after_failures`` consecutive steps have failed, applies the unconstrained
   closed-form MPC move (a fixed, stabilising linear law; status ``fallback``), or holds if even that
   is not finite.

The torque is always clipped to the torque-rate bounds and then to the torque bounds (the actuator
limit wins when both cannot hold, e.g. after a reset outside the limits). `step` never raises on
numerical trouble.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from flexlink_common.compiled_calls import compiled_for

from .control_result import ControlResult
from .model_reduction import modal_truncation
from .mpc_settings import MPCSettings
from .plant_matrices import PlantMatrices, linear_equilibrium, plant_matrices
from . import daqp_capi
from .daqp_capi import RESULT_EXITFLAG, RESULT_ITER, RESULT_WORDS
from .qp_backends import QP_INFINITY, make_backend
from .mpc_step_kernels import (NOT_FINITE, UNCONSTRAINED_OPTIMUM, augmented_state,
                               LAYOUT, certify_and_count, daqp_step, fill_and_check)
from .torque_resync import ResyncsAppliedTorque

__all__ = ["IncrementalMPC", "linear_output_reference"]

# A dual variable above this magnitude counts its constraint as active (diagnostics only).
_ACTIVE_DUAL_TOL = 1e-7


def linear_output_reference(plant: PlantMatrices, q_ref: float) -> np.ndarray:
    """Steady output [u_mid, q] of the *linear* model holding the hub at ``q_ref``.

    Solves ``(A - I) dx + B dz = 0, q_e + c_q dx = q_ref`` for the equilibrium shift, so the
    vibration reference includes the static gravity bending at the new angle.

    Parameters
    ----------
    plant : PlantMatrices
    q_ref : float
        Hub angle set-point [rad].

    Returns
    -------
    ndarray, shape (2,)
    """
    x_ref, _ = linear_equilibrium(plant, q_ref)
    return plant.y_e + plant.C @ (x_ref - plant.x_e)


class IncrementalMPC(ResyncsAppliedTorque):
    """Constrained incremental MPC solved as a dense QP (back-end per ``settings.qp_backend``).

    Parameters
    ----------
    dlin : DiscreteLinearModel
        Discretised linear model (fields ``A (n,n), B (n,1), C (2,n), x_e, z_e, y_e``), see
        ``docs/interfaces.md``.
    settings : MPCSettings, optional
        Horizons, weights, limits and solver budget.
    reference : callable, optional
        ``reference(q_ref) -> (2,)`` output reference [u_mid, q] at the set-point, e.g. the
        nonlinear gravity equilibrium ``model.outputs(model.equilibrium(q_ref).x)``. It is called
        only when the set-point changes. Default: `linear_output_reference`.

    Notes
    -----
    ``step(x_hat, q_ref)`` takes the *absolute* estimated state; trailing entries beyond the
    plant's n states (observer disturbance states) are ignored.
    """

    def __init__(self, dlin: Any, settings: MPCSettings | None = None,
                 reference: Callable[[float], Any] | None = None) -> None:
        self.settings = settings if settings is not None else MPCSettings()
        if not isinstance(self.settings, MPCSettings):
            raise TypeError(f"settings: expected MPCSettings, got {type(self.settings).__name__}")
        self.plant = plant_matrices(dlin)
        self._reference_fn = reference
        s = self.settings
        n, hp, hc = self.plant.n, s.prediction_horizon, s.control_horizon
        self.n_state = n
        na = n + 2
        A, B, C = self.plant.A, self.plant.B, self.plant.C
        # The prediction model: the full model, or its modes up to prediction_max_frequency_hz
        # (flexlink_control.model_reduction); project maps xi = [dx; y] onto its coordinates.
        project = np.eye(na)
        if s.prediction_max_frequency_hz > 0:
            if self.plant.Ts is None:
                raise ValueError("prediction_max_frequency_hz needs the linear model's sample "
                                 "time Ts")
            A, B, C, W = modal_truncation(A, B, C, self.plant.Ts, s.prediction_max_frequency_hz)
            project = np.zeros((W.shape[0] + 2, na))
            project[:-2, :n] = W
            project[-2:, n:] = np.eye(2)
        n_p = A.shape[0]
        self.prediction_states = n_p

        # Incremental model, eq. (8).
        Aa = np.zeros((n_p + 2, n_p + 2))
        Aa[:n_p, :n_p] = A
        Aa[n_p:, :n_p] = C @ A
        Aa[n_p:, n_p:] = np.eye(2)
        Ba = np.concatenate([B, C @ B])

        # Prediction matrices, eq. (14): Gamma_j = C' A'^j, Phi_{j,i} = C' A'^(j-1-i) B'.
        gamma = np.empty((hp, 2, n_p + 2))
        markov = np.empty((hp, 2))
        M = np.zeros((2, n_p + 2))
        M[:, n_p:] = np.eye(2)  # C' = [0 I]
        for j in range(hp):
            markov[j] = M @ Ba
            M = M @ Aa
            gamma[j] = M
        phi = np.zeros((hp, 2, hc))
        for i in range(hc):
            phi[i:, :, i] = markov[: hp - i]
        Gamma = gamma.reshape(2 * hp, n_p + 2) @ project
        Phi = phi.reshape(2 * hp, hc)
        self.Gamma, self.Phi = Gamma, Phi

        # Condensed cost 1/2 v'Pv + q'v, eq. (15): P = 2(Phi'Q Phi + R I), q = F_x xi - F_r r.
        qdiag = np.tile(np.asarray(s.q_weights), hp)
        PhiQ = Phi.T * qdiag
        # einsum, not @: OpenBLAS splits a product of this shape (Hc x 2Hp times 2Hp x n+2)
        # differently with 1 thread than with several, and the last bits then depend on the
        # process's thread count (a Dask worker runs with 1): sweeps must not.
        H = 2.0 * (np.einsum("ij,jk->ik", PhiQ, Phi) + s.r_weight * np.eye(hc))
        self._F_x = 2.0 * np.einsum("ij,jk->ik", PhiQ, Gamma)
        self._F_r = 2.0 * PhiQ @ np.tile(np.eye(2), (hp, 1))
        self._H = H
        # Closed-form unconstrained move (the floor of the bench and the fallback law).
        H_inv = np.linalg.inv(H)
        self._K_x = -(H_inv @ self._F_x)
        self._K_r = H_inv @ self._F_r
        self._neg_H_inv = -H_inv

        # Output bounds at a subset of the horizon (every `stride` steps, always including Hp).
        steps = np.arange(s.output_constraint_stride - 1, hp, s.output_constraint_stride)
        if steps.size == 0 or steps[-1] != hp - 1:
            steps = np.append(steps, hp - 1)
        if not s.output_constraints:
            steps = steps[:0]     # no output rows; the two slacks stay (at 0) so the layout holds
        self._con_steps = steps
        rows = (2 * steps[:, None] + np.arange(2)[None, :]).reshape(-1)
        self._Gamma_s = Gamma[rows]
        Phi_s = Phi[rows]
        m_out = rows.size
        slack_of_row = np.tile(np.eye(2), (steps.size, 1))  # (m_out, 2)

        nv = hc + 2
        self._nv = nv
        tril = np.tril(np.ones((hc, hc)))
        # Row order: the simple bounds first (rate bounds on dZ, s >= 0: together the identity on
        # v, which DAQP takes as bounds), then the general rows.
        m_con = nv + hc + 2 * m_out
        A_con = np.zeros((m_con, nv))
        A_con[:nv, :nv] = np.eye(nv)                          # rate bounds, then s >= 0
        o = nv
        A_con[o:o + hc, :hc] = tril                           # torque bounds (cumulative moves)
        A_con[o + hc:o + hc + m_out, :hc] = Phi_s             # y <= y_max + s
        A_con[o + hc:o + hc + m_out, hc:] = -slack_of_row
        A_con[o + hc + m_out:, :hc] = Phi_s                   # y >= y_min - s
        A_con[o + hc + m_out:, hc:] = slack_of_row
        self._slices = {
            "rate": slice(0, hc), "slack": slice(hc, nv), "torque": slice(nv, nv + hc),
            "output_upper": slice(nv + hc, nv + hc + m_out),
            "output_lower": slice(nv + hc + m_out, m_con),
        }
        P_full = np.zeros((nv, nv))
        P_full[:hc, :hc] = H
        P_full[hc:, hc:] = 2.0 * s.slack_weight_quadratic * np.eye(2)
        self._P = P_full
        self._y_max_rows = np.tile(np.asarray(s.output_max), steps.size)
        self._y_min_rows = np.tile(np.asarray(s.output_min), steps.size)

        # Preallocated per-step vectors, views of one buffer (daqp_step takes it as one
        # argument; mpc_step_kernels.STATE is the order). _v_unc: the unconstrained optimum
        # (slacks 0).
        self._state = np.zeros(na + n + nv + 2 * m_con + nv + hc)
        self._xi, self._x_prev, self._q, self._l, self._u, self._v_unc, self._plan = np.split(
            self._state, np.cumsum([na, n, nv, m_con, m_con, nv]))
        self._q[hc:] = s.slack_weight_linear
        # "No bound" is the back-ends' +-QP_INFINITY, not inf: then they take these arrays as
        # they are, with no clipping per step (two np.clip calls cost ~6 us).
        self._l[:] = -QP_INFINITY
        self._u[:] = QP_INFINITY
        self._l[:hc] = s.torque_rate_min
        self._u[:hc] = s.torque_rate_max
        self._l[self._slices["slack"]] = 0.0
        self._y_unc = np.zeros(m_con)    # its duals: only the s >= 0 rows active
        self._y_unc[self._slices["slack"]] = -s.slack_weight_linear
        self._solver_behind = False      # the back-end's warm start predates the last shortcut

        self._A_con = A_con
        self._solver = make_backend(s.qp_backend, P_full, A_con, self._l.copy(), self._u.copy(),
                                    n_simple=nv, max_iter=s.solver_max_iter,
                                    time_limit_s=s.solver_time_limit_s,
                                    eps_abs=s.solver_eps_abs, eps_rel=s.solver_eps_rel)
        self.backend = s.qp_backend
        # DAQP on its C API: the step's compiled kernel calls it directly (mpc_step_kernels.
        # daqp_step); its arguments that are fixed for the controller's life.
        self._fused = None
        if getattr(self._solver, "direct", False):
            w = self._solver.workspace
            lib = daqp_capi.load()
            # In the order of mpc_step_kernels.CONSTS, then the scalars.
            consts = np.concatenate(
                [np.ravel(a) for a in (self._F_x, self._Gamma_s, self._neg_H_inv, A_con, P_full,
                                       self._y_max_rows, self._y_min_rows, self._y_unc,
                                       self.plant.C, self.plant.x_e, self.plant.y_e)]
                + [[s.torque_min, s.torque_max, _ACTIVE_DUAL_TOL]])
            layout = np.array([n, hc, m_out, m_con, RESULT_EXITFLAG, RESULT_ITER, RESULT_WORDS,
                               lib.update_ldp_address, lib.solve_address, w.work_address,
                               w.problem_address, w.result_address], dtype=np.int64)
            assert len(layout) == len(LAYOUT)
            warm_sense = self._solver.warm_sense(self._y_unc, np.zeros(m_con, dtype=np.intc))
            self._fused = (consts, layout, self._state, w.floats, w.ints, warm_sense)
        self._uncertified = 0
        self._qp_failures = 0
        self.reset(self.plant.z_e)
        # Load (or compile) the step's kernels now, so that the first control step does not.
        self.qp_vectors(np.zeros(na), self.plant.y_e, self.plant.z_e)
        augmented_state(self.plant.x_e, np.zeros(n), False, self.plant.y_e, self.plant.C,
                        self.plant.x_e, np.zeros(na))
        certify_and_count(P_full, self._q, A_con, self._l, self._u, self._v_unc, self._y_unc,
                          _ACTIVE_DUAL_TOL)
        if self._fused is not None:
            # A non-finite set-point: only the augmented state is formed (on a copy), DAQP's
            # working set stays the reset's.
            c, lay, state, floats, ints, warm = self._fused
            daqp_step(self.plant.x_e, False, False, self._z_prev, False, self._gradient_offset,
                      c, lay, state.copy(), floats, ints, warm)
            # step's call without numba's per-call type resolution (~0.5 us a step), for an
            # estimate that is a C-contiguous, aligned, writeable float array (step checks; any
            # other goes through the dispatcher); the other arrays are the controller's own
            # (the gradient offset always F_r @ y_ref), the numbers floats and bools.
            self._compiled_step = compiled_for(daqp_step, (
                np.zeros(n), False, False, self._z_prev, False, self._gradient_offset, c, lay,
                state, floats, ints, warm))

    # ----------------------------------------------------------------- state
    def reset(self, z_prev: float, x_prev: Any = None) -> None:
        """Start a new run.

        Parameters
        ----------
        z_prev : float
            Torque applied before the first step [N m] (usually the equilibrium torque at the
            start angle), the base of the first increment.
        x_prev : array_like, shape (n,), optional
            Previous state estimate; when omitted the first step assumes the link at rest
            (x(k) - x(k-1) = 0).
        """
        z_prev = float(z_prev)
        if not math.isfinite(z_prev):
            raise ValueError(f"z_prev: expected a finite torque, got {z_prev}")
        self._z_prev = z_prev
        self._x_prev[:] = 0.0   # the base of the next state increment
        self._has_prev = x_prev is not None
        if x_prev is not None:
            x_prev = np.asarray(x_prev, dtype=float).reshape(-1)
            if x_prev.size < self.n_state:
                raise ValueError(f"x_prev: expected at least {self.n_state} entries, got {x_prev.size}")
            self._x_prev[:] = x_prev[: self.n_state]
        self._plan[:] = 0.0
        self._plan_index = self.settings.control_horizon  # no plan yet
        self._failures = 0
        self.last_qp_move: float | None = None
        self._cached_q_ref: float | None = None
        self._cached_y_ref = self.plant.y_e.copy()
        self._gradient_offset = self._F_r @ self._cached_y_ref   # F_r y_ref, eq. (15)
        # Warm start at "no move, no output bound active": the duals of the s >= 0 rows are then
        # -slack_weight_linear, not 0 (with 0, OSQP hit max_iter on the first step at rest).
        self._solver.warm_start(x=np.zeros(self._nv), y=self._y_unc)
        self._solver_behind = False

    def carry_over(self) -> dict:
        """What a successor built with new settings continues from, besides the torque:
        nothing (its plan and warm start belong to the old settings)."""
        return {}

    def run_metrics(self) -> dict[str, int]:
        """``qp_uncertified``: applied QP solutions that failed the KKT certificate
        (docs/control.md)."""
        return {"qp_uncertified": self._uncertified}

    @property
    def uncertified_solutions(self) -> int:
        """Applied QP solutions that failed the KKT certificate since construction."""
        return self._uncertified

    @property
    def qp_failures(self) -> int:
        """Solver calls without an optimal solution since construction (invalid input excluded)."""
        return self._qp_failures

    @property
    def unconstrained_gain(self) -> np.ndarray:
        """Gain of the unconstrained first move on the augmented state, shape (n + 2,): with no
        bound active ``dz = unconstrained_gain @ xi + (set-point term)`` (the linear controller
        of `flexlink_control.robustness`)."""
        return self._K_x[0].copy()

    @property
    def last_torque(self) -> float:
        """Torque applied by the last step (or the reset value) [N m]."""
        return self._z_prev

    def output_reference(self, q_ref: float) -> np.ndarray:
        """Output reference [u_mid, q] at the set-point ``q_ref`` (cached per set-point)."""
        if q_ref != self._cached_q_ref:
            if self._reference_fn is None:
                y_ref = linear_output_reference(self.plant, q_ref)
            else:
                y_ref = np.asarray(self._reference_fn(q_ref), dtype=float).reshape(-1)
                if y_ref.shape != (2,) or not np.all(np.isfinite(y_ref)):
                    raise ValueError(f"reference({q_ref}) must return 2 finite numbers [u_mid, q], "
                                     f"got {y_ref}")
            self._cached_y_ref = y_ref
            self._gradient_offset = self._F_r @ y_ref
            self._cached_q_ref = q_ref
        return self._cached_y_ref

    def _augmented_state(self, x_hat: Any) -> np.ndarray:
        x = np.asarray(x_hat, dtype=float)
        if x.ndim != 1 or x.size < self.n_state:
            raise ValueError(f"x_hat: expected shape ({self.n_state},) (extra trailing entries "
                             f"allowed), got {x.shape}")
        # A non-finite estimate leaves the last good one as the base of the next increment; the
        # caller sees a non-finite xi and takes the failure policy.
        p = self.plant
        self._has_prev |= augmented_state(x, self._x_prev, self._has_prev, p.y_e, p.C, p.x_e,
                                          self._xi)
        return self._xi

    # ------------------------------------------------------------------ step
    def observe(self, x_hat: Any, q_ref: float) -> None:
        """A sample that gets no command (it came too late to answer): the plant holds the
        previous torque through it, so only the base of the next state increment moves on.

        Parameters
        ----------
        x_hat : array_like, shape (n,) (or longer)
            Absolute state estimate at that sample; non-finite is ignored.
        q_ref : float
            Set-point (unused: same signature as ``LQIntegral.observe``).
        """
        self._augmented_state(x_hat)

    def unconstrained_move(self, xi: np.ndarray, y_ref: np.ndarray) -> float:
        """First torque increment of the unconstrained optimum (closed form), no limits."""
        return float(self._K_x[0] @ xi + self._K_r[0] @ y_ref)

    def step_unconstrained(self, x_hat: Any, q_ref: float) -> ControlResult:
        """Closed-form unconstrained MPC step (the cost floor), clipped to the limits."""
        t0 = time.perf_counter()
        xi = self._augmented_state(x_hat)
        dz = self.unconstrained_move(xi, self.output_reference(float(q_ref)))
        torque = self._apply(dz)
        return ControlResult(torque, "solved", time.perf_counter() - t0, 0, {"policy": "unconstrained"})

    def _apply(self, dz: float) -> float:
        s = self.settings
        if not math.isfinite(dz):
            dz = 0.0
        # min(max(v, low), high) as comparisons, the same values (NaN excluded above) without
        # four builtin calls: this runs every step.
        low, high = s.torque_rate_min, s.torque_rate_max
        dz = low if dz < low else dz
        dz = high if dz > high else dz
        z = self._z_prev + dz
        low, high = s.torque_min, s.torque_max
        z = low if z < low else z
        z = high if z > high else z
        self._z_prev = z
        return z

    def _fill_qp(self, xi: np.ndarray, gradient_offset: np.ndarray, z_prev: float) -> int:
        """Write the QP's gradient and bounds for this step into the preallocated q, l, u, and
        the unconstrained optimum into ``_v_unc``; returns `fill_and_check`'s outcome."""
        s = self.settings
        return fill_and_check(xi, self._F_x, gradient_offset, self._Gamma_s, z_prev, s.torque_min,
                              s.torque_max, self._y_max_rows, self._y_min_rows, self._neg_H_inv,
                              self._A_con, self._q, self._l, self._u, self._v_unc)

    def qp_vectors(self, xi: Any, y_ref: Any, z_prev: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The QP's gradient and bounds for an augmented state (copies; for tests and tools).

        The QP is ``min 1/2 v'Pv + q'v  s.t.  l <= A v <= u`` with ``v = [dZ (Hc); s (2)]``,
        ``P`` = ``qp_matrices()[0]`` and ``A`` = ``qp_matrices()[1]``.

        Parameters
        ----------
        xi : array_like, shape (n + 2,)
            Augmented state [x(k) - x(k-1); y(k)] of eq. (8).
        y_ref : array_like, shape (2,)
            Output reference [u_mid, q].
        z_prev : float
            Torque applied before this step [N m].

        Returns
        -------
        q : ndarray, shape (Hc + 2,)
        l, u : ndarray, shape (m,)
        """
        xi = np.asarray(xi, dtype=float)
        y_ref = np.asarray(y_ref, dtype=float)
        if xi.shape != (self.n_state + 2,) or y_ref.shape != (2,):
            raise ValueError(f"qp_vectors: xi must have shape ({self.n_state + 2},) and y_ref (2,), "
                             f"got {xi.shape}, {y_ref.shape}")
        saved = self._q.copy(), self._l.copy(), self._u.copy(), self._v_unc.copy()
        outcome = self._fill_qp(xi, self._F_r @ y_ref, float(z_prev))
        out = self._q.copy(), self._l.copy(), self._u.copy()
        self._q[:], self._l[:], self._u[:], self._v_unc[:] = saved
        if outcome == NOT_FINITE:
            raise ValueError(f"qp_vectors: xi must be finite, got {xi}")
        return out

    def qp_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """The QP's constant Hessian ``P`` (Hc + 2, Hc + 2) and constraint matrix ``A`` (m, Hc + 2)
        (copies). Row order of ``A``: rate bounds, s >= 0, torque, output upper, output lower."""
        return self._P.copy(), self._A_con.copy()

    def _accept(self, x: np.ndarray, residual: float, rate: int, torque_n: int,
                output: int) -> tuple[dict[str, Any], float]:
        """Apply a solution ``x`` (certificate ``residual``, active-row counts): count it if it
        fails the certificate, keep its plan, move; returns the diagnostics and the torque."""
        s = self.settings
        hc = s.control_horizon
        certified = residual <= s.qp_certificate_tol
        if not certified:
            self._uncertified += 1
        self._plan[:] = x[:hc]
        self._plan_index = 1
        self._failures = 0
        move = float(x[0])
        diag = {"certified": certified, "kkt_residual": float(residual), "active_rate": rate,
                "active_torque": torque_n, "active_output": output,
                "max_slack": float(max(x[hc], x[hc + 1], 0.0))}
        self.last_qp_move = move
        return diag, self._apply(move)

    def step(self, x_hat: Any, q_ref: float) -> ControlResult:
        """Compute the torque for this sample.

        Parameters
        ----------
        x_hat : array_like, shape (n,) (or longer)
            Absolute state estimate at this sample.
        q_ref : float
            Hub angle set-point [rad].

        Returns
        -------
        ControlResult
            ``status`` is ``"solved"``, or the failure-policy branch taken. ``diagnostics`` holds
            ``qp_status`` (the back-end's status, or ``unconstrained_optimum``), ``qp_backend``,
            ``consecutive_failures``, ``policy``, the run totals ``qp_failures_total`` and
            ``uncertified_total``; after a solution also ``certified``, ``kkt_residual`` (the
            largest scaled KKT residual), the number of active ``rate``/``torque``/``output``
            constraints and ``max_slack``. ``last_qp_move`` is the QP's first increment before
            the clipping to the limits (None when the failure policy acted).
        """
        t0 = time.perf_counter()
        s = self.settings
        hc = s.control_horizon
        q_ref = float(q_ref)
        finite = math.isfinite(q_ref)
        qp_status = "not_run"
        iterations = 0
        diag: dict[str, Any] = {}
        if self._fused is not None:
            # DAQP on its C API: augmented state, QP, solve and certificate in one compiled
            # call. (The set-point's reference is looked up first: it is the call's input.)
            x = np.asarray(x_hat, dtype=float)
            if x.ndim != 1 or x.size < self.n_state:
                raise ValueError(f"x_hat: expected shape ({self.n_state},) (extra trailing "
                                 f"entries allowed), got {x.shape}")
            if finite and q_ref != self._cached_q_ref:
                self.output_reference(q_ref)
            (moved, outcome, flag, iterations, solved, residual, rate, torque_n, output, move,
             max_slack) = (self._compiled_step if x.flags.carray else daqp_step)(
                x, self._has_prev, finite, self._z_prev, self._solver_behind,
                self._gradient_offset, *self._fused)
            self._has_prev |= moved
            xi = self._xi
            finite = outcome != NOT_FINITE
            if finite:
                if outcome == UNCONSTRAINED_OPTIMUM:
                    qp_status = "unconstrained_optimum"
                    self._solver_behind = True
                else:
                    qp_status = self._solver.status_name(flag)
                    self._solver_behind = False
                    if not solved:
                        self._qp_failures += 1
                if solved:
                    # As _accept (the plan is already written by the kernel) and the common
                    # tail below, in one go: this is the path of every step that has a solution.
                    certified = residual <= s.qp_certificate_tol
                    if not certified:
                        self._uncertified += 1
                    self._plan_index = 1
                    self._failures = 0
                    self.last_qp_move = move
                    torque = self._apply(move)
                    return ControlResult(torque, "solved", time.perf_counter() - t0, iterations, {
                        "certified": certified, "kkt_residual": residual, "active_rate": rate,
                        "active_torque": torque_n, "active_output": output,
                        "max_slack": max_slack, "qp_status": qp_status,
                        "qp_backend": self.backend, "consecutive_failures": 0,
                        "qp_failures_total": self._qp_failures,
                        "uncertified_total": self._uncertified, "policy": "solved"})
        else:
            xi = self._augmented_state(x_hat)
            if finite:
                self.output_reference(q_ref)
                outcome = self._fill_qp(xi, self._gradient_offset, self._z_prev)
                finite = outcome != NOT_FINITE
        if finite and self._fused is None:      # the fused call has solved (or failed) it
            q = self._q
            # The unconstrained optimum (slacks 0) solves the QP whenever it meets every bound:
            # the KKT conditions then hold with only the s >= 0 rows active. Checking costs a few
            # us, a solve more, and at rest (most of a run) no bound is active.
            if outcome == UNCONSTRAINED_OPTIMUM:
                x, y, solved = self._v_unc, self._y_unc, True
                qp_status = "unconstrained_optimum"
                self._solver_behind = True
            else:
                if self._solver_behind:
                    # The back-end's warm start is older than the last plan: start from that plan.
                    self._solver.warm_start(np.concatenate([self._plan, np.zeros(2)]), self._y_unc)
                    self._solver_behind = False
                try:
                    res = self._solver.solve(q, self._l, self._u)
                    qp_status = res.status
                    iterations = res.iterations
                    x, y = res.x, res.y
                    # A sum is finite only when every entry is (a NaN or inf anywhere propagates);
                    # one reduction instead of isfinite + all.
                    solved = res.solved and math.isfinite(float(x.sum()))
                except Exception as exc:  # never raise in the loop: any solver error is a failure
                    qp_status = f"error: {exc}"
                    solved = False
                if not solved:
                    self._qp_failures += 1
            if solved:
                # The certificate on every applied solution, the shortcut's included.
                residual, rate, torque_n, output = certify_and_count(
                    self._P, q, self._A_con, self._l, self._u, x, y, _ACTIVE_DUAL_TOL)
                diag, torque = self._accept(x, residual, rate, torque_n, output)
                status = "solved"
        if not finite:
            qp_status = "invalid_input"
            solved = False
        if not solved:
            self.last_qp_move = None
            self._failures += 1
            if self._failures >= s.fallback_after_failures:
                dz = self.unconstrained_move(xi, self.output_reference(q_ref)) if finite else 0.0
                status = "fallback" if math.isfinite(dz) and finite else "hold"
            elif self._plan_index < hc:
                dz = float(self._plan[self._plan_index])
                self._plan_index += 1
                status = "previous_plan"
            else:
                dz = 0.0
                status = "hold"
            torque = self._apply(dz)
        diag.update(qp_status=qp_status, qp_backend=self.backend,
                    consecutive_failures=self._failures, qp_failures_total=self._qp_failures,
                    uncertified_total=self._uncertified, policy=status)
        return ControlResult(torque, status, time.perf_counter() - t0, iterations, diag)
