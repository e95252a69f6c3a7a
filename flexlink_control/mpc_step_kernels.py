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

import numpy as np

from flexlink_common.kernels import kernel

from .daqp_capi import UPDATE_D, UPDATE_SENSE, UPDATE_V, call_solve, call_update_ldp
from .qp_certificate import _residuals

__all__ = ["augmented_state", "fill_and_check", "certify_and_count", "daqp_step", "CONSTS",
           "STATE", "LAYOUT"]

#: fill_and_check's outcomes.
NOT_FINITE, UNCONSTRAINED_OPTIMUM, NEEDS_SOLVE = 0, 1, 2


@kernel(cache=True, fastmath=False)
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


@kernel(cache=True, fastmath=False)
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


@kernel(cache=True, fastmath=False)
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


#: Order of the constant matrices and vectors in `daqp_step`'s ``consts`` (each flattened, row
#: major), then the scalars torque_min, torque_max, active_tol.
CONSTS = ("F_x", "Gamma_s", "neg_H_inv", "A_con", "P", "y_max_rows", "y_min_rows", "y_unc", "C",
          "x_e", "y_e")
#: Order of the step's vectors in `daqp_step`'s ``state`` (views of one buffer in the MPC).
STATE = ("xi", "x_prev", "q", "l", "u", "v_unc", "plan")
#: Entries of `daqp_step`'s ``layout``: sizes, then word indices into the DAQP ints, then the
#: addresses of daqp_update_ldp, daqp_solve, the workspace, the problem and the result.
LAYOUT = ("n", "hc", "m_out", "m", "exitflag_word", "iter_word", "sense_word", "update_ldp",
          "solve", "work", "problem", "result")


