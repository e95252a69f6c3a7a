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

Constraint row layout (``IncrementalMPC``): ``[0, hc)`` rate bounds, ``[hc, hc + 2)`` s >= 0,
``[hc + 2, 2 hc + 2)`` torque bounds, then ``m_out`` output-upper and ``m_out`` output-lower rows.
"""
from __future__ import annotations

import numba
import numpy as np

from .qp_certificate import _residuals

__all__ = ["augmented_state", "fill_and_check", "certify_and_count"]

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
