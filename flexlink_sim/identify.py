"""Output-error identification of a link from recorded runs (ROS-free).

Given recordings (hub angle, the torque commanded to the drive, the strain) and a nominal link
whose geometry and mass per length are measured, :func:`identify` fits the parameters a ruler
and a scale cannot give: flexural stiffness EJ, Rayleigh alpha and beta, hub inertia, viscous
and Coulomb hub friction, torque gain and offset (optionally the tip mass, and the strain
gauge's gain and bias: see :func:`identify`). The model is the
nonlinear one, simulated with our integrator from rest at each recording's first angle under
the recorded commands (output error: the model's own outputs, never the measured ones, feed
its next step), and ``scipy.optimize.least_squares`` minimises the normalised errors of hub
angle and strain.

Why it converges: output error on a lightly damped link is not convex in EJ (a few percent off
and the simulated vibration slips a half period within its decay time). The start is therefore
not the nominal EJ but the one that puts the model's first bending mode where the strain's
spectrum (Welch) has its peak; from there the fit is local. It runs in two stages: each
recording's channels first weighted by their spread, then by their residual RMS at the first
optimum (see :func:`identify`).

Confidence intervals: from the Jacobian at the optimum, covariance s^2 (J^T J)^-1 with s^2 the
residual variance; 95 % = +-1.96 sigma. They assume white residuals and are optimistic when the
model error dominates the noise (report them as such).
"""
from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.optimize
import scipy.signal

from flexlink_model import FixedStepIntegrator, FlexibleLinkModel, LinkParameters
from flexlink_model.modes import hub_free_modes

from .identification import Recording

__all__ = ["FITTED", "OPTIONAL", "simulate_recording", "identify", "IdentificationResult", "nrmse",
           "strain_peaks"]

#: Fitted parameters: name -> (kind, scale). "log": fitted as log(value / start), positive;
#: "lin": fitted as (value - start) / scale, bounded below by the parameter's range.
FITTED = {
    "flexural_stiffness": ("log", None),
    "rayleigh_alpha": ("log", None),
    "rayleigh_beta": ("log", None),
    "hub_inertia": ("log", None),
    "hub_viscous_friction": ("lin", 0.01),
    "hub_coulomb_friction": ("lin", 0.01),
    "torque_gain": ("log", None),
    "torque_offset": ("lin", 0.05),
}
OPTIONAL = {"tip_mass": ("lin", 0.01)}