@kernel(cache=True, fastmath=False)
def daqp_step(x, has_prev, q_ref_finite, z_prev, behind, gradient_offset, consts, layout, state,
              daqp_floats, daqp_ints, warm_sense):  # pragma: no cover - compiled
    """One constrained-MPC step's arithmetic and QP, DAQP called on its C API:
    `augmented_state`, then `fill_and_check`, then (when the unconstrained optimum breaks a
    bound) ``daqp_update_ldp`` and ``daqp_solve``, then `certify_and_count`.

    Its arrays are packed (one Python-to-compiled call per step: each array argument costs
    ~0.1 us to pass).

    Parameters
    ----------
    x : ndarray, shape (>= n,)
        Absolute state estimate.
    has_prev : bool
        As for `augmented_state`.
    q_ref_finite : bool
        The set-point is finite (else only the augmented state is formed: invalid input).
    z_prev : float
    behind : bool
        Reset DAQP's working set to ``warm_sense`` (``daqp_update_ldp(UPDATE_SENSE)``) before
        the solve, as ``DAQPBackend.warm_start`` does.
    gradient_offset : ndarray, shape (hc,)
        ``F_r y_ref``.
    consts : ndarray
        `CONSTS` flattened and concatenated, then torque_min, torque_max, active_tol.
    layout : ndarray of int64
        `LAYOUT`.
    state : ndarray
        `STATE` concatenated: xi (n + 2), x_prev (n), q (hc + 2), l (m), u (m), v_unc (hc + 2),
        plan (hc); written in place (the plan only when there is a solution: its moves).
    daqp_floats, daqp_ints : ndarray
        ``CWorkspace.floats`` and ``CWorkspace.ints``.
    warm_sense : ndarray of int32, shape (m,)

    Returns
    -------
    moved : bool
        `augmented_state`'s result (x was finite).
    outcome : int
        `fill_and_check`'s (`NOT_FINITE` for a non-finite x or set-point).
    exitflag, iterations : int
        DAQP's (0, 0 without a solve).
    solved : bool
        There is a solution: the unconstrained optimum, or DAQP reports optimal and its ``x``
        is finite (``IncrementalMPC.step``'s rule).
    residual : float
        Largest scaled KKT residual of the solution (``inf`` when there is none).
    rate, torque, output : int
        Active rows per group (`certify_and_count`; 0 when there is no solution).
    move, max_slack : float
        The solution's first move and max(slacks, 0) (0 when there is none).
    """
    n, hc, m_out, m = layout[0], layout[1], layout[2], layout[3]
    na, nv = n + 2, hc + 2
    o = 0
    F_x = consts[o:o + hc * na].reshape((hc, na))
    o += hc * na
    Gamma_s = consts[o:o + m_out * na].reshape((m_out, na))
    o += m_out * na
    neg_H_inv = consts[o:o + hc * hc].reshape((hc, hc))
    o += hc * hc
    A_con = consts[o:o + m * nv].reshape((m, nv))
    o += m * nv
    P = consts[o:o + nv * nv].reshape((nv, nv))
    o += nv * nv
    y_max_rows = consts[o:o + m_out]
    o += m_out
    y_min_rows = consts[o:o + m_out]
    o += m_out
    y_unc = consts[o:o + m]
    o += m
    C = consts[o:o + 2 * n].reshape((2, n))
    o += 2 * n
    x_e = consts[o:o + n]
    o += n
    y_e = consts[o:o + 2]
    o += 2
    torque_min, torque_max, active_tol = consts[o], consts[o + 1], consts[o + 2]
    o = 0
    xi = state[o:o + na]
    o += na
    x_prev = state[o:o + n]
    o += n
    q = state[o:o + nv]
    o += nv
    l = state[o:o + m]
    o += m
    u = state[o:o + m]
    o += m
    v_unc = state[o:o + nv]
    o += nv
    plan = state[o:o + hc]

    moved = augmented_state(x, x_prev, has_prev, y_e, C, x_e, xi)
    if not q_ref_finite:
        return moved, NOT_FINITE, 0, 0, False, np.inf, 0, 0, 0, 0.0, 0.0
    outcome = fill_and_check(xi, F_x, gradient_offset, Gamma_s, z_prev, torque_min, torque_max,
                             y_max_rows, y_min_rows, neg_H_inv, A_con, q, l, u, v_unc)
    if outcome == NOT_FINITE:
        return moved, outcome, 0, 0, False, np.inf, 0, 0, 0, 0.0, 0.0
    if outcome == UNCONSTRAINED_OPTIMUM:
        worst, rate, torque, output = certify_and_count(P, q, A_con, l, u, v_unc, y_unc,
                                                        active_tol)
        plan[:] = v_unc[:hc]
        return (moved, outcome, 0, 0, True, worst, rate, torque, output, v_unc[0],
                max(v_unc[hc], v_unc[hc + 1], 0.0))
    update_ldp, solve, work, problem, result = layout[7], layout[8], layout[9], layout[10], \
        layout[11]
    if behind:
        daqp_ints[layout[6]:layout[6] + m] = warm_sense
        call_update_ldp(update_ldp, UPDATE_SENSE, work, problem)
    daqp_floats[:nv] = q
    daqp_floats[nv:nv + m] = u
    daqp_floats[nv + m:nv + 2 * m] = l
    call_update_ldp(update_ldp, UPDATE_V | UPDATE_D, work, problem)
    call_solve(solve, result, work)
    exitflag = daqp_ints[layout[4]]
    iterations = daqp_ints[layout[5]]
    xs = daqp_floats[nv + 2 * m:2 * nv + 2 * m]
    if (exitflag != 1 and exitflag != 2) or not np.isfinite(xs.sum()):
        return moved, outcome, exitflag, iterations, False, np.inf, 0, 0, 0, 0.0, 0.0
    lam = daqp_floats[2 * nv + 2 * m:2 * nv + 3 * m]
    worst, rate, torque, output = certify_and_count(P, q, A_con, l, u, xs, lam, active_tol)
    plan[:] = xs[:hc]
    return (moved, outcome, exitflag, iterations, True, worst, rate, torque, output, xs[0],
            max(xs[hc], xs[hc + 1], 0.0))
