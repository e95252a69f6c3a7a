"""Linear robustness analysis of a controller + observer on a plant that differs from its model.

With no constraint active, the incremental MPC's move is a fixed linear gain on its augmented
state (the unconstrained optimum, `IncrementalMPC.unconstrained_gain`), and the stationary Kalman
observer is a fixed linear filter: together they are one discrete LTI controller from the
measured hub angle to the torque command. The LQ with integral action is one too. Closing it
around the linearisation of a *plant* link (which need not be the link the controller was built
on) gives, with no simulation:

- the closed-loop eigenvalues of plant + observer + controller: stable or not, the spectral
  radius, the least-damped mode and its frequency;
- the classical gain and phase margins and the (balanced) disk margin of the loop broken at the
  plant input, the torque;
- the worst case of these over an uncertainty set of plant links (its corners and random draws),
  with the controller's model held at its nominal link.

The controller is written in deviations from the operating point (set-point terms do not enter
stability). Its state is ``c(k) = [s(k-1|k-1); u(k-1)]`` (the observer's last estimate and the
last command) for the MPC, plus the integral ``w`` for the LQ; at sample k it takes the angle
``y(k)``, predicts, corrects (eq. 17), and computes ``u(k)``, which is applied over the next
period (no computation delay, as in the offline loop). The sign convention for the loop:
``u = K(z) y`` (positive feedback), so the loop transfer function is ``L(z) = -K(z) P(z)`` and the
closed loop is stable when ``1 + L`` has no zero outside the unit circle.

What this cannot see (docs/control.md, "Linear robustness check"): the torque and rate limits,
the output constraints and the soft-constraint slacks (an active constraint makes the MPC
nonlinear), the encoder's quantisation, the Coulomb friction, the change of the linearisation
with the hub angle, and the strain noise. It is exact for small motions about the operating
point with no bound active, which is where a limit cycle starts.
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.optimize

from .kalman import observer_model
from .plant_matrices import plant_matrices

__all__ = ["DiscreteSystem", "mpc_controller", "lq_controller", "plant_system", "closed_loop",
           "loop_response", "analyze_loop", "LoopAnalysis", "frequency_grid", "controller_system",
           "link_plant"]


@dataclass(frozen=True)
class DiscreteSystem:
    """x(k+1) = A x(k) + B y(k), output C x(k) + D y(k), sampled every ``Ts`` [s] (SISO).

    Attributes
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n,)
    C : ndarray, shape (n,)
    D : float
    Ts : float
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    Ts: float

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=float)
        n = A.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
        for name in ("B", "C"):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (n,):
                raise ValueError(f"{name}: expected shape ({n},), got {v.shape}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "D", float(self.D))
        if not (math.isfinite(self.Ts) and self.Ts > 0):
            raise ValueError(f"Ts: expected a sample time > 0 [s], got {self.Ts}")

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def response(self, omega: np.ndarray) -> np.ndarray:
        """Frequency response at ``omega`` [rad/s] (shape (m,) complex)."""
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        z = np.exp(1j * omega * self.Ts)
        modal = self._modal()
        if modal is not None:
            lam, cv, wb = modal
            return (cv * wb) @ (1.0 / (z[None, :] - lam[:, None])) + self.D
        # A badly conditioned eigenbasis: (zI - A)^-1 B by a batched solve (n is a few dozen).
        M = z[:, None, None] * np.eye(self.n)[None] - self.A[None]
        x = np.linalg.solve(M, np.broadcast_to(self.B.astype(complex), (z.size, self.n))[..., None])
        return x[..., 0] @ self.C + self.D

    def _modal(self):
        """(eigenvalues, C V, V^-1 B) when A's eigenbasis is well conditioned, else None; the
        response is then a sum of first-order terms, O(n) per frequency (cached)."""
        cache = self.__dict__.get("_modal_cache")
        if cache is None:
            lam, V = np.linalg.eig(self.A)
            ok = np.linalg.cond(V) < 1e8
            cache = (lam, self.C @ V, np.linalg.solve(V, self.B.astype(complex))) if ok else False
            object.__setattr__(self, "_modal_cache", cache)
        return cache or None


def _observer_matrices(observer) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, N, L) of the observer's predict-correct in deviations: s(k|k) = M s(k-1|k-1) +
    N u(k-1) + L y(k)."""
    F, G, H, _, _ = observer_model(observer.plant, observer.settings)
    L = np.asarray(observer.gain, dtype=float)
    ILH = np.eye(F.shape[0]) - np.outer(L, H)
    return ILH @ F, ILH @ G, L


def mpc_controller(observer, mpc) -> DiscreteSystem:
    """The unconstrained incremental MPC with its Kalman observer as one LTI controller.

    Parameters
    ----------
    observer : KalmanObserver
    mpc : IncrementalMPC
        Built on the same linear model as ``observer`` (same number of plant states).

    Returns
    -------
    DiscreteSystem
        From the measured hub angle deviation [rad] to the torque command deviation [N m];
        state ``[s(k-1|k-1); u(k-1)]``.
    """
    M, N, L = _observer_matrices(observer)
    na, n = M.shape[0], mpc.n_state
    if observer.n_state != n:
        raise ValueError(f"observer ({observer.n_state} plant states) and MPC ({n}) are not "
                         "built on the same model")
    k_x = mpc.unconstrained_gain          # first move's gain on xi = [dx; y]
    C = mpc.plant.C
    E = np.zeros((n, na))
    E[:, :n] = np.eye(n)
    # dz = k_dx (s_now - s_prev)[:n] + k_y C s_now[:n] = a s_now - b s_prev
    b = k_x[:n] @ E
    a = b + k_x[n:] @ C @ E
    out_c = np.concatenate([a @ M - b, [1.0 + a @ N]])
    A = np.zeros((na + 1, na + 1))
    A[:na, :na] = M
    A[:na, na] = N
    A[na] = out_c
    B = np.concatenate([L, [a @ L]])
    return DiscreteSystem(A, B, out_c, float(a @ L), observer.plant.Ts or mpc.plant.Ts)


def lq_controller(observer, lq) -> DiscreteSystem:
    """The LQ with integral action (no saturation) with its Kalman observer as one LTI controller.

    ``u(k) = -K_x s(k|k)[:n] - K_w w(k)``, ``w(k+1) = w(k) - Ts c_q s(k|k)[:n]`` (the set-point
    enters as a constant and drops out). State ``[s(k-1|k-1); u(k-1); w(k)]``.
    """
    M, N, L = _observer_matrices(observer)
    na, n = M.shape[0], lq.n_state
    if observer.n_state != n:
        raise ValueError(f"observer ({observer.n_state} plant states) and LQ ({n}) are not "
                         "built on the same model")
    Ts = lq.plant.Ts
    k_x = np.zeros(na)
    k_x[:n] = lq.K[0, :n]
    k_w = float(lq.K[0, n])
    cq = np.zeros(na)
    cq[:n] = lq.plant.q_row
    # s_now = M s_prev + N u_prev + L y; u = -k_x s_now - k_w w; w+ = w - Ts cq s_now
    A = np.zeros((na + 2, na + 2))
    A[:na, :na] = M
    A[:na, na] = N
    A[na, :na] = -k_x @ M
    A[na, na] = -k_x @ N
    A[na, na + 1] = -k_w
    A[na + 1, :na] = -Ts * cq @ M
    A[na + 1, na] = -Ts * cq @ N
    A[na + 1, na + 1] = 1.0
    B = np.concatenate([L, [-k_x @ L, -Ts * cq @ L]])
    C = A[na].copy()
    return DiscreteSystem(A, B, C, float(-k_x @ L), Ts)


def plant_system(dlin: Any, torque_gain: float = 1.0) -> DiscreteSystem:
    """The plant from the torque command [N m] to the measured hub angle [rad], in deviations.

    Parameters
    ----------
    dlin : DiscreteLinearModel
        The plant link's discretised linearisation (``model.linearize(q).discretize(Ts)``).
    torque_gain : float
        The drive's calibration gain (``LinkParameters.torque_gain``): the hub receives this
        times the command, which the linearisation leaves out.
    """
    p = plant_matrices(dlin)
    if p.Ts is None:
        raise ValueError("plant: the linear model needs its sample time Ts")
    return DiscreteSystem(p.A, p.B * float(torque_gain), p.q_row, 0.0, p.Ts)


def closed_loop(plant: DiscreteSystem, controller: DiscreteSystem) -> np.ndarray:
    """Closed-loop state matrix of ``u = K y`` around ``y = P u`` (plant without feedthrough),
    state ``[x_plant; x_controller]``."""
    if not math.isclose(plant.Ts, controller.Ts, rel_tol=1e-9):
        raise ValueError(f"plant Ts {plant.Ts} and controller Ts {controller.Ts} differ")
    if plant.D != 0.0:
        raise ValueError("closed_loop: the plant must have no direct feedthrough")
    n, m = plant.n, controller.n
    A = np.zeros((n + m, n + m))
    A[:n, :n] = plant.A + controller.D * np.outer(plant.B, plant.C)
    A[:n, n:] = np.outer(plant.B, controller.C)
    A[n:, :n] = np.outer(controller.B, plant.C)
    A[n:, n:] = controller.A
    return A


def loop_response(plant: DiscreteSystem, controller: DiscreteSystem,
                  omega: np.ndarray) -> np.ndarray:
    """L(e^{j omega Ts}) = -K P, the loop broken at the plant input (negative-feedback form)."""
    return -controller.response(omega) * plant.response(omega)


def frequency_grid(plant: DiscreteSystem, controller: DiscreteSystem,
                   points: int = 3000) -> np.ndarray:
    """Frequencies [rad/s] up to Nyquist: a log grid plus a fine grid around every lightly
    damped open-loop pole, where |L| and its phase change fastest (a resonance of the 1.2 %
    damped third mode is ~2 Hz wide at 86 Hz: a log grid alone steps over it)."""
    Ts = plant.Ts
    nyq = math.pi / Ts
    grid = [np.logspace(math.log10(nyq) - 5.0, math.log10(nyq), points)]
    for A in (plant.A, controller.A):
        for lam in np.linalg.eigvals(A):
            theta = abs(cmath.phase(lam))
            if theta <= 0 or theta >= math.pi:
                continue
            w0 = theta / Ts
            # half-power half-width of the resonance in continuous time: |Re s|
            sigma = max(abs(math.log(max(abs(lam), 1e-300))) / Ts, 1e-6 * w0)
            grid.append(w0 + sigma * np.linspace(-20.0, 20.0, 201))
    omega = np.concatenate(grid)
    return np.unique(omega[(omega > 0) & (omega < nyq)])


@dataclass
class LoopAnalysis:
    """Result of :func:`analyze_loop` (angles in degrees, frequencies in Hz).

    Attributes
    ----------
    stable : bool
        Every closed-loop eigenvalue strictly inside the unit circle.
    spectral_radius : float
        Largest closed-loop eigenvalue magnitude.
    least_damped_hz, least_damped_ratio : float
        Frequency and damping ratio of the closed-loop mode with the smallest damping ratio
        (the continuous-time equivalent s = ln(lambda) / Ts).
    gain_margin_upper, gain_margin_lower : float or None
        Factors on the loop gain that reach instability: the smallest one above 1 and the
        largest one below 1 (None: no phase crossover on that side). Only meaningful when stable.
    gain_margin_upper_hz, gain_margin_lower_hz : float or None
        Where they occur.
    phase_margin_deg : float or None
        Smallest phase margin over the gain crossovers (None: |L| never crosses 1).
    phase_margin_hz : float or None
    disk_margin : float
        Balanced disk margin alpha = min over omega of 2 |1 + L| / |1 - L| (0 when unstable).
    disk_gain_margin : float
        The gain factor range [1/g, g] it guarantees (g = (2 + alpha) / (2 - alpha), inf if
        alpha >= 2; None in `to_dict`).
    disk_phase_margin_deg : float
        The simultaneous phase variation it guarantees, 2 atan(alpha / 2).
    disk_margin_hz : float
        Frequency of the worst point.
    """

    stable: bool
    spectral_radius: float
    least_damped_hz: float
    least_damped_ratio: float
    gain_margin_upper: float | None
    gain_margin_upper_hz: float | None
    gain_margin_lower: float | None
    gain_margin_lower_hz: float | None
    phase_margin_deg: float | None
    phase_margin_hz: float | None
    disk_margin: float
    disk_gain_margin: float
    disk_phase_margin_deg: float
    disk_margin_hz: float
    eigenvalues: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    @property
    def margins_positive(self) -> bool:
        """Stable with a disk margin > 0 (then every classical margin is positive too)."""
        return self.stable and self.disk_margin > 0.0

    def to_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k != "eigenvalues"}
        out["margins_positive"] = self.margins_positive
        # JSON has no inf: an unbounded disk gain margin (alpha >= 2) is written as None.
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in out.items()}


def _mode(lam: complex, Ts: float) -> tuple[float, float]:
    """(frequency [Hz], damping ratio) of a discrete eigenvalue."""
    if abs(lam) == 0:
        return 0.0, 1.0
    s = cmath.log(lam) / Ts
    wn = abs(s)
    return abs(s.imag) / (2 * math.pi), (-s.real / wn if wn > 0 else 1.0)


def _refine_roots(f, omega: np.ndarray, values: np.ndarray) -> list[float]:
    """Roots of the real function ``f`` between grid points where ``values`` changes sign."""
    roots = []
    for i in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0):
        try:
            roots.append(scipy.optimize.brentq(f, omega[i], omega[i + 1], xtol=1e-10, rtol=1e-12))
        except ValueError:
            continue
    return roots


def analyze_loop(plant: DiscreteSystem, controller: DiscreteSystem,
                 omega: np.ndarray | None = None) -> LoopAnalysis:
    """Closed-loop eigenvalues and the margins at the plant input (module docstring).

    Parameters
    ----------
    plant : DiscreteSystem
        `plant_system` of the plant link.
    controller : DiscreteSystem
        `mpc_controller` or `lq_controller` (built on the model link).
    omega : ndarray, optional
        Frequency grid [rad/s] for the margins; default `frequency_grid`. Crossovers found on it
        are refined by root finding, the disk margin's minimum by a bounded 1-D search.
    """
    Ts = plant.Ts
    eig = np.linalg.eigvals(closed_loop(plant, controller))
    radius = float(np.max(np.abs(eig)))
    modes = [_mode(complex(lam), Ts) for lam in eig]
    worst = min(range(len(modes)), key=lambda i: modes[i][1])
    omega = frequency_grid(plant, controller) if omega is None else np.asarray(omega, dtype=float)

    def L(w):
        return complex(loop_response(plant, controller, np.array([w]))[0])

    Lw = loop_response(plant, controller, omega)
    # Phase crossovers: Im L = 0 with Re L < 0 -> the gain factor 1/|L| reaches -1.
    upper = lower = None
    for w in _refine_roots(lambda w: L(w).imag, omega, Lw.imag):
        v = L(w)
        if v.real >= 0:
            continue
        g = 1.0 / abs(v)
        if g > 1 and (upper is None or g < upper[0]):
            upper = (g, w)
        if g < 1 and (lower is None or g > lower[0]):
            lower = (g, w)
    # Gain crossovers: |L| = 1.
    pm = None
    for w in _refine_roots(lambda w: abs(L(w)) - 1.0, omega, np.abs(Lw) - 1.0):
        phase = math.degrees(cmath.phase(L(w)))          # in (-180, 180]
        margin = 180.0 - abs(phase)                      # distance from -180
        if pm is None or margin < pm[0]:
            pm = (margin, w)
    # Balanced disk margin: min 2 |1 + L| / |1 - L|.
    dm_curve = 2.0 * np.abs(1.0 + Lw) / np.abs(1.0 - Lw)
    i = int(np.argmin(dm_curve))
    lo, hi = omega[max(i - 1, 0)], omega[min(i + 1, omega.size - 1)]
    dm, w_dm = float(dm_curve[i]), float(omega[i])
    if hi > lo:
        res = scipy.optimize.minimize_scalar(
            lambda w: 2.0 * abs(1.0 + L(w)) / abs(1.0 - L(w)), bounds=(lo, hi), method="bounded",
            options={"xatol": 1e-9 * hi})
        if res.fun < dm:
            dm, w_dm = float(res.fun), float(res.x)
    stable = radius < 1.0
    if not stable:
        dm = 0.0
    dgm = (2.0 + dm) / (2.0 - dm) if dm < 2.0 else math.inf
    dpm = math.degrees(2.0 * math.atan(dm / 2.0))
    hz = 1.0 / (2 * math.pi)
    return LoopAnalysis(
        stable=stable, spectral_radius=radius, least_damped_hz=modes[worst][0],
        least_damped_ratio=modes[worst][1],
        gain_margin_upper=None if upper is None else upper[0],
        gain_margin_upper_hz=None if upper is None else upper[1] * hz,
        gain_margin_lower=None if lower is None else lower[0],
        gain_margin_lower_hz=None if lower is None else lower[1] * hz,
        phase_margin_deg=None if pm is None else pm[0],
        phase_margin_hz=None if pm is None else pm[1] * hz,
        disk_margin=dm, disk_gain_margin=dgm, disk_phase_margin_deg=dpm,
        disk_margin_hz=w_dm * hz, eigenvalues=eig)


#: The controllers with a linear form here (the check needs it).
LINEAR_FORMS = ("mpc", "lq")


def controller_system(controller: str, model, settings=None, kalman_settings=None,
                      period: float = 1e-3, linearization_angle: float = 0.0) -> DiscreteSystem:
    """The LTI controller (stationary Kalman observer + ``controller``) as the nodes build it.

    Parameters
    ----------
    controller : {"mpc", "lq"}
    model : FlexibleLinkModel
        The model the observer and controller are built on.
    settings, kalman_settings : preset name, path, mapping or settings object, optional
        As `flexlink_control.construction.load_controller_settings` (None: the defaults).
    period : float
        Control period [s].
    linearization_angle : float
        Angle [rad] of the linearisation both are built on.
    """
    from . import construction
    makers = {"mpc": mpc_controller, "lq": lq_controller}
    if controller not in LINEAR_FORMS:
        raise ValueError(f"controller: expected one of {sorted(LINEAR_FORMS)}, got {controller!r}")
    dlin = model.linearize(linearization_angle).discretize(period)
    observer = construction.build_estimator("kalman", model, kalman_settings, period, dlin=dlin)
    ctrl = construction.build_controller(controller, model, settings, period, dlin=dlin)
    return makers[controller](observer, ctrl)


def link_plant(params, period: float = 1e-3, angle: float = 0.0) -> DiscreteSystem:
    """`plant_system` of a link (``LinkParameters``) linearised at hub angle ``angle`` [rad]."""
    from flexlink_model import FlexibleLinkModel
    model = FlexibleLinkModel(params)
    return plant_system(model.linearize(angle).discretize(period), params.torque_gain)
