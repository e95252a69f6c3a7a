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
spectrum (Welch) has its peak, and the frictions where a coarse scan of the runs puts them
(:func:`_friction_start`); from there the fit is local. The hub angle is compared as the
encoder reads it: first by its distance to the count's middle, in the second stage only by
how far it lies outside the count read (:func:`outside_count`). It runs in two stages: each
recording's channels first weighted by their spread, then by their residual RMS at the first
optimum (see :func:`identify`).

Confidence intervals: the block sandwich covariance at the optimum (:func:`_covariance`): the
Jacobian's rows summed with their residuals over blocks of :data:`BLOCK_S`, so the residuals'
own size and correlation (quantisation, the drive's burst, model error) set the width, not an
assumed white noise. Their coverage on synthetic rigs is measured by
``tools/identification_coverage.py`` (docs/identification-uncertainty.md). The white-noise
interval s^2 (J^T J)^-1 of earlier versions is reported beside them (``ci95_white``): it covered
none of 16 true values in the study that prompted the change.

Quality gates (:func:`quality_gates`): NRMSE thresholds, estimates on a bound, convergence, and
a stiffness or drive gain the measured file contradicts.
"""
from __future__ import annotations

import dataclasses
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

from .identification import HoldController, Recording

__all__ = ["FITTED", "OPTIONAL", "simulate_recording", "identify", "IdentificationResult", "nrmse",
           "strain_peaks", "strain_spectrum", "sensor_noise", "score", "merged_peaks",
           "spectrum_check", "held_modes", "encoder_reading", "outside_count", "QualityThresholds",
           "quality_gates", "decisive_geometry", "BLOCK_S",
           "CORRELATION_WARN"]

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


def simulate_recording(params: LinkParameters, rec: Recording, substeps: int = 2,
                       q0: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Hub angle and strain (relative to the start) of ``params`` under ``rec``'s commands,
    from rest at ``q0`` [rad] (default: the first recorded angle)."""
    model = FlexibleLinkModel(params)
    dt = float(np.median(np.diff(rec.t)))
    integ = FixedStepIntegrator(model, dt / substeps)
    x = model.equilibrium(float(rec.position[0]) if q0 is None else float(q0)).x
    strain_row = model.matrices.strain_row
    n = model.n_elastic
    strain0 = float(strain_row @ x[:n])
    limit = params.torque_limit
    torque = params.torque_gain * np.clip(rec.effort, -limit, limit) + params.torque_offset
    integ.reset(x, float(torque[0]))
    q, strain, _ = integ.run(x, torque, substeps, strain_row)
    s = strain - strain0
    return q, s


def encoder_reading(angle: np.ndarray, resolution: float) -> np.ndarray:
    """What an incremental encoder of ``resolution`` [rad/count] reads, on average, at the true
    ``angle`` [rad]: a count c means an angle between its edges c and c + 1, so the reading
    c * resolution lies half a count below the angle on average. The fit compares this, not the
    angle itself: without it the frictions and the offset bent to follow the half count (on
    random_rig 2026, frictions started right: viscous -15 %, torque offset 2 mN m low, and the
    hub residual at the truth three times the one at that estimate)."""
    return angle - 0.5 * resolution


def outside_count(reading_error: np.ndarray, resolution: float) -> np.ndarray:
    """How far [rad] a simulated angle lies outside the encoder count that was read, from
    ``reading_error`` = :func:`encoder_reading` of the angle minus the reading: 0 inside the
    count (|error| <= half a count), else the distance to its nearer edge, signed.

    The hub residual of the fit's second stage (the first, from far, uses the smooth
    ``reading_error`` itself: see :func:`identify`). A count says only that the angle is between its two edges, so every
    angle inside fits it equally well; the half-count mean of :func:`encoder_reading` holds for a
    hub that moves through many counts, not for one at rest, whose reading error is one constant
    anywhere in +-half a count. Compared with the mean, a free decay's resting hub weighed as
    much as the chirp's motion: the fit bent damping and viscous friction to place the resting
    hub (heavier-hub rig: alpha -4.5 %, beta +6.5 %, viscous +48 %; friction rig: viscous
    -10 %), and the truth's residual was 1.6 times the estimate's. Against the count's edges the
    truth fits every sample exactly, so only motion that leaves a count informs the fit."""
    return reading_error - np.clip(reading_error, -0.5 * resolution, 0.5 * resolution)


def nrmse(measured: np.ndarray, simulated: np.ndarray) -> float:
    """Normalised RMS error in %: 100 rms(sim - meas) / std(meas)."""
    spread = float(np.std(measured))
    return 100.0 * float(np.sqrt(np.mean((simulated - measured) ** 2))) / spread if spread > 0 else math.inf


#: The spectrum check's rules: a peak counts when it stands PEAK_PROMINENCE_DB above the
#: spectrum around it (10 dB: ten times the power, far above the scatter of a Welch estimate
#: with 8 or more averaged segments, about +-2 dB), and peaks closer than PEAK_MERGE (relative
#: frequency) are one (the sidelobes of a damped mode, a mode seen in two recordings).
PEAK_PROMINENCE_DB = 10.0
PEAK_MERGE = 0.08
#: A model mode is matched to a measured peak within this relative distance.
MODE_MATCH = 0.15


def encoder_step(rec: Recording) -> float:
    """The hub angle's smallest step in ``rec`` [rad]: the encoder's resolution, from the data
    alone (0 for a hub that never moved)."""
    steps = np.diff(np.unique(rec.position))
    return float(steps.min()) if steps.size else 0.0


def sensor_noise(rec: Recording) -> tuple[float, float]:
    """RMS of what the sensors add to ``rec``, estimated from the data alone: the hub angle's
    quantisation (its smallest step over sqrt 12) and the strain's white noise (the spread of
    its second difference, over sqrt 6, which a vibration below a tenth of the sample rate
    barely reaches)."""
    q_noise = encoder_step(rec) / math.sqrt(12.0)
    s_noise = float(np.std(np.diff(rec.strain, 2))) / math.sqrt(6.0) if len(rec.strain) > 2 else 0.0
    return q_noise, s_noise


def score(rec: Recording, q: np.ndarray, s: np.ndarray) -> dict:
    """NRMSE of a simulated hub angle ``q`` and strain ``s`` against ``rec``: as measured
    (``nrmse_q_pct``, ``nrmse_strain_pct``) and beyond the sensors (``..._model_pct``, the
    error the model makes: the hub angle's RMS outside the count read, :func:`outside_count`;
    the strain's sqrt(max(mse - noise^2, 0)); each over the measured std). A free decay moves
    the hub a few encoder counts, so its raw NRMSE is mostly quantisation."""
    out = {"bag": _label(rec)}
    s_noise = sensor_noise(rec)[1]
    for name, meas, sim in (("q", rec.position, q), ("strain", rec.strain, s)):
        mse = float(np.mean((sim - meas) ** 2))
        spread = float(np.std(meas))
        if name == "q":
            # beyond the count read (:func:`outside_count`): a resting hub's reading error is a
            # constant up to half a count, which the noise's variance does not remove
            beyond = float(np.mean(outside_count(sim - meas, encoder_step(rec)) ** 2))
        else:
            beyond = max(mse - s_noise ** 2, 0.0)
        out[f"nrmse_{name}_pct"] = 100.0 * math.sqrt(mse) / spread if spread > 0 else math.inf
        out[f"nrmse_{name}_model_pct"] = (100.0 * math.sqrt(beyond) / spread
                                          if spread > 0 else math.inf)
    return out


def strain_spectrum(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Welch power spectral density of ``rec``'s strain: (frequencies [Hz], PSD [1/Hz])."""
    dt = float(np.median(np.diff(rec.t)))
    nper = min(len(rec.strain), 2048)
    return scipy.signal.welch(rec.strain - np.mean(rec.strain), fs=1.0 / dt, nperseg=nper,
                              nfft=4 * nper)


def strain_peaks(rec: Recording, count: int = 6, f_min: float = 2.0) -> np.ndarray:
    """Resonance peaks [Hz] of the strain's Welch spectrum above ``f_min``, ascending: at most
    ``count`` (the strongest), each at least :data:`PEAK_PROMINENCE_DB` above its
    surroundings, peaks within :data:`PEAK_MERGE` of a stronger one dropped, each refined by a
    parabola through the log-power of its three bins."""
    f, pxx = strain_spectrum(rec)
    logp = np.log(pxx + 1e-300)
    idx, props = scipy.signal.find_peaks(logp, prominence=PEAK_PROMINENCE_DB / 10 * math.log(10))
    keep = f[idx] >= f_min
    idx, prom = idx[keep], props["prominences"][keep]
    chosen: list[int] = []
    for i in idx[np.argsort(prom)[::-1]]:          # the most prominent first
        if all(abs(f[i] - f[j]) > PEAK_MERGE * f[j] for j in chosen):
            chosen.append(int(i))
        if len(chosen) == count:
            break
    out = []
    for i in chosen:
        if 0 < i < len(f) - 1:
            a, b, c = logp[i - 1], logp[i], logp[i + 1]
            shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
            out.append(f[i] + shift * (f[1] - f[0]))
        else:
            out.append(f[i])
    return np.sort(np.array(out))


def merged_peaks(recs: Sequence[Recording]) -> list[dict]:
    """The peaks of every recording (:func:`strain_peaks`) merged across recordings: one entry
    per cluster within :data:`PEAK_MERGE`, its median frequency and how many recordings show it."""
    found = sorted(float(x) for r in recs for x in strain_peaks(r))
    clusters: list[list[float]] = []
    for x in found:
        if clusters and x - clusters[-1][0] <= PEAK_MERGE * clusters[-1][0]:
            clusters[-1].append(x)
        else:
            clusters.append([x])
    return [{"hz": float(np.median(c)), "recordings": len(c)} for c in clusters]


def held_modes(params: LinkParameters, q_op: float, dt: float, count: int = 4) -> list[float]:
    """Damped frequencies [Hz] of the lightly damped (damping ratio < 0.3) modes above 2 Hz of the
    link with the identification's PD hold closed around it at ``q_op`` [rad], sampled at
    ``dt``: what the strain spectrum of an identification run shows. The hold acts on the hub,
    so on a link whose hub inertia is small its modes sit well away from the hub-free ones."""
    model = FlexibleLinkModel(params)
    lin = model.linearize(q_op).discretize(dt)
    hold = HoldController(model, q_op, dt=dt)
    gain = np.zeros(lin.A.shape[0])
    gain[model.q_index], gain[-1] = hold.kp, hold.kd
    z = np.linalg.eigvals(lin.A - np.outer(lin.B[:, 0], gain))
    z = z[np.imag(z) > 0]
    s = np.log(z) / dt
    zeta = -np.real(s) / np.abs(s)
    # the damped frequency, at which a tap rings (the hold's damping on a light hub gives the
    # modes zeta ~ 0.1-0.2, and the spectrum's broad peak sits within a few % of it)
    hz = np.imag(s) / (2 * math.pi)
    keep = np.sort(hz[(zeta < 0.3) & (hz > 2.0)])
    return [float(x) for x in keep[:count]]


def spectrum_check(recs: Sequence[Recording], params: LinkParameters, n_modes: int = 4) -> dict:
    """The strain's peaks beside the model's modes.

    Returns ``measured_strain_peaks_hz`` (merged, :func:`merged_peaks`), ``model_held_hz``
    (the first ``n_modes`` with the hold of the first recording's angle, :func:`held_modes`:
    what the runs show), ``model_hub_free_bending_hz`` (for reference), and ``pairs``: per
    held mode below the Nyquist frequency, the nearest measured peak within
    :data:`MODE_MATCH` (or None) and the relative difference; ``unmatched_peaks_hz``: measured
    peaks no mode explains (a disturbance such as the drive's burst, or a mode the model lacks).
    """
    peaks = merged_peaks(recs)
    dt = float(np.median(np.diff(recs[0].t)))
    model_hz = held_modes(params, float(recs[0].position[0]), dt, n_modes)
    pairs, used = [], set()
    for fm in model_hz:
        if fm >= 0.5 / dt:
            break
        near = [(abs(p["hz"] - fm), i) for i, p in enumerate(peaks)
                if abs(p["hz"] - fm) <= MODE_MATCH * fm]
        if near:
            _, i = min(near)
            used.add(i)
            pairs.append({"model_hz": fm, "measured_hz": peaks[i]["hz"],
                          "difference_pct": 100.0 * (peaks[i]["hz"] - fm) / fm})
        else:
            pairs.append({"model_hz": fm, "measured_hz": None, "difference_pct": None})
    free = hub_free_modes(FlexibleLinkModel(params)).bending_hz[:n_modes]
    return {"measured_strain_peaks_hz": [p["hz"] for p in peaks], "model_held_hz": model_hz,
            "model_hub_free_bending_hz": [float(x) for x in free], "pairs": pairs,
            "unmatched_peaks_hz": [p["hz"] for i, p in enumerate(peaks) if i not in used]}


@dataclass
class IdentificationResult:
    params: LinkParameters
    estimates: dict[str, dict]          # name -> value, sigma, ci95 low/high, start
    fit: list[dict]                     # per fitting recording: NRMSE % of q and strain
    validation: list[dict]              # per recording, predicted by the fit on the others
    modes: dict                         # the spectrum check (spectrum_check)
    cost: float
    evaluations: int
    report: dict = field(default_factory=dict)
    #: name -> name -> correlation of the two estimates (from the Jacobian): near +-1, the
    #: recordings cannot tell the two apart.
    correlation: dict = field(default_factory=dict)
    #: (ratio, bias): the recorded strain is ratio * model strain + bias (1, 0 unless fitted).
    strain_output: tuple = (1.0, 0.0)
    #: per recording the user kept out of the fit (``held_out``)
    held_out: list = field(default_factory=list)
    #: the solver stopped on a tolerance (True), not on its evaluation limit
    converged: bool = True
    solver_message: str = ""
    #: parameters on a bound of the search: [{parameter, side, value, physical}]
    at_bound: list = field(default_factory=list)
    #: measured keys the identified link changes: {key: {file, written, why}}
    rewritten: dict = field(default_factory=dict)
    #: pairs the experiments cannot separate: [{a, b, correlation}]
    inseparable: list = field(default_factory=list)


def _spectral_start(nominal: LinkParameters, recs: Sequence[Recording]) -> LinkParameters:
    """Scale EJ so the model's first hub-free bending mode sits at the strain spectrum's peak
    closest to it (frequencies scale as sqrt(EJ) at fixed mass and geometry)."""
    f_model = float(hub_free_modes(FlexibleLinkModel(nominal)).bending_hz[0])
    peaks = np.array([p["hz"] for p in merged_peaks(recs)])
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


#: The friction start's scan (:func:`_friction_start`): each friction torque as a share of the
#: torque limit (Coulomb: the torque itself; viscous: the torque at the runs' RMS hub speed).
#: 0 to 3 %: a direct drive's friction is a fraction of a percent to a few percent of its peak.
FRICTION_SCAN_SHARES = (0.0, 0.001, 0.003, 0.01, 0.03)


def _friction_start(recordings: Sequence[Recording], start: LinkParameters, names: dict,
                    fit_strain_gauge: bool, strain_scale: float, pool) -> LinkParameters:
    """``start`` with the two hub frictions that simulate the recordings best on a grid
    (:data:`FRICTION_SCAN_SHARES` each, 25 simulations of every recording, the fit's first-stage
    weights), the other parameters as in ``start``.

    Why: from 0, their lower bound, the optimiser moved the Coulomb friction little within its
    budget (random_rig 2026: Coulomb 90 % and viscous 30-45 % off, with a residual 10^2-10^4
    times the truth's), and a fixed start (0.02 N m s, 0.05 N m) sent a glass-fibre link whose
    frictions are a fifth of that to another optimum (EJ 40 % off). The hub's drift under the
    recorded commands is what the frictions set, and the grid finds its size from the data."""
    limit = start.torque_limit
    speed = math.sqrt(np.mean(np.concatenate([np.gradient(r.position, r.t) ** 2
                                              for r in recordings])))
    best, best_cost = start, math.inf
    for viscous_share in FRICTION_SCAN_SHARES:
        for coulomb_share in FRICTION_SCAN_SHARES:
            trial = start.replace(hub_viscous_friction=viscous_share * limit / max(speed, 1e-6),
                                  hub_coulomb_friction=coulomb_share * limit)
            problem = _Problem(recordings, trial, names, fit_strain_gauge, strain_scale, limit)
            r = problem.residuals(np.zeros(problem.n_theta), pool)
            cost = float(r @ r)
            if cost < best_cost:
                best, best_cost = trial, cost
    return best


class _Problem:
    """The output-error problem on a set of recordings: the parameter map theta -> link, its
    bounds, the weighted residuals, and the solver run. ``weights`` (per recording: hub angle,
    strain, 1 / sqrt(samples)) may be replaced between solves (the second stage)."""

    def __init__(self, recordings: Sequence[Recording], start: LinkParameters, names: dict,
                 fit_strain_gauge: bool, strain_scale: float, torque_limit: float, weights=None,
                 known: dict | None = None):
        self.recordings = list(recordings)
        self.torque_limit = torque_limit
        self.start = start
        self.start_dict = start.to_dict()
        self.names = names
        self.keys = list(names) + (["strain_gauge_gain", "strain_bias"] if fit_strain_gauge else [])
        self.n_link = len(names)
        # Nuisance parameters after the keys: each recording's true start angle, in encoder
        # steps from its first (quantised) sample. The replay runs open loop under the recorded
        # commands, so a start half a count off swings through the whole record; the fit
        # bent the frictions and the offset to absorb it (viscous friction 20-40 % low).
        self.resolution = [max(encoder_step(r), 1e-12) for r in self.recordings]
        self.n_theta = len(self.keys) + len(self.recordings)
        self.fit_strain_gauge = fit_strain_gauge
        self.strain_scale = strain_scale
        self.lower, self.upper = _bounds(names, self.start_dict, torque_limit)
        if fit_strain_gauge:
            self.lower += [-1.0, -10.0]      # gain within a factor e; bias within 10 strain spreads
            self.upper += [1.0, 10.0]
        self.lower += [-1.0] * len(self.recordings)      # within a count of the first sample
        self.upper += [1.0] * len(self.recordings)
        #: compare the hub outside the counts read (:func:`outside_count`; the second stage),
        #: or with the count's middle (smooth; the friction scan and the first stage)
        self.count_residual = False
        self.weights = weights if weights is not None else [
            (1.0 / max(np.std(r.position), 1e-9), 1.0 / max(np.std(r.strain), 1e-12),
             1.0 / math.sqrt(len(r.t))) for r in self.recordings]
        self._size = sum(2 * len(r.t) for r in self.recordings)
        #: the latest simulations, (recording's id, link, start angle) -> (angle, strain): two
        #: Jacobians' worth (a Jacobian's points, and the trial steps the solver rejected after
        #: it); ``known``: another problem's, on the same recordings, read only
        self.simulations: dict = {}
        self._simulations_kept = 2 * len(self.recordings) * (self.n_theta + 2)
        self._known = known if known is not None else {}

    def strain_map(self, theta: np.ndarray) -> tuple[float, float]:
        if not self.fit_strain_gauge:
            return 1.0, 0.0
        return math.exp(theta[self.n_link]), self.strain_scale * theta[self.n_link + 1]

    def to_params(self, theta: np.ndarray) -> LinkParameters:
        sd = self.start_dict
        changes = {}
        if self.fit_strain_gauge:
            changes["strain_gauge_gain"] = sd["strain_gauge_gain"] * math.exp(theta[self.n_link])
        for th, key in zip(theta[:self.n_link], self.keys):
            kind, scale = self.names[key]
            if kind == "log":
                changes[key] = sd[key] * math.exp(th)
            else:
                changes[key] = max(0.0, sd[key] + scale * th) if key != "torque_offset" \
                    else sd[key] + scale * th
        if "flexural_stiffness" in changes:
            # E follows EJ so the file's section check (E a b^3 / 12 = EJ) holds: the
            # geometry is measured, so a changed EJ says the material is not what the file
            # claims (reported to the user as a rewritten measured key)
            changes["young_modulus"] = (sd["young_modulus"] * changes["flexural_stiffness"]
                                        / sd["flexural_stiffness"])
        # plain floats: the link is written to YAML, which does not know numpy scalars
        return self.start.replace(**{k: float(v) for k, v in changes.items()})

    def start_angles(self, theta: np.ndarray) -> list[float]:
        k = len(self.keys)
        return [float(r.position[0]) + res * float(th) for r, res, th in
                zip(self.recordings, self.resolution, theta[k:k + len(self.recordings)])]

    def simulate(self, theta: np.ndarray, pool) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per recording, (the hub angle as the encoder reads it, :func:`encoder_reading`, and
        the strain) simulated. A recording simulated lately with the same link and start angle
        (:attr:`simulations`, or the ``known`` ones) is not simulated again, which the solver's
        forward differences meet three ways: a start angle's column moves only its own
        recording, so the others are the point's own simulations (per Jacobian one simulation
        of every recording per link parameter, and one of each recording for its start angle);
        the second stage starts where the first ended, and each leave-one-out refit where the
        full fit ended, so their first residuals and Jacobian are the simulations of the last
        Jacobian before (only the weights, or the recordings taken, differ). The numbers are
        those of simulating anew: the same link and start give the same simulation."""
        p = self.to_params(theta)
        keys = [(id(r), p, q0) for r, q0 in zip(self.recordings, self.start_angles(theta))]
        found = [self._known.get(k, self.simulations.get(k)) for k in keys]
        todo = [i for i, f in enumerate(found) if f is None]
        for i, (q, s) in zip(todo, pool.map(
                lambda i: simulate_recording(p, self.recordings[i], q0=keys[i][2]), todo)):
            q.setflags(write=False)         # shared by every later caller
            s.setflags(write=False)
            found[i] = self.simulations[keys[i]] = (q, s)
        while len(self.simulations) > self._simulations_kept:
            del self.simulations[next(iter(self.simulations))]      # the oldest
        return [(encoder_reading(q, res), s) for (q, s), res in zip(found, self.resolution)]

    def residuals(self, theta: np.ndarray, pool) -> np.ndarray:
        try:
            simulated = self.simulate(theta, pool)
        except (ValueError, FloatingPointError):
            return np.full(self._size, 1e3)
        ratio, bias = self.strain_map(theta)
        out = []
        for r, (wq, ws, wn), (q, s), res in zip(self.recordings, self.weights, simulated,
                                                self.resolution):
            out.append(wn * wq * self.hub_error(q - r.position, res))
            out.append(wn * ws * (ratio * s + bias - r.strain))
        return np.concatenate(out)

    def hub_error(self, reading_error: np.ndarray, resolution: float) -> np.ndarray:
        return (outside_count(reading_error, resolution) if self.count_residual
                else reading_error)

    def solve(self, theta0: np.ndarray, max_nfev: int, pool, verbose: int = 0):
        # dogbox, not trf: a friction may start at 0 (the scan's lowest), on its lower bound,
        # and trf's scaling by the distance to the bound freezes a variable that starts there
        # (a short recording's fit
        # did not move from its start in 8 evaluations; dogbox converged in 6). On the long
        # identify preset both reach the same optimum.
        # ftol 1e-7 (scipy's 1e-8): the hub residual outside the count (outside_count) is
        # piecewise linear, and the last steps gain ever less as samples enter their counts
        # (heavier-hub rig: not converged in 20 evaluations at 1e-8, the estimates already
        # within 2 %). A parameter one standard deviation off raises the cost by about its
        # share 1 / (residuals per block x blocks) ~ 1e-4 of it, so stopping when a step gains
        # under 1e-7 of the cost leaves an estimate a few hundredths of its sigma short.
        return scipy.optimize.least_squares(lambda th: self.residuals(th, pool), theta0,
                                            bounds=(self.lower, self.upper), method="dogbox",
                                            x_scale=1.0, diff_step=1e-4, max_nfev=max_nfev,
                                            ftol=1e-7, verbose=verbose)

    def residual_weights(self, theta: np.ndarray, pool) -> list[tuple]:
        """Each recording's channels weighted by 1 / their residual RMS at ``theta``, that RMS
        taken no smaller than the sensor's own noise (:func:`sensor_noise`): the hub residual
        outside the counts (:func:`outside_count`) can be near 0 on a run whose hub rests, and
        1 / 0 would make that run's few samples outside their count outweigh all the others."""
        ratio, bias = self.strain_map(theta)
        out = []
        for r, (_, _, wn), (q, s), res in zip(self.recordings, self.weights,
                                              self.simulate(theta, pool), self.resolution):
            q_noise, s_noise = sensor_noise(r)
            out.append((1.0 / max(float(np.sqrt(np.mean(outside_count(q - r.position, res)
                                                         ** 2))),
                                  q_noise, 1e-9),
                        1.0 / max(float(np.sqrt(np.mean((ratio * s + bias - r.strain) ** 2))),
                                  s_noise, 1e-12),
                        wn))
        return out

    def segments(self) -> list[tuple]:
        """Per recording, the (start, stop) of its hub-angle and strain residuals."""
        out, base = [], 0
        for r in self.recordings:
            n = len(r.t)
            out.append(((base, base + n), (base + n, base + 2 * n)))
            base += 2 * n
        return out

    def block_index(self, block_s: float) -> np.ndarray:
        """For each residual, the number of its block: ``block_s`` of one recording, both
        channels together (their errors at one time are correlated too)."""
        out, base = [], 0
        for r in self.recordings:
            dt = float(np.median(np.diff(r.t)))
            per = max(1, int(round(block_s / dt)))
            b = np.arange(len(r.t)) // per
            out += [base + b, base + b]
            base += int(b[-1]) + 1
        return np.concatenate(out)


def _bounds(names: dict, start: dict, torque_limit: float) -> tuple[list, list]:
    """The search box in theta: log parameters within a factor e^3 of the start and inside
    the parameter's validated range; linear ones from their physical 0 (frictions) or
    -torque_limit / 2 (offset) up to torque_limit / 2."""
    specs = {f.name: f.metadata for f in dataclasses.fields(LinkParameters)}
    lower, upper = [], []
    for key, (kind, scale) in names.items():
        if kind == "log":
            high = specs[key].get("high")
            up = 3.0 if high is None else min(3.0, math.log(0.999 * high / start[key]))
            lower.append(-3.0)
            upper.append(up)
        elif key == "torque_offset":
            lower.append(-0.5 * torque_limit / scale)
            upper.append(0.5 * torque_limit / scale)
        else:
            lower.append(-start[key] / scale)
            upper.append(0.5 * torque_limit / scale)
    return lower, upper


#: Length of the residual blocks the interval method sums over [s]: longer than the errors'
#: correlation (a hub resting in one encoder count for tens of ms, the drive's 50 Hz burst
#: ringing for 0.05 s, a model error that follows the motion), short enough that a 4-8 s
#: recording gives 20-40 blocks. The coverage study (docs/identification-uncertainty.md)
#: measured the intervals with this value.
BLOCK_S = 0.25
#: The covariance the intervals come from (``white``, ``block`` or ``shift``, :func:`_covariance`);
#: the others are reported beside it (``ci95_white`` ...).
INTERVAL_METHOD = "block"
#: Random lags drawn for the ``shift`` covariance (:func:`_covariance`).
SHIFT_REPLICATES = 400
#: Correlation beyond which two estimates are reported as not separable by the experiments.
CORRELATION_WARN = 0.9


def _covariance(jac: np.ndarray, fun: np.ndarray, blocks: np.ndarray, segments: Sequence[tuple],
                replicates: int = SHIFT_REPLICATES, seed: int = 0) -> dict[str, np.ndarray]:
    """Covariances of theta at the optimum, each of shape (n, n).

    ``white``: s^2 (J^T J)^-1, valid only for white residuals of one variance.
    ``block``: the block sandwich (J^T J)^-1 (sum_b g_b g_b^T) (J^T J)^-1, g_b = J_b^T r_b over
    blocks of consecutive samples (``blocks``: each residual's block), times B / (B - n).
    ``shift``: the linearised estimate's spread when each recording's residuals (both channels
    together, ``segments``: per recording the (start, stop) of its channels in ``fun``) are
    shifted circularly by a random lag: the whole error process (noise, quantisation, the
    drive's periodic burst, model error) with its correlation at every lag, taken as
    stationary with a random phase to the excitation; ``replicates`` draws, seeded.
    """
    m, n = jac.shape
    if fun.shape != (m,) or blocks.shape != (m,):
        raise ValueError(f"jacobian {jac.shape}, residuals {fun.shape}, blocks {blocks.shape}")
    try:
        bread = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        nan = np.full((n, n), np.nan)
        return {"white": nan, "block": nan, "shift": nan}
    white = float(fun @ fun) / max(m - n, 1) * bread
    n_blocks = int(blocks.max()) + 1
    g = np.zeros((n_blocks, n))
    np.add.at(g, blocks, jac * fun[:, None])
    block = bread @ (g.T @ g * n_blocks / max(n_blocks - n, 1)) @ bread
    gain = bread @ jac.T                        # (n, m): residual -> linearised step
    rng = np.random.default_rng(seed)
    deltas = np.empty((replicates, n))
    shifted = np.empty_like(fun)
    for k in range(replicates):
        for channels in segments:
            length = channels[0][1] - channels[0][0]
            lag = int(rng.integers(length))
            for a, b in channels:
                shifted[a:b] = np.roll(fun[a:b], lag)
        deltas[k] = gain @ shifted
    return {"white": white, "block": block, "shift": deltas.T @ deltas / replicates}


def identify(recordings: Sequence[Recording], nominal: LinkParameters, *,
             held_out: Sequence[Recording] = (), fit_tip_mass: bool = False,
             fit_strain_gauge: bool = False, reweight: bool = True,
             max_nfev: int = 60, cross_validate: bool = True, cross_nfev: int = 12,
             verbose: int = 0, stop_if=None) -> IdentificationResult:
    """Fit the link to all ``recordings``; validate leaving each out in turn; score
    ``held_out`` (recordings the user keeps apart, none by default).

    ``max_nfev`` bounds each of the two stages (the second, ``reweight``, re-fits from the
    first's optimum with each channel of each recording weighted by its residual RMS there).
    The result says whether the solver converged within it (``converged``) and which
    parameters ended on a bound of the search (``at_bound``).

    Validation (``cross_validate``, with two recordings or more): for each recording, the fit
    on the others (from the full fit's optimum, at most ``cross_nfev`` evaluations) predicts it;
    ``validation`` holds its NRMSE per recording and how far each estimate moved.

    Intervals: the block sandwich covariance (:func:`_covariance`, blocks of :data:`BLOCK_S`),
    whose coverage the study in docs/identification-uncertainty.md measured; the white-noise
    interval of earlier versions stays in each estimate as ``ci95_white`` for comparison.

    With ``fit_strain_gauge`` the strain channel's calibration is fitted too: the recorded
    strain is the plant's volts divided by ``nominal.strain_gauge_gain``, so an amplifier whose
    true gain is g records ``(g / nominal gain) * strain + bias`` (bias: what the start-up
    zeroing left, in strain). ``strain_gauge_gain`` (estimate g, written to the link) and
    ``strain_bias`` (reported only: the plant takes the bias anew at each start) join the
    estimates; the geometry fixes how much strain a hub motion makes, so the scale is told
    apart from EJ by the hub angle.

    ``stop_if`` (optional): called with the link after the first stage; when it returns a
    message (a gate already decided, :func:`decisive_geometry`), the second stage and the
    validation are not run, and ``report["stopped_early"]`` holds the message.
    """
    if not recordings:
        raise ValueError("identify: at least one recording is needed")
    names = dict(FITTED)
    if fit_tip_mass:
        names.update(OPTIONAL)
    start = _spectral_start(nominal, recordings)
    strain_scale = max(float(np.std(r.strain)) for r in recordings) or 1e-6
    # The recordings are simulated at the same time, one thread each (the integrator's loop
    # releases the GIL): the same numbers as one after the other, in a fraction of the time
    # on a multi-core machine.
    pool = ThreadPoolExecutor(max_workers=max(1, min(len(recordings), os.cpu_count() or 1)))
    try:
        start = _friction_start(recordings, start, names, fit_strain_gauge, strain_scale, pool)
        problem = _Problem(recordings, start, names, fit_strain_gauge, strain_scale,
                           nominal.torque_limit)
        keys = problem.keys
        sol = problem.solve(np.zeros(problem.n_theta), max_nfev, pool, verbose)
        nfev = int(sol.nfev)
        stopped = stop_if(problem.to_params(sol.x)) if stop_if is not None else None
        if stopped:
            reweight = cross_validate = False
        if reweight:
            # Second stage, from the first optimum: each recording's channel weighted by its
            # residual RMS there (the noise it shows, as maximum likelihood weights it), not by
            # its spread. The first stage's spread weights converge from far (a start a few
            # percent off in EJ), but a free decay moves the hub a few encoder counts, so its own
            # spread is of the order of the quantisation, its quantisation error (a deterministic
            # function of the angle, not noise) outweighs the other recordings' hub motion, and
            # the friction came out biased (viscous -44 %; -11 % after this stage).
            # The second stage compares the hub outside the counts read (outside_count):
            # exact near the optimum, but from a far start (EJ 22 % off, the frictions 20x)
            # a fit with it alone got lost (2 short runs: not converged in 60 evaluations, hub
            # NRMSE 39 %); the first stage's smooth distance to the count's middle found the
            # truth there in 17.
            problem.weights = problem.residual_weights(sol.x, pool)
            problem.count_residual = True
            sol = problem.solve(sol.x, max_nfev, pool, verbose)
            nfev += int(sol.nfev)
        validation = []
        if cross_validate and len(recordings) >= 2:
            validation = _leave_one_out(problem, sol.x, cross_nfev, pool)
    finally:
        pool.shutdown()
    best = problem.to_params(sol.x)
    best_ratio, best_bias = problem.strain_map(sol.x)
    covs = _covariance(sol.jac, sol.fun, problem.block_index(BLOCK_S), problem.segments())
    # the link's estimates only (the marginal of the start angles' nuisance)
    covs = {k: v[:len(keys), :len(keys)] for k, v in covs.items()}
    cov = covs[INTERVAL_METHOD]
    estimates = {}
    start_dict = problem.start_dict
    best_dict = {**best.to_dict(), "strain_bias": best_bias}
    starts = {**start_dict, "strain_bias": 0.0}
    nominals = {**nominal.to_dict(), "strain_bias": 0.0}
    kinds = {**names, "strain_gauge_gain": ("log", None), "strain_bias": ("lin", strain_scale)}
    for i, key in enumerate(keys):
        kind, scale = kinds[key]
        value = best_dict[key]
        row = {"value": value, "start": starts[key], "nominal": nominals[key]}
        for suffix, c in (("", cov), *((f"_{k}", v) for k, v in covs.items())):
            sd_theta = math.sqrt(c[i, i]) if c[i, i] >= 0 else math.nan
            if kind == "log":
                # an interval in log(value) (where the fit works), mapped back: positive
                lo, hi = value * math.exp(-1.96 * sd_theta), value * math.exp(1.96 * sd_theta)
                sigma = value * sd_theta
            else:
                sigma = scale * sd_theta
                lo, hi = value - 1.96 * sigma, value + 1.96 * sigma
            row[f"sigma{suffix}"] = sigma
            row[f"ci95{suffix}"] = [lo, hi]
        estimates[key] = row
    at_bound = []
    span = np.asarray(problem.upper) - np.asarray(problem.lower)
    for i, key in enumerate(keys):
        for side, b in (("lower", problem.lower[i]), ("upper", problem.upper[i])):
            if abs(sol.x[i] - b) <= 1e-3 * span[i]:
                # a friction at 0 is a physical bound (the data show none of it), not the edge
                # of the search box
                at_bound.append({"parameter": key, "side": side, "value": best_dict[key],
                                 "physical": side == "lower" and names.get(key, ("",))[0] == "lin"
                                 and key != "torque_offset"})

    fit_scores = [score(r, q, best_ratio * s + best_bias) for r, (q, s) in
                  zip(recordings, problem.simulate(sol.x, _Serial()))]

    modes = spectrum_check(recordings, best)
    rewritten = {}
    if best.young_modulus != nominal.young_modulus:
        rewritten["young_modulus"] = {"file": nominal.young_modulus, "written": best.young_modulus,
                                      "why": "so that EJ = E a b^3 / 12 holds for the fitted EJ "
                                             "and the measured section"}
    correlation = _correlation(cov, keys)
    return IdentificationResult(best, estimates, fit_scores, validation, modes,
                                float(sol.cost), nfev, correlation=correlation,
                                strain_output=(best_ratio, best_bias),
                                held_out=[_predict(best, r, best_ratio, best_bias)
                                          for r in held_out], converged=bool(sol.status > 0),
                                solver_message=str(sol.message), at_bound=at_bound,
                                rewritten=rewritten, inseparable=_inseparable(correlation),
                                report={"stopped_early": stopped} if stopped else {})


def _label(rec: Recording) -> str:
    return str(rec.meta.get("bag", rec.meta.get("kind", "")))


def _leave_one_out(problem: _Problem, theta: np.ndarray, max_nfev: int, pool) -> list[dict]:
    """Each recording predicted by the fit on the others (warm from ``theta``, the full fit's
    optimum, with its weights): NRMSE per recording and each estimate's relative shift."""
    out = []
    full = problem.to_params(theta).to_dict()
    for i, rec in enumerate(problem.recordings):
        rest = _Problem([r for j, r in enumerate(problem.recordings) if j != i], problem.start,
                        problem.names, problem.fit_strain_gauge, problem.strain_scale,
                        problem.torque_limit,
                        weights=[w for j, w in enumerate(problem.weights) if j != i],
                        known=problem.simulations)
        rest.count_residual = problem.count_residual
        warm = np.delete(np.asarray(theta, dtype=float), len(problem.keys) + i)
        sol = rest.solve(warm, max_nfev, pool)
        p = rest.to_params(sol.x)
        ratio, bias = rest.strain_map(sol.x)
        pd = p.to_dict()
        out.append({**_predict(p, rec, ratio, bias), "left_out": i,
                    "converged": bool(sol.status > 0), "evaluations": int(sol.nfev),
                    "relative_shift": {k: (pd[k] - full[k]) / full[k] if full[k] else
                                       pd[k] - full[k] for k in problem.names}})
    return out


class _Serial:
    """``map`` in the calling thread (the pool interface of :meth:`_Problem.simulate`)."""

    @staticmethod
    def map(fn, items):
        return [fn(x) for x in items]


def _predict(params: LinkParameters, rec: Recording, ratio: float, bias: float) -> dict:
    """Score ``params`` on a recording it was not fitted to: only the start angle (an initial
    condition, within a count of the first sample) is fitted to it, then the NRMSE."""
    res = max(sensor_noise(rec)[0] * math.sqrt(12.0), 1e-12)

    def cost(shift: float) -> float:
        q, _ = simulate_recording(params, rec, q0=float(rec.position[0]) + res * shift)
        return float(np.mean(outside_count(encoder_reading(q, res) - rec.position, res) ** 2))

    best = scipy.optimize.minimize_scalar(cost, bounds=(-1.0, 1.0), method="bounded",
                                          options={"xatol": 0.02})
    q, s = simulate_recording(params, rec, q0=float(rec.position[0]) + res * best.x)
    return score(rec, encoder_reading(q, res), ratio * s + bias)


def _inseparable(correlation: dict) -> list[dict]:
    """Pairs of estimates whose correlation is beyond :data:`CORRELATION_WARN` in size."""
    keys = list(correlation)
    out = []
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            r = correlation[a][b]
            if math.isfinite(r) and abs(r) >= CORRELATION_WARN:
                out.append({"a": a, "b": b, "correlation": r})
    return out


def _correlation(cov: np.ndarray, keys: Sequence[str]) -> dict:
    """``{a: {b: corr}}`` of an (n, n) covariance over ``keys`` (NaN where a variance is not
    positive)."""
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (len(keys), len(keys)):
        raise ValueError(f"covariance of shape {cov.shape} for {len(keys)} parameters")
    sd = np.sqrt(np.where(np.diag(cov) > 0, np.diag(cov), np.nan))
    corr = cov / np.outer(sd, sd)
    return {a: {b: float(corr[i, j]) for j, b in enumerate(keys)} for i, a in enumerate(keys)}


@dataclass(frozen=True)
class QualityThresholds:
    """What ``flexlink-identify`` accepts (docs/your-rig.md, "Quality gates").

    Attributes
    ----------
    nrmse_q_pct : float
        Largest NRMSE of the hub angle outside the encoder counts read (:func:`score`), in
        the fit and in validation [%]. 5 %: a model whose
        hub response is off by more than that misplaces the rigid motion a controller is
        designed on (the identified synthetic rigs reach 0.1-0.5 %).
    nrmse_strain_pct : float
        Largest NRMSE of the strain beyond its white noise [%]. 30 %: the drive's periodic
        burst stays in it (the simulated gauge gives 2-10 % on the identify preset), but a
        model whose vibration is off by a third has its modes wrong.
    stiffness_ratio : float
        The fitted EJ may differ from the file's E a b^3 / 12 by at most this factor. 1.3: a
        handbook modulus is good to about +-10 % for metals and +-20 % for composites, the
        thickness enters cubed (a 3 % calliper error is 9 %); beyond, the geometry, the mass or
        the material in the file is not the rig's.
    torque_gain_ratio : float
        The fitted torque gain may differ from 1 by at most this factor. The gravity moment
        (from length and mass) calibrates the drive; a gain 30 % off says the mass or length is
        wrong, or the drive's scaling is set wrong (check it before identifying).
    """

    nrmse_q_pct: float = 5.0
    nrmse_strain_pct: float = 30.0
    stiffness_ratio: float = 1.3
    torque_gain_ratio: float = 1.3


def quality_gates(result: IdentificationResult, measured: LinkParameters,
                  thresholds: QualityThresholds = QualityThresholds()) -> tuple[list[dict], list[dict]]:
    """Judge an identification: (failures, notes), each a list of ``{gate, message, hint}``.

    Gates: ``nrmse`` (fit or validation beyond the thresholds), ``bound`` (an estimate on the
    edge of the search; a friction at its physical 0 is a note), ``convergence`` (the solver
    stopped on its evaluation limit, or a leave-one-out refit did), ``geometry`` (stiffness or
    torque gain beyond what the measured file allows). Notes: measured keys the link file
    changes, pairs of estimates the experiments cannot separate.
    """
    fail, notes = [], []
    t = thresholds
    for label, rows in (("fit", result.fit), ("validation (left out of the fit)", result.validation),
                        ("held out", result.held_out)):
        for r in rows:
            bad = [f"{name} NRMSE beyond the sensor noise {r[key]:.1f} % > {lim:g} %"
                   for name, key, lim in
                   (("hub angle", "nrmse_q_model_pct", t.nrmse_q_pct),
                    ("strain", "nrmse_strain_model_pct", t.nrmse_strain_pct))
                   if not (r[key] <= lim)]
            if bad:
                fail.append({"gate": "nrmse", "message": f"{label}: {r['bag']}: " + ", ".join(bad),
                             "hint": "look at the overlay plots; check the link file's geometry "
                                     "and mass, that the bag is an identification run at rest "
                                     "at its start, and the strain gauge's gain "
                                     "(--fit-strain-gauge)"})
    if not result.converged:
        fail.append({"gate": "convergence",
                     "message": f"the fit stopped on its evaluation limit ({result.evaluations} "
                                f"evaluations): {result.solver_message}",
                     "hint": "raise --max-evaluations; if it still does not converge, the start "
                             "(the link file) is too far from the rig"})
    for v in result.validation:
        if not v["converged"]:
            fail.append({"gate": "convergence",
                         "message": f"the fit without {v['bag']} did not converge in "
                                    f"{v['evaluations']} evaluations",
                         "hint": "raise --max-evaluations; a fit that moves far without one "
                                 "recording depends on that recording alone"})
    for b in result.at_bound:
        entry = {"gate": "bound", "message": f"{b['parameter']} = {b['value']:.4g} ends on the "
                                             f"{b['side']} bound of the search",
                 "hint": "the data cannot place it inside a physical range: the model or the "
                         "link file does not describe this rig (check geometry, mass, mounting)"}
        if b["physical"]:
            notes.append({**entry, "message": f"{b['parameter']} = 0: the data show none of it "
                                              "(its physical lower bound)",
                          "hint": "fine if the hub runs freely; otherwise add a run with more "
                                  "hub motion"})
        else:
            fail.append(entry)
    fail += _geometry_failures(result.params, measured, t)
    if result.report.get("stopped_early"):
        notes.append({"gate": "stopped early", "message": result.report["stopped_early"],
                      "hint": "fix what the geometry gate names; the full fit would not pass it"})
    for key, r in result.rewritten.items():
        notes.append({"gate": "rewritten", "message": f"{key} written as {r['written']:.4g} "
                                                      f"(the file has {r['file']:.4g}): {r['why']}",
                      "hint": "if you trust the file's value, the geometry is what differs"})
    for pair in result.inseparable:
        notes.append({"gate": "correlation",
                      "message": f"{pair['a']} and {pair['b']} correlate at "
                                 f"{pair['correlation']:+.2f}: the experiments cannot separate "
                                 "them, each interval alone means little",
                      "hint": "add an experiment that moves them differently (for the "
                              "frictions: a run with faster and slower hub motion)"})
    return fail, notes


def decisive_geometry(measured: LinkParameters,
                      thresholds: QualityThresholds = QualityThresholds()):
    """A ``stop_if`` for :func:`identify`: a message when the first stage's link is beyond the
    geometry gate's factors squared (EJ or drive gain off by 1.69 with the default 1.3), else
    None. Squared, a margin: the second stage only re-weights the same residuals from the
    first's optimum (a refinement, not a search), and a 69 % move of EJ or the gain would be
    another optimum, so the gate's verdict is decided there."""
    far = dataclasses.replace(thresholds, stiffness_ratio=thresholds.stiffness_ratio ** 2,
                              torque_gain_ratio=thresholds.torque_gain_ratio ** 2)

    def stop_if(params: LinkParameters) -> str | None:
        if _geometry_failures(params, measured, far):
            return ("the fit stopped after its first stage: its EJ or drive gain is already "
                    "beyond the geometry gate's factor squared, which the second stage and "
                    "the validation cannot undo")
        return None
    return stop_if


def _geometry_failures(params: LinkParameters, measured: LinkParameters,
                       t: QualityThresholds) -> list[dict]:
    """The ``geometry`` gate: EJ against the file's E a b^3 / 12, the drive gain against 1."""
    fail = []
    ej_file = measured.young_modulus * measured.width * measured.thickness ** 3 / 12.0
    ej = params.flexural_stiffness
    ratio = ej / ej_file
    if not (1 / t.stiffness_ratio <= ratio <= t.stiffness_ratio):
        fail.append({"gate": "geometry",
                     "message": f"the fitted EJ = {ej:.4g} N m^2 is {ratio:.3g} times the file's "
                                f"E a b^3 / 12 = {ej_file:.4g} N m^2 (E {measured.young_modulus:.4g} "
                                f"Pa would have to be {measured.young_modulus * ratio:.4g} Pa; "
                                f"allowed factor {t.stiffness_ratio:g})",
                     "hint": "the file's geometry (length, width, thickness), mass per length or "
                             "material is not the rig's: measure them again (docs/your-rig.md "
                             "step 1) and start from that file"})
    gain = params.torque_gain
    if not (1 / t.torque_gain_ratio <= gain <= t.torque_gain_ratio):
        fail.append({"gate": "geometry",
                     "message": f"the fitted torque gain {gain:.4g} is beyond a factor "
                                f"{t.torque_gain_ratio:g} of 1",
                     "hint": "the gravity moment, from the file's length and mass, calibrates "
                             "the drive: check length, mass per length, tip mass and mounting, "
                             "and the drive's torque scaling"})
    return fail
