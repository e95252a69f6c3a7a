"""High-accuracy reference solution of the nonlinear model (to verify the fixed-step integrator).

scipy's implicit Radau IIA (order 5, adaptive) handles the stiff mesh modes; tolerances are set
tight enough that its own error is far below what the tests compare.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["simulate_reference"]


def simulate_reference(model, x0: np.ndarray, torque: Callable[[float], float] | float,
                       t_eval: np.ndarray, *, rtol: float = 1e-9, atol: float = 1e-11,
                       method: str = "Radau") -> np.ndarray:
    """Integrate the model from ``x0`` and return the states at ``t_eval``, shape (len, n_state).

    Parameters
    ----------
    model : FlexibleLinkModel
    x0 : (n_state,) initial state
    torque : float or callable t -> torque [N m]
        A piecewise-constant torque must change only at points of ``t_eval`` for a fair
        comparison with a zero-order-hold integrator; the solver is restarted at every point of
        ``t_eval`` so the discontinuities are hit exactly.
    t_eval : (k,) increasing times [s], starting at the initial time.
    """
    # Imported here, not at module level: flexlink_model's package import brings this module
    # into every node process, and scipy.integrate alone costs ~0.25 s of CPU per process start
    # (python -X importtime); only offline verification ever calls this function.
    from scipy.integrate import solve_ivp

    x0 = np.asarray(x0, dtype=float)
    t_eval = np.asarray(t_eval, dtype=float)
    if x0.shape != (model.n_state,):
        raise ValueError(f"x0 must have shape ({model.n_state},), got {x0.shape}")
    if t_eval.ndim != 1 or len(t_eval) < 2 or np.any(np.diff(t_eval) <= 0):
        raise ValueError("t_eval must be a 1-D increasing array of at least two times")
    torque_of = torque if callable(torque) else (lambda t, c=float(torque): c)
    out = np.empty((len(t_eval), model.n_state))
    out[0] = x0
    x = x0
    for k in range(len(t_eval) - 1):
        t0, t1 = t_eval[k], t_eval[k + 1]
        tau = float(torque_of(t0))  # held over [t0, t1): zero-order hold
        sol = solve_ivp(lambda t, y: model.state_derivative(y, tau), (t0, t1), x, method=method,
                        rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"reference integration failed at t = {t0}: {sol.message}")
        x = sol.y[:, -1]
        out[k + 1] = x
    return out
