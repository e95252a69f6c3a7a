"""``WarmQP``: an OSQP problem set up once, whose vectors change every control step.

The MPC changes only ``q``, ``l`` and ``u`` between steps (fixed sparsity, warm start). OSQP's
Python class (``osqp.OSQP``) wraps each call in bookkeeping made for one-off solves: ``update``
looks up ``OSQP_INFTY`` through ``importlib`` twice and keeps copies for derivatives, ``solve``
builds two ``SimpleNamespace`` objects from every info field. At 1 kHz that was ~30 us of the
~110 us of an MPC step (profile of a 10 s Test 1: 0.30 s of wrapper per 1.16 s of solver). Here
each step goes straight to the solver object the wrapper itself drives (``osqp.OSQP._solver``,
the compiled ``OSQPSolver``), with the same arguments the wrapper passes; set-up and warm start
still go through the public class. If an OSQP release no longer has that object, the public
methods are used (slower, same results): ``test_warm_qp.py`` checks that both give the same steps.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import osqp

__all__ = ["WarmQP", "QPResult"]


class QPResult:
    """What a control step needs from a solve (no copies: valid until the next solve)."""

    __slots__ = ("status_val", "iterations", "x", "y")

    def __init__(self, status_val: int, iterations: int, x: np.ndarray, y: np.ndarray):
        self.status_val = status_val
        self.iterations = iterations
        self.x = x
        self.y = y


class WarmQP:
    """min 1/2 v'Pv + q'v  s.t.  l <= A v <= u, set up once; ``solve(q, l, u)`` per step.

    Parameters
    ----------
    P : scipy.sparse matrix, shape (n, n)
        Upper triangle of the (positive semi-definite) Hessian.
    q : ndarray, shape (n,)
    A : scipy.sparse matrix, shape (m, n)
    l, u : ndarray, shape (m,)
        Bounds; +-inf allowed: clipped *in place* to OSQP's infinity (as ``osqp.OSQP.update``
        does), so arrays the caller keeps updating stay valid without clipping every step.
    public_api_only : bool
        Use only ``osqp.OSQP``'s public methods (for the equivalence test).
    **settings
        OSQP settings (``max_iter``, ``eps_abs``, ``time_limit``, ...).
    """

    def __init__(self, P, q, A, l, u, public_api_only: bool = False, **settings: Any):
        n, m = P.shape[0], A.shape[0]
        if P.shape != (n, n) or A.shape[1] != n:
            raise ValueError(f"WarmQP: P must be square and A have as many columns; got P "
                             f"{P.shape}, A {A.shape}")
        for name, vec, size in (("q", q, n), ("l", l, m), ("u", u, m)):
            if np.shape(vec) != (size,):
                raise ValueError(f"WarmQP: {name} must have shape ({size},), got {np.shape(vec)}")
        self.n, self.m = n, m
        self._infinity = float(osqp.constant("OSQP_INFTY"))
        self._osqp = osqp.OSQP()
        self._osqp.setup(P, np.asarray(q, float), A, self.clip_bounds(l), self.clip_bounds(u),
                         **settings)
        compiled = getattr(self._osqp, "_solver", None)
        has_api = all(hasattr(compiled, a) for a in ("update_data_vec", "solve", "info",
                                                     "solution"))
        self._compiled = None if public_api_only or not has_api else compiled

    @property
    def uses_compiled_solver(self) -> bool:
        """True when steps go straight to OSQP's compiled solver object."""
        return self._compiled is not None

    def clip_bounds(self, bound: np.ndarray) -> np.ndarray:
        """Clip a float array to +-OSQP_INFTY in place (and return it)."""
        if not (isinstance(bound, np.ndarray) and bound.dtype == np.float64):
            raise TypeError("WarmQP: bounds must be float64 numpy arrays (clipped in place)")
        return np.clip(bound, -self._infinity, self._infinity, out=bound)

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        """Primal and dual start of the next solve."""
        self._osqp.warm_start(x=x, y=y)

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> QPResult:
        """New ``q``, ``l``, ``u``, then solve.

        ``l`` and ``u`` must be within +-OSQP_INFTY: entries that were infinite at set-up were
        clipped there in place; new infinite values need :meth:`clip_bounds` (not done here on
        every step: it cost ~10 us). Raises whatever OSQP raises for bad data; the caller treats
        that as a failed solve.
        """
        if self._compiled is not None:
            self._compiled.update_data_vec(q=q, l=l, u=u)
            self._compiled.solve()
            info, solution = self._compiled.info, self._compiled.solution
            return QPResult(info.status_val, info.iter, solution.x, solution.y)
        self._osqp.update(q=q, l=l, u=u)
        res = self._osqp.solve(raise_error=False)
        return QPResult(res.info.status_val, res.info.iter, res.x, res.y)
