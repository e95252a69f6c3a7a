"""A posteriori check of a QP solution: the KKT conditions, to a stated tolerance.

For ``min 1/2 v'Pv + q'v  s.t.  l <= A v <= u`` with duals ``y`` in OSQP's convention, a point is
optimal exactly when

- primal feasibility: ``l <= A x <= u``;
- stationarity: ``P x + q + A'y = 0``;
- dual feasibility and complementarity: ``y_i > 0`` only where the upper bound is active,
  ``y_i < 0`` only where the lower one is (and never on a side without a bound).

Each residual is compared with a tolerance scaled by the size of the numbers it is made of (a
relative test with an absolute floor), so one tolerance serves a torque bound of 10 N m and a
mid-span rotation bound of 0.03 rad:

- primal: ``max(A_i x - u_i, l_i - A_i x) / (1 + |bound|)``;
- stationarity: ``|P x + q + A'y|_inf / (1 + max(|P x|_inf, |q|_inf, |A'y|_inf))``;
- complementarity: ``|y_i| * gap_i / (1 + |bound|)`` on the side the sign of ``y_i`` selects
  (``|y_i|`` itself where that side has no bound), over ``1 + |y|_inf``.

The QP being strictly convex (P positive definite), a point that passes is the unique optimum to
that accuracy: the certificate does not trust the solver's own status. What it bounds is the KKT
residual, not the distance to the optimum: that is about the unscaled stationarity residual over
the smallest eigenvalue of P. On the MPC's QP (smallest eigenvalue 2 R = 2, gradients up to
~1e5 on the aluminium link) a scaled residual of 1e-6 could allow moves ~0.05 N m off; DAQP's
solutions have residuals ~1e-15, OSQP's up to its tolerance (docs/control.md, "QP back-ends"). The check runs after every
solve of the MPC, so it is compiled (numba): a few microseconds on the 12 x 102 MPC QP.
"""
from __future__ import annotations

import numpy as np

from flexlink_common.kernels import kernel

__all__ = ["kkt_residuals", "is_certified", "NO_BOUND"]

#: A bound at or beyond this magnitude is no bound (the back-ends' infinity is 1e30).
NO_BOUND = 1.0e29


@kernel(cache=True, fastmath=False)
def _residuals(P, q, A, l, u, x, y):  # pragma: no cover - compiled
    n, m = P.shape[0], A.shape[0]
    inf = np.inf
    for j in range(n):
        if not abs(x[j]) < inf:
            return inf, inf, inf
    for i in range(m):
        if not abs(y[i]) < inf:
            return inf, inf, inf
    primal = 0.0
    comp = 0.0
    ymax = 0.0
    aty = np.zeros(n)
    for i in range(m):
        ax = 0.0
        for j in range(n):
            ax += A[i, j] * x[j]
            aty[j] += A[i, j] * y[i]
        yi = y[i]
        if abs(yi) > ymax:
            ymax = abs(yi)
        if u[i] < NO_BOUND:
            v = (ax - u[i]) / (1.0 + abs(u[i]))
            if v > primal:
                primal = v
            if yi > 0.0:
                c = yi * abs(u[i] - ax) / (1.0 + abs(u[i]))
                if c > comp:
                    comp = c
        elif yi > comp:
            comp = yi
        if l[i] > -NO_BOUND:
            v = (l[i] - ax) / (1.0 + abs(l[i]))
            if v > primal:
                primal = v
            if yi < 0.0:
                c = -yi * abs(ax - l[i]) / (1.0 + abs(l[i]))
                if c > comp:
                    comp = c
        elif -yi > comp:
            comp = -yi
    stat = 0.0
    scale = 0.0
    for j in range(n):
        px = 0.0
        for k in range(n):
            px += P[j, k] * x[k]
        r = abs(px + q[j] + aty[j])
        if r > stat:
            stat = r
        scale = max(scale, abs(px), abs(q[j]), abs(aty[j]))
    return primal, stat / (1.0 + scale), comp / (1.0 + ymax)


def kkt_residuals(P: np.ndarray, q: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray,
                  x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Scaled KKT residuals of (x, y) (see the module docstring).

    Parameters
    ----------
    P : ndarray, shape (n, n)
    q : ndarray, shape (n,)
    A : ndarray, shape (m, n)
    l, u : ndarray, shape (m,)
        +-inf (or beyond +-`NO_BOUND`) for no bound.
    x : ndarray, shape (n,)
    y : ndarray, shape (m,)

    Returns
    -------
    primal, stationarity, complementarity : float
    """
    n, m = np.shape(P)[0], np.shape(A)[0]
    if np.shape(P) != (n, n) or np.shape(A) != (m, n):
        raise ValueError(f"kkt_residuals: P must be (n, n) and A (m, n), got {np.shape(P)}, "
                         f"{np.shape(A)}")
    for label, vec, size in (("q", q, n), ("x", x, n), ("l", l, m), ("u", u, m), ("y", y, m)):
        if np.shape(vec) != (size,):
            raise ValueError(f"kkt_residuals: {label} must have shape ({size},), got {np.shape(vec)}")
    return _residuals(P, q, A, l, u, x, y)


def is_certified(P, q, A, l, u, x, y, tol: float) -> tuple[bool, float]:
    """True when every scaled KKT residual of (x, y) is at most ``tol``; and the largest one.

    Shapes are not checked here (the MPC calls this on every step with arrays of fixed shapes;
    use `kkt_residuals` for checked input). A non-finite ``x`` or ``y`` is never certified.
    """
    worst = max(_residuals(P, q, A, l, u, x, y))
    return bool(worst <= tol), float(worst)
