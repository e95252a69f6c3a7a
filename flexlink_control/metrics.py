"""Step-response metrics of a closed-loop run: the fields of the metrics JSON.

A pure function of arrays, shared by the offline experiment (`flexlink_sim.experiment`) and the
report of recorded bags, so both give the same numbers for the same signals.

What is measured, and against what (docs/fidelity.md):

- The angle metrics use ``q``, the angle the rig reports (the encoder), as the paper's figures
  do. In simulation the true angle ``q_true`` can be passed too: its steady-state error is
  reported beside the measured one. A 4000 cpr encoder with x4 decoding cannot resolve less than
  one count (0.0225 deg); half a count, `ENCODER_HALF_COUNT_DEG`, is the floor under which a
  measured steady-state error says nothing about the controller.
- The vibration metric uses ``strain``, the measured strain (noise and all), because the paper
  reads its +-70 mV band on the measured signal; ``strain_true`` (simulation only) gives the
  same metric on the noise-free strain beside it. Both follow one rule for isolated peaks
  (`vibration_settling_time`): the vibration is over when the strain has stayed inside the band
  for a dwell time, and a brief excursion after a dwell inside the band is noise.
- Every set-point step of a multi-step run is reported in ``steps``; the top level gives, for
  each step metric, the worst over the steps, and ``worst_step`` the index in ``steps`` it
  came from (a spec bounds every step, so the worst is what it is judged on).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["step_metrics", "METRIC_FIELDS", "STEP_FIELDS", "ENCODER_HALF_COUNT_DEG",
           "vibration_settling_time", "vibration_dwell_s", "VIBRATION_DWELL_PERIODS",
           "DEFAULT_VIBRATION_DWELL_S", "WORST_STEP_FIELDS",
           "HUB_RANGE_DEG", "DETECTION_BAND_VOLTS", "STRAIN_NOISE_VOLTS", "sustained_oscillation",
           "OSCILLATION_FIELDS", "OSCILLATION_MIN_CYCLES", "oscillation_headline"]

#: Half a count of a 4000 cpr encoder with x4 decoding [deg]: 360 / 16000 / 2.
ENCODER_HALF_COUNT_DEG = 360.0 / 16000.0 / 2.0
#: Default mechanical range of the hub around the vertical [deg] (paper section III: about +-25).
HUB_RANGE_DEG = 25.0

#: Fields of one set-point step (an entry of ``steps``).
STEP_FIELDS = (
    "step_time_s", "step_from_deg", "step_to_deg", "rise_time_s", "overshoot_pct",
    "settling_time_s", "steady_state_error_deg", "peak_torque_nm", "vibration_settling_time_s",
    "strain_rms",
)
#: Half-width of the strain signal's detection band [V] (paper section VII: +-70 mV).
DETECTION_BAND_VOLTS = 0.070
#: Settling band as a fraction of the step size (the 2 % band), and the final window [s] over
#: which the steady state is judged: the defaults of `step_metrics` (the report draws them).
SETTLE_BAND = 0.02
STEADY_WINDOW_S = 0.5
#: White-noise floor of the strain channel [V rms]: the simulated gauge's (the paper gives none;
#: it reads vibration against a band that sits above its noise). The oscillation metric's floor.
STRAIN_NOISE_VOLTS = 0.012
#: A sinusoid in the final window counts as an oscillation when its amplitude is above this many
#: noise standard deviations: the largest least-squares sinusoid amplitude that white noise of
#: std sigma gives over N = 500 samples and ~250 frequencies is ~0.22 sigma, so 3 sigma is far
#: above chance, and below the +-70 mV band (5.8 sigma): an oscillation can be flagged before it
#: shows in the band.
OSCILLATION_FLOOR_SIGMAS = 3.0
#: Amplitude ratio (second half of the window over the first) at or above which the oscillation
#: is sustained rather than decaying: a 16 Hz mode damped 2.7 % (the least-damped slow mode of
#: the Table I link) decays to 0.5 over 0.25 s; a limit cycle keeps 1.
OSCILLATION_SUSTAINED_RATIO = 0.8
#: Cycles the window must hold at the dominant frequency before it is judged: the decay test
#: compares the two halves' sinusoid fits, and a fit over less than two cycles cannot tell a
#: cycle from a slow transient's curvature (a run cut short mid-step shows a "2 Hz oscillation"
#: in a 0.5 s window: that is the step response, not a limit cycle). With 0.5 s, the slowest
#: oscillation judged is 8 Hz, below every mode of the link with the hub held (16 Hz and up).
OSCILLATION_MIN_CYCLES = 4.0

#: Periods of the link's first flexible mode with the hub clamped that the strain must stay
#: inside the band before the vibration counts as over (`vibration_settling_time`). Why: a
#: vibration whose envelope is above the band leaves it at least once per period of the mode it
#: rings in (on the side its offset favours), so a stretch inside the band longer than that
#: period means the envelope is inside. Under position control the hub is held, and the link
#: rings at or below its hub-clamped first mode (Table I: clamped 3.88 Hz, and Test 1's strain
#: rings at 3.2 Hz; the hub-free 16.55 Hz mode is the hub swinging freely, not what a held hub
#: shows). Two clamped periods cover a loop that rings down to half the clamped frequency, and
#: stay below the 1.2 s between the drive's noise bursts, so one burst's peak is judged alone.
VIBRATION_DWELL_PERIODS = 2.0
#: The dwell of Table I's link [s]: 2 periods of its first hub-clamped mode, 3.879 Hz
#: (`flexlink-modes`), used when a caller gives no link.
DEFAULT_VIBRATION_DWELL_S = VIBRATION_DWELL_PERIODS / 3.879
#: Step metrics whose worst over the steps is the top level's value; larger is worse, and None
#: (never rose, never settled) worse than any number.
WORST_STEP_FIELDS = (
    "rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_deg",
    "steady_state_error_true_deg", "vibration_settling_time_s", "vibration_settling_time_true_s",
    "strain_rms", "strain_rms_true",
)

METRIC_FIELDS = (
    "rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_deg", "peak_torque_nm",
    "torque_limit_exceeded", "vibration_settling_time_s", "strain_rms", "estimation_error_rms",
    "solve_time_us_median", "solve_time_us_p99", "qp_failures", "steps", "range_exceeded",
    "max_abs_angle_deg", "encoder_resolution_floor_deg", "oscillating",
    "oscillation_frequency_hz", "oscillation_strain_amplitude", "oscillation_torque_amplitude_nm",
    "worst_step", "vibration_dwell_s",
)
#: Fields of `sustained_oscillation` (also at the top level of `step_metrics`).
OSCILLATION_FIELDS = ("oscillating", "oscillation_frequency_hz", "oscillation_strain_amplitude",
                      "oscillation_torque_amplitude_nm", "oscillation_growth",
                      "oscillation_floor", "oscillation_judged_on")


def _vector(name: str, value: Any, n: int | None) -> np.ndarray:
    if value is None:
        raise ValueError(f"{name}: required")
    arr = np.asarray(value, dtype=float).reshape(-1)
    if n is not None and arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},) like t, got {arr.shape}")
    return arr


def _optional_vector(name: str, value: Any, n: int) -> np.ndarray | None:
    return None if value is None else _vector(name, value, n)


def _first_time_inside_for_good(t: np.ndarray, inside: np.ndarray) -> float | None:
    """Time after which ``inside`` stays true to the end (None if it is false at the end)."""
    if inside.size == 0 or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[0]) if outside.size == 0 else float(t[outside[-1] + 1])


def _clean(value: float | None) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(value)


def vibration_dwell_s(first_mode_hz: float) -> float:
    """The dwell [s] of `vibration_settling_time` for a link whose first flexible mode with the
    hub clamped (`flexlink_model.modes.hub_clamped_modes`) is at ``first_mode_hz``:
    `VIBRATION_DWELL_PERIODS` of its periods."""
    if not (math.isfinite(first_mode_hz) and first_mode_hz > 0):
        raise ValueError(f"first_mode_hz: must be a finite frequency > 0, got {first_mode_hz}")
    return VIBRATION_DWELL_PERIODS / float(first_mode_hz)


def vibration_settling_time(t: Any, deviation: Any, band: float, dwell_s: float) -> float | None:
    """When the vibration is over: the end of the last excursion of ``deviation`` from
    ``+-band`` that is not an isolated peak, once the signal has stayed inside for ``dwell_s``.

    The samples outside the band are grouped into excursions: two outside samples less than
    ``dwell_s`` apart belong to one, so an excursion has at least ``dwell_s`` inside the band
    on both sides (but at the ends of the record). An excursion is an isolated peak, and
    ignored, when it lasts less than ``dwell_s`` and the signal stayed inside the band for at
    least ``dwell_s`` before it (after ``t[0]``). A vibration above the band leaves it once
    every period of the mode it rings in, so its exits form one excursion until the envelope
    falls inside; an exit that comes after a dwell of several periods inside the band, alone,
    is noise (a person reading the figure ignores it the same way, also at the record's end).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s], increasing; times are returned from ``t[0]``.
    deviation : array_like, shape (N,)
        The signal minus the centre of the band.
    band : float
        Half-width of the band, > 0.
    dwell_s : float
        The dwell [s], >= 0 (0: the last exit, with no rule for isolated peaks).

    Returns
    -------
    float or None
        Time after ``t[0]`` of the first sample after the last counted excursion (0 when none
        counts); None when the signal has not stayed inside the band for ``dwell_s`` after the
        last counted excursion before the record ends (the vibration is not shown to be over).
    """
    t = _vector("t", t, None)
    dev = _vector("deviation", deviation, t.size)
    if not band > 0:
        raise ValueError(f"band: must be > 0, got {band}")
    if not (math.isfinite(dwell_s) and dwell_s >= 0):
        raise ValueError(f"dwell_s: must be a finite number >= 0, got {dwell_s}")
    outside = np.flatnonzero(~(np.abs(dev) <= band))      # NaN counts as outside
    if outside.size == 0:
        return 0.0
    gaps = np.flatnonzero(np.diff(t[outside]) >= dwell_s) if dwell_s > 0 else np.arange(0)
    firsts = np.concatenate([[0], gaps + 1])
    lasts = np.concatenate([gaps, [outside.size - 1]])
    end = None                            # index of the last sample of the last counted one
    for a, b in zip(firsts[::-1], lasts[::-1]):
        i0, i1 = outside[a], outside[b]
        if dwell_s > 0 and t[i1] - t[i0] < dwell_s and t[i0] - t[0] >= dwell_s:
            continue                      # an isolated peak
        end = i1
        break
    if end is None:
        return 0.0
    if end + 1 >= t.size or t[-1] - t[end + 1] < dwell_s:
        return None
    return float(t[end + 1] - t[0])


def _vibration(ta: np.ndarray, strain: np.ndarray, window: np.ndarray, band: float,
               dwell_s: float):
    """(vibration settling time in the +-band around the final mean, RMS about that mean)."""
    centre = float(np.mean(strain[window]))
    dev = strain - centre
    settle = _clean(vibration_settling_time(ta, dev, band, dwell_s))
    return settle, float(np.sqrt(np.mean(dev ** 2))), dev


def _sine_amplitude(t: np.ndarray, x: np.ndarray, f: float) -> float:
    """Amplitude of the least-squares sinusoid at ``f`` [Hz] in ``x`` (offset and trend fitted
    with it, so a slow drift does not count)."""
    w = 2.0 * math.pi * f * (t - t[0])
    M = np.column_stack([np.sin(w), np.cos(w), np.ones_like(t), t - t[0]])
    c = np.linalg.lstsq(M, x, rcond=None)[0]
    return float(math.hypot(c[0], c[1]))


def sustained_oscillation(t: Any, strain: Any, torque: Any, *, noise_std: float,
                          window_s: float = 0.5) -> dict[str, Any]:
    """Whether a run ends in a sustained oscillation, judged on its last ``window_s``.

    The dominant frequency is the peak of the strain's Hann-windowed spectrum (offset and trend
    removed), refined to a tenth of a bin by least-squares sinusoid fits. The run oscillates when
    the strain's sinusoid there is above ``OSCILLATION_FLOOR_SIGMAS`` noise standard deviations
    and does not decay: its amplitude over the second half of the window is at least
    ``OSCILLATION_SUSTAINED_RATIO`` of the first half's. A dominant frequency with fewer than
    ``OSCILLATION_MIN_CYCLES`` cycles in the window is not judged (a slow transient, not a
    cycle): ``oscillating`` is then False.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s], uniformly spaced.
    strain : array_like, shape (N,)
        Strain at the gauge [-]: the noise-free one in simulation, the measured one on a rig.
    torque : array_like, shape (N,)
        Applied torque [N m]: its amplitude at the same frequency is reported.
    noise_std : float
        Standard deviation of the strain sensor's white noise [-] (the floor), > 0.
    window_s : float
        Length of the final window [s]; at least 20 samples.

    Returns
    -------
    dict
        ``oscillating`` (bool), ``oscillation_frequency_hz``, ``oscillation_strain_amplitude``
        [-], ``oscillation_torque_amplitude_nm``, ``oscillation_growth`` (second-half over
        first-half amplitude; None when the first half has nothing at that frequency),
        ``oscillation_floor`` (the amplitude threshold [-]).
    """
    t = _vector("t", t, None)
    strain = _vector("strain", strain, t.size)
    torque = _vector("torque", torque, t.size)
    if not noise_std > 0:
        raise ValueError(f"noise_std: must be > 0, got {noise_std}")
    keep = t >= t[-1] - window_s
    tw, sw, uw = t[keep], strain[keep], torque[keep]
    n = tw.size
    if n < 20:
        raise ValueError(f"window_s: {window_s} s holds {n} samples; at least 20 are needed")
    dt = float(np.median(np.diff(tw)))
    detrended = sw - np.polyval(np.polyfit(tw - tw[0], sw, 1), tw - tw[0])
    spectrum = np.abs(np.fft.rfft(detrended * np.hanning(n)))
    freqs = np.fft.rfftfreq(n, dt)
    spectrum[:2] = 0.0                 # DC and the first bin: the trend's leakage, not a cycle
    k = int(np.argmax(spectrum))
    df = freqs[1]
    candidates = np.clip(freqs[k] + df * np.linspace(-1.0, 1.0, 21), df, freqs[-1])
    amps = [_sine_amplitude(tw, sw, f) for f in candidates]
    f = float(candidates[int(np.argmax(amps))])
    amplitude = float(max(amps))
    half = n // 2
    a1 = _sine_amplitude(tw[:half], sw[:half], f)
    a2 = _sine_amplitude(tw[half:], sw[half:], f)
    growth = a2 / a1 if a1 > 0 else None          # None: nothing at f in the first half
    floor = OSCILLATION_FLOOR_SIGMAS * noise_std
    enough_cycles = f * (tw[-1] - tw[0]) >= OSCILLATION_MIN_CYCLES
    sustained = enough_cycles and growth is not None and growth >= OSCILLATION_SUSTAINED_RATIO
    return {"oscillating": bool(amplitude > floor and sustained),
            "oscillation_frequency_hz": f, "oscillation_strain_amplitude": amplitude,
            "oscillation_torque_amplitude_nm": _sine_amplitude(tw, uw, f),
            "oscillation_growth": growth, "oscillation_floor": floor}


def oscillation_headline(metrics: Any) -> str:
    """What a report prints for a run that ends in a sustained oscillation (the
    :func:`sustained_oscillation` fields of ``metrics``): ``ENDS IN A SUSTAINED OSCILLATION at
    f Hz (torque, strain amplitudes)``; empty when it does not."""
    if not metrics.get("oscillating"):
        return ""
    return (f"ENDS IN A SUSTAINED OSCILLATION at {metrics['oscillation_frequency_hz']:.1f} Hz "
            f"(torque +-{metrics['oscillation_torque_amplitude_nm']:.2g} N m, strain "
            f"+-{metrics['oscillation_strain_amplitude']:.2g})")


def _one_step(t, q, q_ref, torque, k0, k1, r_from, *, q_true, strain, strain_true,
              strain_band, settle_band, steady_window_s, dwell_s) -> dict[str, Any]:
    """Metrics of the step at sample k0, over the samples [k0, k1) until the next step."""
    seg = slice(k0, k1)
    t_step = float(t[k0])
    ta, qa = t[seg] - t_step, q[seg]
    r_to = float(q_ref[k0])
    step = r_to - r_from
    # The steady state is the last steady_window_s of this step (all of it if it is shorter).
    window = ta >= ta[-1] - steady_window_s
    out: dict[str, Any] = {"step_time_s": t_step, "step_from_deg": math.degrees(r_from),
                           "step_to_deg": math.degrees(r_to)}
    if step != 0:
        progress = (qa - r_from) / step
        i10 = np.flatnonzero(progress >= 0.1)
        i90 = np.flatnonzero(progress >= 0.9)
        out["rise_time_s"] = (float(ta[i90[0]] - ta[i10[0]]) if i10.size and i90.size else None)
        out["overshoot_pct"] = float(max(0.0, (progress.max() - 1.0) * 100.0))
        inside = np.abs(qa - r_to) <= settle_band * abs(step)
        out["settling_time_s"] = _clean(_first_time_inside_for_good(ta, inside))
    else:
        out["rise_time_s"] = None
        out["overshoot_pct"] = 0.0
        out["settling_time_s"] = 0.0
    out["steady_state_error_deg"] = float(np.degrees(np.mean(np.abs(qa[window] - r_to))))
    if q_true is not None:
        out["steady_state_error_true_deg"] = float(
            np.degrees(np.mean(np.abs(q_true[seg][window] - r_to))))
    out["peak_torque_nm"] = float(np.max(np.abs(torque[seg])))
    if strain is not None:
        settle, rms, _ = _vibration(ta, strain[seg], window, strain_band, dwell_s)
        out["vibration_settling_time_s"], out["strain_rms"] = settle, rms
    else:
        out["vibration_settling_time_s"] = out["strain_rms"] = None
    if strain_true is not None:
        settle, rms, _ = _vibration(ta, strain_true[seg], window, strain_band, dwell_s)
        out["vibration_settling_time_true_s"], out["strain_rms_true"] = settle, rms
    return out


def step_metrics(t: Any, q: Any, q_ref: Any, torque: Any, strain: Any = None, *,
                 strain_estimate: Any = None, solve_times_s: Any = None, qp_failures: int = 0,
                 torque_limit: float = math.inf, strain_band: float = 1.4e-5,
                 settle_band: float = SETTLE_BAND, steady_window_s: float = STEADY_WINDOW_S,
                 q_true: Any = None, strain_true: Any = None,
                 hub_range_deg: float = HUB_RANGE_DEG,
                 strain_noise_std: float | None = None,
                 vibration_dwell_s: float = DEFAULT_VIBRATION_DWELL_S) -> dict[str, Any]:
    """Metrics of every set-point step of a run; the top level holds the worst step's.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s], increasing.
    q : array_like, shape (N,)
        Hub angle as measured (encoder) [rad]: all angle metrics use it.
    q_ref : array_like, shape (N,)
        Set-point [rad]; each change starts a step.
    torque : array_like, shape (N,)
        Applied torque [N m].
    strain : array_like, shape (N,), optional
        Measured strain at the gauge (bias removed) [-]: ``vibration_settling_time_s``.
    strain_estimate : array_like, shape (N,), optional
        The observer's strain estimate, compared with ``strain_true`` if given, else ``strain``,
        after the last step.
    solve_times_s : array_like, optional
        Controller step times [s].
    qp_failures : int
        Number of steps where the failure policy was used.
    torque_limit : float
        Actuator limit [N m]; ``torque_limit_exceeded`` when ``|torque|`` goes above it (+1e-9).
    strain_band : float
        Half-width of the vibration detection band [-] (paper: +-70 mV, i.e. 0.07 V divided by
        the gauge gain in V per unit strain). The band is centred on the mean strain over the last
        ``steady_window_s`` of the step (the static gravity bending at the new angle).
    settle_band : float
        Settling band as a fraction of the step size (0.02: the 2 % band).
    steady_window_s : float
        Length of the final window of each step that gives its steady-state values.
    q_true : array_like, shape (N,), optional
        True hub angle (simulation) [rad]: adds ``steady_state_error_true_deg``.
    strain_true : array_like, shape (N,), optional
        Noise-free strain (simulation) [-]: adds ``vibration_settling_time_true_s`` and
        ``strain_rms_true``.
    hub_range_deg : float
        Mechanical range [deg]: ``range_exceeded`` when ``|q|`` (and ``|q_true|``) left it.
    strain_noise_std : float, optional
        The strain sensor's white-noise std [-], the floor of the oscillation metric. Default:
        ``STRAIN_NOISE_VOLTS`` scaled as ``strain_band`` is (``strain_band *
        STRAIN_NOISE_VOLTS / DETECTION_BAND_VOLTS``).
    vibration_dwell_s : float
        The dwell of `vibration_settling_time` [s]: the link's `vibration_dwell_s` (default:
        Table I's, `DEFAULT_VIBRATION_DWELL_S`).

    Returns
    -------
    dict
        Per step (``STEP_FIELDS``, in the list ``steps``):
        ``rise_time_s`` (10-90 %), ``overshoot_pct`` (of the step size), ``settling_time_s``
        (2 % band), ``steady_state_error_deg`` (mean |error| of ``q`` over the final window;
        ``steady_state_error_true_deg`` of ``q_true``), ``peak_torque_nm`` (over the step),
        ``vibration_settling_time_s`` (`vibration_settling_time` of the measured strain),
        ``strain_rms`` (about the final value). At the top level, each of
        `WORST_STEP_FIELDS` is the worst over the steps (the largest; None, never reached,
        before any number) and ``worst_step`` maps it to its step's index in ``steps`` (the
        first such step on a tie); ``vibration_dwell_s`` is the dwell used. Over the run: ``peak_torque_nm``,
        ``torque_limit_exceeded``, ``range_exceeded``, ``max_abs_angle_deg``,
        ``encoder_resolution_floor_deg`` (half a count), ``estimation_error_rms`` (RMS of
        estimate - true over RMS of the true strain deviation, after the last step),
        ``solve_time_us_median``, ``solve_time_us_p99``, ``qp_failures``, and the
        `sustained_oscillation` fields over the last ``steady_window_s`` of the run (on
        ``strain_true`` if given, else ``strain``; ``oscillating`` None without a strain).
        Times are measured from the step; a value is None when the response never got there.
    """
    t = _vector("t", t, None)
    n = t.size
    if n < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("t: expected at least 2 strictly increasing sample times")
    q = _vector("q", q, n)
    q_ref = _vector("q_ref", q_ref, n)
    torque = _vector("torque", torque, n)
    q_true = _optional_vector("q_true", q_true, n)
    strain = _optional_vector("strain", strain, n)
    strain_true = _optional_vector("strain_true", strain_true, n)
    if not 0 < settle_band < 1:
        raise ValueError(f"settle_band: must be in (0, 1), got {settle_band}")
    if not strain_band > 0:
        raise ValueError(f"strain_band: must be > 0, got {strain_band}")
    if not (steady_window_s > 0 and math.isfinite(steady_window_s)):
        raise ValueError(f"steady_window_s: must be a finite number > 0, got {steady_window_s}")
    if not hub_range_deg > 0:
        raise ValueError(f"hub_range_deg: must be > 0, got {hub_range_deg}")
    if not (math.isfinite(vibration_dwell_s) and vibration_dwell_s >= 0):
        raise ValueError(f"vibration_dwell_s: must be a finite number >= 0, got "
                         f"{vibration_dwell_s}")

    changes = np.flatnonzero(np.diff(q_ref) != 0) + 1
    starts = [int(k) for k in changes] if changes.size else [0]
    ends = starts[1:] + [n]
    steps = []
    for k0, k1 in zip(starts, ends):
        r_from = float(q_ref[k0 - 1]) if k0 > 0 else float(q[0])
        steps.append(_one_step(t, q, q_ref, torque, k0, k1, r_from, q_true=q_true, strain=strain,
                               strain_true=strain_true, strain_band=strain_band,
                               settle_band=settle_band, steady_window_s=steady_window_s,
                               dwell_s=vibration_dwell_s))

    out: dict[str, Any] = {}
    worst_step: dict[str, int] = {}
    for key in WORST_STEP_FIELDS:
        if key not in steps[0]:
            continue
        # None (never got there) ranks above every number; the first of equals wins.
        rank = [math.inf if s[key] is None else s[key] for s in steps]
        i = int(np.argmax(rank))
        out[key], worst_step[key] = steps[i][key], i
    out["worst_step"] = worst_step
    out["vibration_dwell_s"] = float(vibration_dwell_s)
    out["peak_torque_nm"] = float(np.max(np.abs(torque)))
    out["torque_limit_exceeded"] = bool(np.max(np.abs(torque)) > torque_limit + 1e-9)
    angles = np.abs(q) if q_true is None else np.maximum(np.abs(q), np.abs(q_true))
    out["max_abs_angle_deg"] = float(np.degrees(angles.max()))
    out["range_exceeded"] = bool(out["max_abs_angle_deg"] > hub_range_deg)
    out["encoder_resolution_floor_deg"] = ENCODER_HALF_COUNT_DEG

    reference = strain_true if strain_true is not None else strain
    if strain_estimate is not None and reference is not None:
        est = _vector("strain_estimate", strain_estimate, n)
        after = slice(starts[-1], n)
        window = t[after] >= t[-1] - steady_window_s
        dev = reference[after] - float(np.mean(reference[after][window]))
        err = est[after] - reference[after]
        ref = float(np.sqrt(np.mean(dev ** 2)))
        out["estimation_error_rms"] = float(np.sqrt(np.mean(err ** 2)) / ref) if ref > 0 else None
    else:
        out["estimation_error_rms"] = None

    if solve_times_s is not None and np.asarray(solve_times_s).size:
        st = np.asarray(solve_times_s, dtype=float).reshape(-1) * 1e6
        out["solve_time_us_median"] = float(np.median(st))
        out["solve_time_us_p99"] = float(np.percentile(st, 99))
    else:
        out["solve_time_us_median"] = None
        out["solve_time_us_p99"] = None
    out["qp_failures"] = int(qp_failures)
    judged = (strain_true, "strain_true") if strain_true is not None else (strain, "strain")
    if judged[0] is not None and t.size >= 20:
        noise = (strain_noise_std if strain_noise_std is not None
                 else strain_band * STRAIN_NOISE_VOLTS / DETECTION_BAND_VOLTS)
        out.update(sustained_oscillation(t, judged[0], torque, noise_std=noise,
                                         window_s=max(steady_window_s, 20.5 * float(t[1] - t[0]))))
        out["oscillation_judged_on"] = judged[1]
    else:
        out.update(dict.fromkeys(OSCILLATION_FIELDS))
    out["steps"] = steps
    return out
