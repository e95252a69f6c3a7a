"""QP back-ends of the incremental MPC: one interface, several solvers.

Every back-end solves the same small dense QP, set up once, whose vectors change every step::

    min 1/2 v'Pv + q'v   s.t.  l <= A v <= u,

where the first ``n_simple`` rows of ``A`` are the identity (simple bounds on the variables, in
variable order) and the rest are general rows. ``solve(q, l, u)`` returns the primal ``x`` and the
duals ``y`` in the convention of OSQP (``P x + q + A'y = 0``, ``y_i > 0`` when the upper bound of
row i is active, ``< 0`` for the lower), whatever the solver's own convention, so the caller's
certificate (`flexlink_control.qp_certificate`) and active-set counts do not depend on the solver.
Statuses share one vocabulary: ``solved``, ``max_iter_reached``, ``time_limit_reached``,
``primal_infeasible``; other outcomes keep the solver's own name.

Back-ends (``BACKENDS``):

``daqp``
    DAQP, a dual active-set solver for small dense QPs (made for MPC). Exact up to round-off when
    it reports optimal. Warm start: its workspace keeps the working set of the last solve, which
    is where the next step's optimum usually is. Driven through its C API
    (`flexlink_control.daqp_capi`) when DAQP 0.11.0 is installed, else through ``daqp.Model``.
``osqp``
    OSQP (ADMM, first order), through `flexlink_control.warm_qp.WarmQP`; warm-started from the
    last primal/dual iterate, solutions polished.

ProxQP (proxsuite 0.8.0, dense) was tried and left out: on the MPC's QP (bounds at +-1e30) its
first solve ran 69 s to its iteration limit, and a bench run ended in a segmentation fault
(docs/notes/daqp-is-the-default-qp-backend.md).

"No bound" is +-``QP_INFINITY`` (1e30, what both solvers take as none). The bounds given to
``solve`` must already lie within +-``QP_INFINITY`` (the MPC keeps its arrays that way): clipping
them on every step cost ~6 us.
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

__all__ = ["BACKENDS", "QP_INFINITY", "QPResult", "QPBackend", "make_backend"]

#: Bound magnitude meaning "no bound" for every back-end.
QP_INFINITY = 1.0e30


class QPResult:
    """What a control step needs from a solve (no copies: valid until the next solve).

    Attributes
    ----------
    solved : bool
        The solver reports an optimal solution.
    status : str
        The solver's own status name (diagnostics).
    iterations : int
    x : ndarray, shape (n,)
    y : ndarray, shape (m,)
        Duals, OSQP convention (see the module docstring).
    """

    __slots__ = ("solved", "status", "iterations", "x", "y")

    def __init__(self, solved: bool, status: str, iterations: int, x: np.ndarray, y: np.ndarray):
        self.solved = solved
        self.status = status
        self.iterations = iterations
        self.x = x
        self.y = y


class QPBackend:
    """Base of the back-ends: checks shapes, holds the problem's size.

    Parameters
    ----------
    P : ndarray, shape (n, n)
        Hessian, symmetric positive definite.
    A : ndarray, shape (m, n)
        Constraint matrix; its first ``n_simple`` rows must be the first ``n_simple`` rows of the
        identity.
    l, u : ndarray, shape (m,)
        Initial bounds (+-inf allowed).
    n_simple : int
        Number of leading simple-bound rows (0 <= n_simple <= n).
    max_iter : int
        Iteration budget per solve.
    time_limit_s : float
        Time budget per solve [s], 0 for none (only back-ends that support one).
    eps_abs, eps_rel : float
        Tolerances of the first-order back-ends (OSQP, ProxQP); DAQP solves to round-off.
    """

    name = "base"

    def __init__(self, P: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray, *,
                 n_simple: int = 0, max_iter: int = 1000, time_limit_s: float = 0.0,
                 eps_abs: float = 1e-5, eps_rel: float = 1e-5) -> None:
        P = np.asarray(P, dtype=float)
        A = np.asarray(A, dtype=float)
        n = P.shape[0] if P.ndim == 2 else -1
        if P.ndim != 2 or P.shape != (n, n):
            raise ValueError(f"{self.name}: P must be a square 2-D array, got shape {P.shape}")
        if A.ndim != 2 or A.shape[1] != n:
            raise ValueError(f"{self.name}: A must have shape (m, {n}), got {A.shape}")
        m = A.shape[0]
        for label, vec in (("l", l), ("u", u)):
            if np.shape(vec) != (m,):
                raise ValueError(f"{self.name}: {label} must have shape ({m},), got {np.shape(vec)}")
        if not 0 <= n_simple <= min(n, m):
            raise ValueError(f"{self.name}: n_simple must be in [0, {min(n, m)}], got {n_simple}")
        if n_simple and not np.array_equal(A[:n_simple], np.eye(n_simple, n)):
            raise ValueError(f"{self.name}: the first n_simple={n_simple} rows of A must be the "
                             "identity (simple bounds, in variable order)")
        self.n, self.m, self.n_simple = n, m, n_simple
        self.P, self.A = P, A
        self.max_iter, self.time_limit_s = int(max_iter), float(time_limit_s)
        self.eps_abs, self.eps_rel = float(eps_abs), float(eps_rel)

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        """Primal and dual start of the next solve (the working set, for active-set solvers)."""
        raise NotImplementedError

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> QPResult:
        """New ``q``, ``l``, ``u`` (float64 arrays of the set-up shapes, bounds within
        +-QP_INFINITY), then solve. May raise on bad data; the caller treats that as a failed
        solve."""
        raise NotImplementedError


class DAQPBackend(QPBackend):
    """DAQP (dual active set, dense), its workspace set up once and reused.

    The workspace is driven through DAQP's C API (`flexlink_control.daqp_capi`: no Python
    wrapper per solve, and the MPC can call it from its compiled step kernel). That mirror is
    for DAQP 0.11.0 only; with any other installed version the back-end logs why and uses
    ``daqp.Model`` instead (same C solver, ~8 us more per solve). ``direct`` tells which.

    Attributes
    ----------
    direct : bool
        The C API is used.
    workspace : CWorkspace or None
        The C workspace when ``direct``.
    """

    name = "daqp"
    # DAQP exit flags that mean an optimal solution (1 optimal, 2 soft-optimal).
    _OPTIMAL = (1, 2)
    _FLAGS = {1: "solved", 2: "solved", -1: "primal_infeasible", -2: "daqp_cycling",
              -3: "daqp_unbounded", -4: "max_iter_reached", -5: "daqp_nonconvex",
              -6: "daqp_initial_working_set_overdetermined", -7: "time_limit_reached"}

    def __init__(self, P, A, l, u, **kw: Any) -> None:
        super().__init__(P, A, l, u, **kw)
        from . import daqp_capi

        self._A_gen = np.ascontiguousarray(self.A[self.n_simple:])
        bu = np.clip(np.asarray(u, dtype=float), -QP_INFINITY, QP_INFINITY)
        bl = np.clip(np.asarray(l, dtype=float), -QP_INFINITY, QP_INFINITY)
        self._sense = np.zeros(self.m, dtype=np.intc)
        self.workspace = None
        self._model = None
        try:
            self.workspace = daqp_capi.CWorkspace(self.P, np.zeros(self.n), self._A_gen, bu, bl,
                                                  self._sense, iter_limit=self.max_iter,
                                                  time_limit=self.time_limit_s)
        except daqp_capi.DAQPVersionError as exc:
            logging.getLogger(__name__).warning("daqp: using daqp.Model, not the C API: %s", exc)
            self._setup_model(bu, bl)
        self.direct = self.workspace is not None
        if self.direct:
            self._sense = self.workspace.sense   # the array the problem points to

    def _setup_model(self, bu: np.ndarray, bl: np.ndarray) -> None:
        import daqp

        self._model = daqp.Model()
        flag, _ = self._model.setup(np.ascontiguousarray(self.P), np.zeros(self.n), self._A_gen,
                                    bu, bl, self._sense.copy())
        if flag < 0:
            raise ValueError(f"daqp: set-up failed (exit flag {flag}): the Hessian must be "
                             "positive definite")
        settings: dict[str, Any] = {"iter_limit": self.max_iter}
        if self.time_limit_s > 0:
            settings["time_limit"] = self.time_limit_s
        self._model.settings = settings

    @staticmethod
    def warm_sense(y: np.ndarray, out: np.ndarray) -> np.ndarray:
        """DAQP's working set from the sign of the duals (its own rule for dual_start), into
        ``out``: sense bit 1 marks a row active, bit 2 its lower bound."""
        out[:] = 0
        out[y > 0] = 1
        out[y < 0] = 3
        return out

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        y = np.asarray(y, dtype=float)
        if y.shape != (self.m,):
            raise ValueError(f"daqp: y must have shape ({self.m},), got {y.shape}")
        if self.direct:
            from .daqp_capi import UPDATE_SENSE

            self.warm_sense(y, self._sense)
            self.workspace.update(UPDATE_SENSE)
        else:
            self._model.update(sense=self.warm_sense(y, np.zeros(self.m, dtype=np.intc)))

    def status_name(self, flag: int) -> str:
        """The shared status name of a DAQP exit flag."""
        name = self._FLAGS.get(flag)    # not .get's default: an f-string built every step
        return f"exitflag_{flag}" if name is None else name

    def solve(self, q, l, u) -> QPResult:
        if self.direct:
            from .daqp_capi import UPDATE_D, UPDATE_V

            w = self.workspace
            w.f[:] = q
            w.bupper[:] = u
            w.blower[:] = l
            w.update(UPDATE_V | UPDATE_D)
            flag, iterations = w.solve()
            # DAQP's duals already follow OSQP's sign convention. x and lam are the
            # workspace's own arrays: valid until the next solve, as QPResult says.
            return QPResult(flag in self._OPTIMAL, self.status_name(flag), iterations, w.x,
                            w.lam)
        self._model.update(f=q, bupper=u, blower=l)
        x, _, flag, info = self._model.solve()
        # Model.solve returns fresh copies of x and lam on every call: used as they are.
        return QPResult(flag in self._OPTIMAL, self.status_name(flag), info["iterations"], x,
                        info["lam"])


class OSQPBackend(QPBackend):
    """OSQP through `WarmQP` (set up once with fixed sparsity, warm-started, polished)."""

    name = "osqp"

    def __init__(self, P, A, l, u, **kw: Any) -> None:
        super().__init__(P, A, l, u, **kw)
        import osqp
        import scipy.sparse as sp

        from .warm_qp import WarmQP

        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        self._names = {int(v): k.removeprefix("OSQP_").lower()
                       for k, v in osqp.SolverStatus.__members__.items()}
        settings: dict[str, Any] = dict(
            verbose=False, warm_starting=True, polishing=True, max_iter=self.max_iter,
            eps_abs=self.eps_abs, eps_rel=self.eps_rel, check_termination=5,
            # rho adapted every 25 iterations rather than OSQP's default rule: fewer iterations
            # at the p99 on bench_mpc's trajectory (docs/notes/daqp-is-the-default-qp-backend.md).
            adaptive_rho=True, adaptive_rho_interval=25,
        )
        if self.time_limit_s > 0:
            settings["time_limit"] = self.time_limit_s
        self._qp = WarmQP(sp.triu(sp.csc_matrix(self.P), format="csc"), np.zeros(self.n),
                          sp.csc_matrix(self.A), np.array(l, dtype=float), np.array(u, dtype=float),
                          **settings)

    def warm_start(self, x, y) -> None:
        self._qp.warm_start(x=np.asarray(x, float), y=np.asarray(y, float))

    def solve(self, q, l, u) -> QPResult:
        res = self._qp.solve(q, l, u)   # OSQP_INFTY is 1e30, the same as QP_INFINITY
        status = int(res.status_val)
        # Only "solved" counts: OSQP also returns "solved inaccurate" for problems that are in
        # fact infeasible (seen on a torque reset outside the bounds).
        return QPResult(status == self._solved, self._names.get(status, str(status)),
                        int(res.iterations), res.x, res.y)


#: Back-end names accepted by ``MPCSettings.qp_backend``, and their classes.
BACKENDS: dict[str, type[QPBackend]] = {
    "daqp": DAQPBackend,
    "osqp": OSQPBackend,
}


def make_backend(name: str, P: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray,
                 **kw: Any) -> QPBackend:
    """Build the back-end ``name`` (one of `BACKENDS`) for the QP (P, A, l, u).

    Raises
    ------
    ValueError
        On an unknown name (listing the choices) or bad shapes.
    """
    if name not in BACKENDS:
        raise ValueError(f"qp_backend: unknown back-end {name!r}; choices: {sorted(BACKENDS)}")
    return BACKENDS[name](P, A, l, u, **kw)
