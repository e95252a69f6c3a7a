"""Step-response metrics of a closed-loop run: the fields of the metrics JSON.

A pure function of arrays, shared by the offline experiment (`flexlink_sim.experiment`) and the
report of recorded bags, so both give the same numbers for the same signals.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["step_metrics", "METRIC_FIELDS", "DETECTION_BAND_VOLTS"]

#: Half-width of the strain signal's detection band [V] (paper section VII: +-70 mV).
DETECTION_BAND_VOLTS = 0.070

METRIC_FIELDS = (
    "rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_deg", "peak_torque_nm",
    "torque_limit_exceeded", "vibration_settling_time_s", "strain_rms", "estimation_error_rms",
    "solve_time_us_median", "solve_time_us_p99", "qp_failures",
)


def _vector(name: str, value: Any, n: int | None) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1) if value is not None else None
    if arr is None:
        raise ValueError(f"{name}: required")
    if n is not None and arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},) like t, got {arr.shape}")
    return arr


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


def step_metrics(t: Any, q: Any, q_ref: Any, torque: Any, strain: Any = None, *,
                 strain_estimate: Any = None, solve_times_s: Any = None, qp_failures: int = 0,
                 torque_limit: float = math.inf, strain_band: float = 1.4e-5,
                 settle_band: float = 0.02, steady_window_s: float = 0.5) -> dict[str, Any]:
    """Metrics of the *last* set-point step of a run.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times [s], increasing.
    q, q_ref : array_like, shape (N,)
        Hub angle and its set-point [rad].
    torque : array_like, shape (N,)
        Applied torque [N m].
    strain : array_like, shape (N,), optional
        Strain at the gauge (true or measured) [-].
    strain_estimate : array_like, shape (N,), optional
        The observer's strain estimate, compared with ``strain`` after the step.
    solve_times_s : array_like, optional
        Controller step times [s].
    qp_failures : int
        Number of steps where the failure policy was used.
    torque_limit : float
        Actuator limit [N m]; ``torque_limit_exceeded`` when ``|torque|`` goes above it (+1e-9).
    strain_band : float
        Half-width of the vibration detection band [-] (paper: +-70 mV, i.e. 0.07 V divided by
        the gauge gain in V per unit strain). The band is centred on the mean strain over the last
        ``steady_window_s`` (the static gravity bending at the new angle).
    settle_band : float
        Settling band as a fraction of the step size (0.02: the 2 % band).
    steady_window_s : float
        Length of the final window that gives the steady-state values.

    Returns
    -------
    dict
        ``rise_time_s`` (10-90 %), ``overshoot_pct`` (of the step size), ``settling_time_s``
        (2 % band), ``steady_state_error_deg`` (mean |error| over the final window),
        ``peak_torque_nm``, ``torque_limit_exceeded``, ``vibration_settling_time_s``,
        ``strain_rms`` (about the final value, after the step), ``estimation_error_rms``
        (RMS of estimate - true over RMS of true strain deviation, after the step),
        ``solve_time_us_median``, ``solve_time_us_p99``, ``qp_failures``, plus ``step_time_s``,
        ``step_from_deg`` and ``step_to_deg``. Times are measured from the step; a value is None
        when the response never got there.
    """
    t = _vector("t", t, None)
    n = t.size
    if n < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("t: expected at least 2 strictly increasing sample times")
    q = _vector("q", q, n)
    q_ref = _vector("q_ref", q_ref, n)
    torque = _vector("torque", torque, n)
    if not 0 < settle_band < 1:
        raise ValueError(f"settle_band: must be in (0, 1), got {settle_band}")
    if not strain_band > 0:
        raise ValueError(f"strain_band: must be > 0, got {strain_band}")

    changes = np.flatnonzero(np.diff(q_ref) != 0)
    k0 = int(changes[-1] + 1) if changes.size else 0
    t_step = float(t[k0])
    r_from = float(q_ref[k0 - 1]) if k0 > 0 else float(q[0])
    r_to = float(q_ref[-1])
    after = slice(k0, n)
    ta, qa = t[after] - t_step, q[after]
    step = r_to - r_from
    window = t >= t[-1] - steady_window_s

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
    out["steady_state_error_deg"] = float(np.degrees(np.mean(np.abs(q[window] - q_ref[window]))))
    out["peak_torque_nm"] = float(np.max(np.abs(torque)))
    out["torque_limit_exceeded"] = bool(np.max(np.abs(torque)) > torque_limit + 1e-9)

    if strain is not None:
        strain = _vector("strain", strain, n)
        centre = float(np.mean(strain[window]))
        dev = strain[after] - centre
        out["vibration_settling_time_s"] = _clean(_first_time_inside_for_good(ta, np.abs(dev) <= strain_band))
        out["strain_rms"] = float(np.sqrt(np.mean(dev ** 2)))
        if strain_estimate is not None:
            est = _vector("strain_estimate", strain_estimate, n)
            err = est[after] - strain[after]
            ref = float(np.sqrt(np.mean(dev ** 2)))
            out["estimation_error_rms"] = float(np.sqrt(np.mean(err ** 2)) / ref) if ref > 0 else None
        else:
            out["estimation_error_rms"] = None
    else:
        out["vibration_settling_time_s"] = None
        out["strain_rms"] = None
        out["estimation_error_rms"] = None

    if solve_times_s is not None and np.asarray(solve_times_s).size:
        st = np.asarray(solve_times_s, dtype=float).reshape(-1) * 1e6
        out["solve_time_us_median"] = float(np.median(st))
        out["solve_time_us_p99"] = float(np.percentile(st, 99))
    else:
        out["solve_time_us_median"] = None
        out["solve_time_us_p99"] = None
    out["qp_failures"] = int(qp_failures)
    return out
