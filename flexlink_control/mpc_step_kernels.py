"""Compiled per-step arithmetic of the incremental MPC (numba): the QP's vectors and the checks.

At Hc = 10 and 102 constraint rows every piece of the step's bookkeeping is a few hundred
multiply-adds, so in numpy its cost is the ~1-2 us overhead of each of the ~15 small array
operations, not the arithmetic (a profile of the constrained step: gradient and bounds 5 us,
unconstrained check 4 us, finiteness tests 4 us, active-row counts 4 us, against DAQP's 8 us).
Three calls per step replace them:

- `augmented_state`: the augmented state of eq. (8) from the absolute estimate;
- `fill_and_check`: gradient and bounds of the QP for this step, then the unconstrained optimum
  and whether it meets every bound;
- `certify_and_count`: the KKT certificate of a solution (`flexlink_control.qp_certificate`) and
  the active constraints per group, for the diagnostics.

With DAQP driven through its C API (`flexlink_control.daqp_capi`) one call does the whole
constrained step: `daqp_step` = `fill_and_check`, then (when the unconstrained optimum breaks a
bound) DAQP's ``daqp_update_ldp`` and ``daqp_solve``, then `certify_and_count`, with no Python
in between.

Constraint row layout (``IncrementalMPC``): ``[0, hc)`` rate bounds, ``[hc, hc + 2)`` s >= 0,
``[hc + 2, 2 hc + 2)`` torque bounds, then ``m_out`` output-upper and ``m_out`` output-lower rows.
"""
from __future__ import annotations

import numba
import numpy as np

from .daqp_capi import UPDATE_D, UPDATE_SENSE, UPDATE_V, call_solve, call_update_ldp
from .qp_certificate import _residuals

__all__ = ["augmented_state", "fill_and_check", "certify_and_count", "daqp_step"]

#: fill_and_check's outcomes.
NOT_FINITE, UNCONSTRAINED_OPTIMUM, NEEDS_SOLVE = 0, 1, 2


@numba.njit(cache=True, fastmath=False)
def augmented_state(x, x_prev, has_prev, y_e, C, x_e, xi):  # pragma: no cover - compiled
    """Write ``xi = [x - x_prev; y_e + C (x - x_e)]`` (``x - x_prev`` = 0 without a previous
    estimate) and move ``x_prev`` on to ``x``; returns True. For a non-finite ``x`` it fills
    ``xi`` with NaN, leaves ``x_prev`` as it was and returns False."""
    n = x_prev.shape[0]
    for j in range(n):
        if not np.isfinite(x[j]):
            xi[:] = np.nan
            return False
    for j in range(n):
        xi[j] = x[j] - x_prev[j] if has_prev else 0.0
        x_prev[j] = x[j]
    for r in range(C.shape[0]):
        acc = 0.0
        for j in range(n):
            acc += C[r, j] * (x[j] - x_e[j])
        xi[n + r] = y_e[r] + acc
    return True


@numba.njit(cache=True, fastmath=False)
def fill_and_check(xi, F_x, gradient_offset, Gamma_s, z_prev, torque_min, torque_max, y_max_rows,
                   y_min_rows, neg_H_inv, A_con, q, l, u, v_unc):  # pragma: no cover - compiled
    """Write ``q[:hc]``, the torque and output bounds of ``l``/``u`` and ``v_unc[:hc]``.

    ``gradient_offset`` is ``F_r y_ref`` (constant per set-point). Returns `NOT_FINITE` when
    ``xi`` has a non-finite entry (nothing written), `UNCONSTRAINED_OPTIMUM` when the
    unconstrained optimum (slacks 0) meets every row's bounds, `NEEDS_SOLVE` otherwise.
    """
    na = xi.shape[0]
    hc = F_x.shape[0]
    m_out = Gamma_s.shape[0]
    for j in range(na):
        if not np.isfinite(xi[j]):
            return NOT_FINITE
    for i in range(hc):
        acc = 0.0
        for j in range(na):
            acc += F_x[i, j] * xi[j]
        q[i] = acc - gradient_offset[i]
    t0 = hc + 2
    for i in range(hc):
        u[t0 + i] = torque_max - z_prev
        l[t0 + i] = torque_min - z_prev
    up0 = t0 + hc
    lo0 = up0 + m_out
    for r in range(m_out):
        g = 0.0
        for j in range(na):
            g += Gamma_s[r, j] * xi[j]
        u[up0 + r] = y_max_rows[r] - g
        l[lo0 + r] = y_min_rows[r] - g
    for i in range(hc):
        acc = 0.0
        for j in range(hc):
            acc += neg_H_inv[i, j] * q[j]
        v_unc[i] = acc
    nv = v_unc.shape[0]
    for r in range(A_con.shape[0]):
        a = 0.0
        for j in range(nv):
            a += A_con[r, j] * v_unc[j]
        if not (l[r] <= a <= u[r]):
            return NEEDS_SOLVE
    return UNCONSTRAINED_OPTIMUM


