"""Modal truncation of a discrete linear model: the prediction model of a reduced-order MPC.

A controller can only act well on the modes it predicts with the right phase. The higher modes of
a flexible link are the ones a few per cent of stiffness or hub-inertia error shifts most (the
third free-hub mode of the paper's rod moves from 91 to 86 Hz for EJ -5 %, Jh +10 %): predicting
them makes the MPC push on them, and with the wrong phase it pumps energy into them. Truncating
them from the *prediction* model (the observer keeps the full model) leaves them alone.

The truncation keeps the modes whose natural frequency (of the continuous-time equivalent
s = ln(lambda) / Ts) is at most ``max_frequency_hz``, in a real basis: one column per real
eigenvalue, the real and imaginary parts of the eigenvector for each complex pair. The kept
subspace is invariant under A, so the reduced model is exact for the kept modes; the truncated
modes' static contribution to the outputs is lost (the incremental MPC re-measures y every step,
so it gives no steady-state error).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["modal_truncation", "natural_frequencies_hz"]


def natural_frequencies_hz(A: np.ndarray, Ts: float) -> np.ndarray:
    """Natural frequency [Hz] of each eigenvalue of the discrete ``A`` (order of ``eigvals``)."""
    lam = np.linalg.eigvals(np.asarray(A, dtype=float)).astype(complex)
    with np.errstate(divide="ignore"):
        s = np.log(lam) / Ts
    return np.where(np.isfinite(s), np.abs(s), np.inf) / (2.0 * math.pi)


def modal_truncation(A, B, C, Ts: float, max_frequency_hz: float):
    """The modes of ``x(k+1) = A x + B u, y = C x`` up to ``max_frequency_hz``, in a real basis.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n,)
    C : array_like, shape (p, n)
    Ts : float
        Sample time [s].
    max_frequency_hz : float
        Largest natural frequency kept [Hz], > 0.

    Returns
    -------
    A_r : ndarray, shape (r, r)
    B_r : ndarray, shape (r,)
    C_r : ndarray, shape (p, r)
    W : ndarray, shape (r, n)
        Projection of a full state on the kept modes' coordinates (``x_r = W x``); ``W T = I``
        with ``T`` the kept basis, and ``A_r = W A T``.

    Raises
    ------
    ValueError
        No mode is at or below ``max_frequency_hz``, or the eigenvector basis is singular (a
        defective A: the model cannot be split into modes).
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n)
    C = np.asarray(C, dtype=float)
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"C: expected shape (p, {n}), got {C.shape}")
    if not (math.isfinite(max_frequency_hz) and max_frequency_hz > 0):
        raise ValueError(f"max_frequency_hz: expected a frequency > 0 [Hz], got {max_frequency_hz}")
    lam, V = np.linalg.eig(A)
    with np.errstate(divide="ignore"):
        s = np.log(lam.astype(complex)) / Ts
    freq = np.where(np.isfinite(s), np.abs(s), np.inf) / (2.0 * math.pi)
    kept, rest = [], []
    for i in np.argsort(freq):
        if lam[i].imag < 0:                    # the conjugate's columns are added with it
            continue
        v = V[:, i]
        cols = [v.real] if lam[i].imag == 0 else [v.real, v.imag]
        (kept if freq[i] <= max_frequency_hz else rest).extend(cols)
    if not kept:
        raise ValueError(f"max_frequency_hz = {max_frequency_hz} Hz keeps no mode: the slowest "
                         f"is at {float(np.min(freq)):.3g} Hz")
    T = np.column_stack(kept + rest)
    if T.shape != (n, n) or np.linalg.cond(T) > 1e12:
        raise ValueError("modal_truncation: the eigenvectors of A do not form a basis "
                         "(defective A)")
    r = len(kept)
    W = np.linalg.inv(T)[:r]
    T_r = T[:, :r]
    return W @ A @ T_r, W @ B, C @ T_r, W