def simulate_recording(params: LinkParameters, rec: Recording, substeps: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Hub angle and strain (relative to the start) of ``params`` under ``rec``'s commands."""
    model = FlexibleLinkModel(params)
    dt = float(np.median(np.diff(rec.t)))
    integ = FixedStepIntegrator(model, dt / substeps)
    x = model.equilibrium(float(rec.position[0])).x
    strain_row = model.matrices.strain_row
    n = model.n_elastic
    strain0 = float(strain_row @ x[:n])
    limit = params.torque_limit
    torque = params.torque_gain * np.clip(rec.effort, -limit, limit) + params.torque_offset
    integ.reset(x, float(torque[0]))
    q, strain, _ = integ.run(x, torque, substeps, strain_row)
    s = strain - strain0
    return q, s


def nrmse(measured: np.ndarray, simulated: np.ndarray) -> float:
    """Normalised RMS error in %: 100 rms(sim - meas) / std(meas)."""
    spread = float(np.std(measured))
    return 100.0 * float(np.sqrt(np.mean((simulated - measured) ** 2))) / spread if spread > 0 else math.inf


def strain_peaks(rec: Recording, count: int = 3, f_min: float = 2.0) -> np.ndarray:
    """The ``count`` largest peaks [Hz] of the strain's Welch spectrum above ``f_min``, ascending,
    each refined by a parabola through the log-power of its three bins."""
    dt = float(np.median(np.diff(rec.t)))
    nper = min(len(rec.strain), 4096)
    f, pxx = scipy.signal.welch(rec.strain - np.mean(rec.strain), fs=1.0 / dt, nperseg=nper,
                                nfft=4 * nper)
    logp = np.log(pxx + 1e-300)
    idx, _ = scipy.signal.find_peaks(logp, prominence=2.0)
    idx = idx[f[idx] >= f_min]
    idx = idx[np.argsort(pxx[idx])[::-1][:count]]
    out = []
    for i in idx:
        if 0 < i < len(f) - 1:
            a, b, c = logp[i - 1], logp[i], logp[i + 1]
            shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
            out.append(f[i] + shift * (f[1] - f[0]))
        else:
            out.append(f[i])
    return np.sort(np.array(out))


@dataclass
class IdentificationResult:
    params: LinkParameters
    estimates: dict[str, dict]          # name -> value, sigma, ci95 low/high, start
    fit: list[dict]                     # per fitting recording: NRMSE % of q and strain
    validation: list[dict]              # per held-out recording
    modes: dict                         # measured strain peaks and the model's frequencies
    cost: float
    evaluations: int
    report: dict = field(default_factory=dict)
    #: name -> name -> correlation of the two estimates (from the Jacobian): near +-1, the
    #: recordings cannot tell the two apart.
    correlation: dict = field(default_factory=dict)
    #: (ratio, bias): the recorded strain is ratio * model strain + bias (1, 0 unless fitted).
    strain_output: tuple = (1.0, 0.0)


def _spectral_start(nominal: LinkParameters, recs: Sequence[Recording]) -> LinkParameters:
    """Scale EJ so the model's first hub-free bending mode sits at the strain spectrum's peak
    closest to it (frequencies scale as sqrt(EJ) at fixed mass and geometry)."""
    f_model = float(hub_free_modes(FlexibleLinkModel(nominal)).bending_hz[0])
    peaks = np.concatenate([strain_peaks(r, 4) for r in recs])
    near = peaks[(peaks > 0.6 * f_model) & (peaks < 1.6 * f_model)]
    if near.size == 0:
        return nominal
    f_meas = float(np.median(near))
    ratio = (f_meas / f_model) ** 2
    start = nominal
    for _ in range(3):   # the hub inertia makes the scaling not exactly sqrt: iterate
        start = start.replace(flexural_stiffness=start.flexural_stiffness * ratio,
                              young_modulus=start.young_modulus * ratio)
        f_model = float(hub_free_modes(FlexibleLinkModel(start)).bending_hz[0])
        ratio = (f_meas / f_model) ** 2
    return start


def identify(recordings: Sequence[Recording], nominal: LinkParameters, *,
             held_out: Sequence[Recording] = (), fit_tip_mass: bool = False,
             fit_strain_gauge: bool = False, reweight: bool = True,
             max_nfev: int = 60, verbose: int = 0) -> IdentificationResult:
    """Fit the link to ``recordings``; report the fit on them and on ``held_out``.

    ``max_nfev`` bounds each of the two stages (the second, ``reweight``, re-fits from the
    first's optimum with each channel of each recording weighted by its residual RMS there).

    With ``fit_strain_gauge`` the strain channel's calibration is fitted too: the recorded
    strain is the plant's volts divided by ``nominal.strain_gauge_gain``, so an amplifier whose
    true gain is g records ``(g / nominal gain) * strain + bias`` (bias: what the start-up
    zeroing left, in strain). ``strain_gauge_gain`` (estimate g, written to the link) and
    ``strain_bias`` (reported only: the plant takes the bias anew at each start) join the
    estimates; the geometry fixes how much strain a hub motion makes, so the scale is told
    apart from EJ by the hub angle.
    """
    if not recordings:
        raise ValueError("identify: at least one recording is needed")
    names = dict(FITTED)
    if fit_tip_mass:
        names.update(OPTIONAL)
    start = _spectral_start(nominal, recordings)
    start_dict = start.to_dict()
    keys = list(names)
    n_link = len(keys)
    # The strain map's two unknowns follow the link's in theta: log of the gain ratio, and
    # the bias in units of the recordings' strain spread.
    strain_scale = max(float(np.std(r.strain)) for r in recordings) or 1e-6
    if fit_strain_gauge:
        keys += ["strain_gauge_gain", "strain_bias"]

    def strain_map(theta: np.ndarray) -> tuple[float, float]:
        if not fit_strain_gauge:
            return 1.0, 0.0
        return math.exp(theta[n_link]), strain_scale * theta[n_link + 1]

    def to_params(theta: np.ndarray) -> LinkParameters:
        changes = {}
        if fit_strain_gauge:
            changes["strain_gauge_gain"] = start_dict["strain_gauge_gain"] * math.exp(theta[n_link])
        for th, key in zip(theta[:n_link], keys):
            kind, scale = names[key]
            if kind == "log":
                changes[key] = start_dict[key] * math.exp(th)
            else:
                changes[key] = max(0.0, start_dict[key] + scale * th) if key != "torque_offset" \
                    else start_dict[key] + scale * th
        if "flexural_stiffness" in changes:
            changes["young_modulus"] = (start_dict["young_modulus"] * changes["flexural_stiffness"]
                                        / start_dict["flexural_stiffness"])
        # plain floats: the link is written to YAML, which does not know numpy scalars
        return start.replace(**{k: float(v) for k, v in changes.items()})

    lower, upper = [], []
    for key in keys[:n_link]:
        kind, scale = names[key]
        if kind == "log":
            lower.append(-3.0)
            upper.append(3.0)
        elif key == "torque_offset":
            lower.append(-0.5 * nominal.torque_limit / scale)
            upper.append(0.5 * nominal.torque_limit / scale)
        else:
            lower.append(-start_dict[key] / scale)
            upper.append(0.5 * nominal.torque_limit / scale)
    if fit_strain_gauge:
        lower += [-1.0, -10.0]      # gain within a factor e; bias within 10 strain spreads
        upper += [1.0, 10.0]
    weights = [(1.0 / max(np.std(r.position), 1e-9), 1.0 / max(np.std(r.strain), 1e-12),
                1.0 / math.sqrt(len(r.t))) for r in recordings]

    def residuals(theta):
        try:
            p = to_params(theta)
        except ValueError:
            return np.full(sum(2 * len(r.t) for r in recordings), 1e3)
        ratio, bias = strain_map(theta)
        try:
            simulated = list(pool.map(lambda r: simulate_recording(p, r), recordings))
        except FloatingPointError:
            return np.full(sum(2 * len(rr.t) for rr in recordings), 1e3)
        out = []
        for r, (wq, ws, wn), (q, s) in zip(recordings, weights, simulated):
            out.append(wn * wq * (q - r.position))
            out.append(wn * ws * (ratio * s + bias - r.strain))
        return np.concatenate(out)

    theta0 = np.zeros(len(keys))
    # The recordings are simulated at the same time, one thread each (the integrator's loop
    # releases the GIL): the same numbers as one after the other, in a fraction of the time
    # on a multi-core machine.
    pool = ThreadPoolExecutor(max_workers=max(1, min(len(recordings), os.cpu_count() or 1)))
    try:
        # dogbox, not trf: the frictions start at 0, on their lower bound, and trf's scaling by
        # the distance to the bound freezes a variable that starts there (a short recording's fit
        # did not move from its start in 8 evaluations; dogbox converged in 6). On the long
        # identify preset both reach the same optimum.
        sol = scipy.optimize.least_squares(residuals, theta0, bounds=(lower, upper),
                                           method="dogbox", x_scale=1.0, diff_step=1e-4,
                                           max_nfev=max_nfev, verbose=verbose)
        if reweight:
            # Second stage, from the first optimum: each recording's channel weighted by its
            # residual RMS there (the noise it shows, as maximum likelihood weights it), not by
            # its spread. The first stage's spread weights converge from far (a start a few
            # percent off in EJ), but a free decay moves the hub a few encoder counts, so its own
            # spread is of the order of the quantisation, its quantisation error (a deterministic
            # function of the angle, not noise) outweighs the other recordings' hub motion, and
            # the friction came out biased (viscous -44 %; -11 % after this stage).
            p1, (ratio, bias) = to_params(sol.x), strain_map(sol.x)
            new_weights = []
            for r, (_, _, wn) in zip(recordings, weights):
                q, s = simulate_recording(p1, r)
                new_weights.append((1.0 / max(float(np.sqrt(np.mean((q - r.position) ** 2))), 1e-9),
                                    1.0 / max(float(np.sqrt(np.mean((ratio * s + bias - r.strain) ** 2))), 1e-12),
                                    wn))
            weights[:] = new_weights
            sol = scipy.optimize.least_squares(residuals, sol.x, bounds=(lower, upper),
                                               method="dogbox", x_scale=1.0, diff_step=1e-4,
                                               max_nfev=max_nfev, verbose=verbose)
    finally:
        pool.shutdown()
    best = to_params(sol.x)
    best_ratio, best_bias = strain_map(sol.x)
    m, n = sol.fun.size, len(keys)
    s2 = 2.0 * sol.cost / max(m - n, 1)
    try:
        cov = s2 * np.linalg.inv(sol.jac.T @ sol.jac)
    except np.linalg.LinAlgError:
        cov = np.full((n, n), np.nan)
    estimates = {}
    best_dict = {**best.to_dict(), "strain_bias": best_bias}
    starts = {**start_dict, "strain_bias": 0.0}
    nominals = {**nominal.to_dict(), "strain_bias": 0.0}
    kinds = {**names, "strain_gauge_gain": ("log", None), "strain_bias": ("lin", strain_scale)}
    for i, key in enumerate(keys):
        kind, scale = kinds[key]
        sd_theta = math.sqrt(cov[i, i]) if cov[i, i] >= 0 else math.nan
        value = best_dict[key]
        sigma = value * sd_theta if kind == "log" else scale * sd_theta
        estimates[key] = {"value": value, "sigma": sigma, "ci95": [value - 1.96 * sigma,
                                                                   value + 1.96 * sigma],
                          "start": starts[key], "nominal": nominals[key]}

    def scores(recs):
        out = []
        for r in recs:
            q, s = simulate_recording(best, r)
            out.append({"bag": r.meta.get("bag", r.meta.get("kind", "")),
                        "nrmse_q_pct": nrmse(r.position, q),
                        "nrmse_strain_pct": nrmse(r.strain, best_ratio * s + best_bias)})
        return out

    measured = sorted(set(np.round(np.concatenate([strain_peaks(r, 3) for r in recordings]), 2)))
    model_modes = hub_free_modes(FlexibleLinkModel(best)).bending_hz[:4]
    return IdentificationResult(best, estimates, scores(recordings), scores(held_out),
                                {"measured_strain_peaks_hz": [float(x) for x in measured],
                                 "model_hub_free_bending_hz": [float(x) for x in model_modes]},
                                float(sol.cost), int(sol.nfev),
                                correlation=_correlation(cov, keys),
                                strain_output=(best_ratio, best_bias))


def _correlation(cov: np.ndarray, keys: Sequence[str]) -> dict:
    """``{a: {b: corr}}`` of an (n, n) covariance over ``keys`` (NaN where a variance is not
    positive)."""
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (len(keys), len(keys)):
        raise ValueError(f"covariance of shape {cov.shape} for {len(keys)} parameters")
    sd = np.sqrt(np.where(np.diag(cov) > 0, np.diag(cov), np.nan))
    corr = cov / np.outer(sd, sd)
    return {a: {b: float(corr[i, j]) for j, b in enumerate(keys)} for i, a in enumerate(keys)}