@numba.njit(cache=True, fastmath=False)
def certify_and_count(P, q, A, l, u, x, y, active_tol):  # pragma: no cover - compiled
    """Largest scaled KKT residual of (x, y) (``inf`` if either is not finite) and the number
    of active rate, torque and output rows (|dual| > ``active_tol``)."""
    worst = max(_residuals(P, q, A, l, u, x, y))
    hc = A.shape[1] - 2
    rate = torque = output = 0
    for i in range(y.shape[0]):
        if abs(y[i]) > active_tol:
            if i < hc:
                rate += 1
            elif hc + 2 <= i < 2 * hc + 2:
                torque += 1
            elif i >= 2 * hc + 2:
                output += 1
    return worst, rate, torque, output


@numba.njit(cache=True, fastmath=False)
def daqp_step(xi, F_x, gradient_offset, Gamma_s, z_prev, torque_min, torque_max, y_max_rows,
              y_min_rows, neg_H_inv, A_con, q, l, u, v_unc, P, y_unc, active_tol, behind,
              warm_sense, daqp_arrays, sense, result_words, result_index, addresses
              ):  # pragma: no cover - compiled
    """One MPC step's QP: `fill_and_check`, DAQP on the C API when needed, `certify_and_count`.

    Parameters
    ----------
    xi ... v_unc
        As for `fill_and_check`.
    P, active_tol
        As for `certify_and_count` (``A`` is ``A_con``).
    y_unc : ndarray, shape (m,)
        Duals of the unconstrained optimum (certified when that is the solution).
    behind : bool
        Reset DAQP's working set to ``warm_sense`` (``daqp_update_ldp(UPDATE_SENSE)``) before
        the solve, as ``DAQPBackend.warm_start`` does.
    warm_sense : ndarray of int32, shape (m,)
    daqp_arrays : tuple of 5 ndarray
        The C workspace's (``CWorkspace``) ``f`` (nv), ``bupper``, ``blower`` (m) the problem
        points to, and ``x`` (nv), ``lam`` (m) the result points to.
    sense : ndarray of int32, shape (m,)
        The sense array the DAQP problem points to.
    result_words : ndarray of int32
        The DAQPResult struct (``CWorkspace.result_words``); ``result_index`` = (exit flag,
        iterations) word indices.
    addresses : ndarray of int64, shape (5,)
        daqp_update_ldp, daqp_solve, the workspace, the problem, the result.

    Returns
    -------
    outcome : int
        `fill_and_check`'s outcome.
    exitflag, iterations : int
        DAQP's (0, 0 without a solve).
    solved : bool
        There is a solution: the unconstrained optimum, or DAQP reports optimal and its ``x``
        is finite (``DAQPBackend``'s and ``IncrementalMPC.step``'s rule).
    residual : float
        Largest scaled KKT residual of the solution (``inf`` when there is none).
    rate, torque, output : int
        Active rows per group (`certify_and_count`; 0 when there is no solution).
    """
    outcome = fill_and_check(xi, F_x, gradient_offset, Gamma_s, z_prev, torque_min, torque_max,
                             y_max_rows, y_min_rows, neg_H_inv, A_con, q, l, u, v_unc)
    if outcome == NOT_FINITE:
        return outcome, 0, 0, False, np.inf, 0, 0, 0
    if outcome == UNCONSTRAINED_OPTIMUM:
        worst, rate, torque, output = certify_and_count(P, q, A_con, l, u, v_unc, y_unc,
                                                        active_tol)
        return outcome, 0, 0, True, worst, rate, torque, output
    if behind:
        sense[:] = warm_sense
        call_update_ldp(addresses[0], UPDATE_SENSE, addresses[2], addresses[3])
    f, bupper, blower, x, lam = daqp_arrays
    f[:] = q
    bupper[:] = u
    blower[:] = l
    call_update_ldp(addresses[0], UPDATE_V | UPDATE_D, addresses[2], addresses[3])
    call_solve(addresses[1], addresses[4], addresses[2])
    exitflag = result_words[result_index[0]]
    iterations = result_words[result_index[1]]
    if (exitflag != 1 and exitflag != 2) or not np.isfinite(x.sum()):
        return outcome, exitflag, iterations, False, np.inf, 0, 0, 0
    worst, rate, torque, output = certify_and_count(P, q, A_con, l, u, x, lam, active_tol)
    return outcome, exitflag, iterations, True, worst, rate, torque, output
