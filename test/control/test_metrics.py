"""step_metrics on signals whose answers are known in closed form."""
import math

import numpy as np
import pytest

from flexlink_control.metrics import METRIC_FIELDS, step_metrics


def _first_order(tau=0.1, overshoot=0.0):
    t = np.arange(0, 5, 1e-3)
    r = np.where(t >= 1.0, 1.0, 0.0)
    s = np.clip(t - 1.0, 0, None)
    q = r * (1 - np.exp(-s / tau))
    return t, q, r


def test_first_order_response_has_the_analytic_rise_and_settling_times():
    t, q, r = _first_order()
    m = step_metrics(t, q, r, np.zeros_like(t))
    # 10-90 % of 1 - exp(-t/tau): tau ln 9; 2 % band: tau ln 50; 1 ms sampling error.
    assert m["rise_time_s"] == pytest.approx(0.1 * math.log(9), abs=2e-3)
    assert m["settling_time_s"] == pytest.approx(0.1 * math.log(50), abs=2e-3)
    assert m["overshoot_pct"] == 0.0
    assert set(METRIC_FIELDS) <= set(m)


def test_overshoot_torque_and_vibration_band():
    t = np.arange(0, 4, 1e-3)
    r = np.where(t >= 0.5, 2.0, 0.0)
    q = r.copy()
    q[(t > 0.6) & (t < 0.7)] = 2.2  # 10 % overshoot
    strain = 1e-4 * np.exp(-(t - 0.5).clip(0) / 0.2) * np.sin(2 * np.pi * 16 * t) * (t >= 0.5)
    torque = np.where(t < 1.0, 12.0, 1.0)
    m = step_metrics(t, q, r, torque, strain, torque_limit=10.0, strain_band=1e-5,
                     solve_times_s=np.full(t.size, 1e-4), qp_failures=2)
    assert m["overshoot_pct"] == pytest.approx(10.0)
    assert m["torque_limit_exceeded"] is True and m["peak_torque_nm"] == 12.0
    # envelope 1e-4 exp(-t/0.2) falls below 1e-5 at 0.2 ln 10 = 0.46 s (last peak before it).
    assert 0.40 < m["vibration_settling_time_s"] <= 0.2 * math.log(10) + 1e-3
    assert m["solve_time_us_median"] == pytest.approx(100.0) and m["qp_failures"] == 2


def test_never_settling_gives_none_and_bad_shapes_raise():
    t = np.arange(0, 1, 1e-3)
    r = np.where(t >= 0.5, 1.0, 0.0)
    m = step_metrics(t, np.zeros_like(t), r, np.zeros_like(t))
    assert m["settling_time_s"] is None and m["rise_time_s"] is None
    with pytest.raises(ValueError, match="q: expected shape"):
        step_metrics(t, np.zeros(3), r, np.zeros_like(t))


def test_every_step_of_a_multi_step_run_is_reported():
    """0 -> +1 at t = 1 s -> -1 at t = 3 s, each step a first-order response from the previous
    set-point (exp(-2 s / 0.1 s) = 2e-9: the first has settled when the second starts). Each
    entry of ``steps`` has the analytic tau ln 9 rise and tau ln 50 settling."""
    tau = 0.1
    t = np.arange(0, 6, 1e-3)
    r = np.where(t >= 3.0, -1.0, np.where(t >= 1.0, 1.0, 0.0))
    q = np.where(t >= 1.0, 1 - np.exp(-np.clip(t - 1.0, 0, None) / tau), 0.0)
    after2 = t >= 3.0
    q[after2] = 1.0 + (-2.0) * (1 - np.exp(-(t[after2] - 3.0) / tau))
    m = step_metrics(t, q, r, np.zeros_like(t))
    assert [s["step_to_deg"] for s in m["steps"]] == pytest.approx([math.degrees(1), math.degrees(-1)])
    assert m["steps"][1]["step_from_deg"] == pytest.approx(math.degrees(1))
    for s in m["steps"]:
        assert s["rise_time_s"] == pytest.approx(tau * math.log(9), abs=2e-3)
        assert s["settling_time_s"] == pytest.approx(tau * math.log(50), abs=2e-3)
        # The final 0.5 s window of each step: the error is below exp(-1.5 / 0.1) = 3e-7.
        assert s["steady_state_error_deg"] < 1e-4
    assert m["steps"][1]["step_time_s"] == pytest.approx(3.0)


def test_the_top_level_of_a_multi_step_run_is_the_worst_step_of_each_metric():
    """Three first-order steps 0 -> 1 -> -1 -> -0.5 with time constants 0.1, 0.3, 0.05 s: the
    middle step rises and settles slowest (tau ln 9, tau ln 50 with tau = 0.3 s), the first
    overshoots (a 5 % bump added) and the last does not: each top-level field is the worst
    step's, ``worst_step`` says which; a step that never settles (None) is worse than any."""
    t = np.arange(0, 9, 1e-3)
    times, targets, taus = (1.0, 4.0, 7.0), (1.0, -1.0, -0.5), (0.1, 0.3, 0.05)
    r = np.zeros_like(t)
    q = np.zeros_like(t)
    start = 0.0
    for t0, target, tau in zip(times, targets, taus):
        after = t >= t0
        r[after] = target
        q[after] = start + (target - start) * (1 - np.exp(-(t[after] - t0) / tau))
        start = target
    q[(t > 1.5) & (t < 1.6)] = 1.05          # the first step overshoots by 5 %
    m = step_metrics(t, q, r, np.zeros_like(t))
    assert m["rise_time_s"] == pytest.approx(0.3 * math.log(9), abs=2e-3)
    assert m["settling_time_s"] == pytest.approx(0.3 * math.log(50), abs=2e-3)
    assert m["overshoot_pct"] == pytest.approx(5.0)
    assert m["worst_step"]["rise_time_s"] == 1 and m["worst_step"]["settling_time_s"] == 1
    assert m["worst_step"]["overshoot_pct"] == 0
    for key, i in m["worst_step"].items():
        assert m[key] == m["steps"][i][key], key
    q[t >= 7.0] = -1.0                        # the last step never moves: no rise, no settling
    m = step_metrics(t, q, r, np.zeros_like(t))
    assert m["rise_time_s"] is None and m["settling_time_s"] is None
    assert m["worst_step"]["settling_time_s"] == 2


def test_range_exceeded_flags_a_hub_that_left_the_range():
    t = np.arange(0, 3, 1e-3)
    r = np.where(t >= 0.5, math.radians(20.0), 0.0)
    q = r.copy()
    q[(t > 1.0) & (t < 1.1)] = math.radians(26.0)
    assert step_metrics(t, q, r, np.zeros_like(t))["range_exceeded"] is True
    m = step_metrics(t, r, r, np.zeros_like(t))
    assert m["range_exceeded"] is False and m["max_abs_angle_deg"] == pytest.approx(20.0)
    # The true angle counts too (the encoder may miss nothing here, but a simulation knows).
    assert step_metrics(t, r, r, np.zeros_like(t), q_true=q)["range_exceeded"] is True
    assert step_metrics(t, q, r, np.zeros_like(t), hub_range_deg=30.0)["range_exceeded"] is False


def test_measured_and_true_steady_state_error_and_the_encoder_floor():
    """An encoder truncates to whole counts (4000 cpr x4: 0.0225 deg). A true angle 0.3 counts
    above a set-point on a count reads as no error at all; 1.3 counts reads as 1 count. The
    floor reported is half a count."""
    count = 2 * math.pi / 16000
    t = np.arange(0, 2, 1e-3)
    r = np.where(t >= 0.5, 200 * count, 0.0)
    for offset, measured_counts in ((0.3, 0.0), (1.3, 1.0)):
        q_true = np.where(t >= 0.5, r + offset * count, 0.0)
        q_meas = np.floor(q_true / count + 1e-9) * count
        m = step_metrics(t, q_meas, r, np.zeros_like(t), q_true=q_true)
        assert m["steady_state_error_true_deg"] == pytest.approx(math.degrees(offset * count), rel=1e-9)
        assert m["steady_state_error_deg"] == pytest.approx(math.degrees(measured_counts * count),
                                                           abs=1e-12)
    assert m["encoder_resolution_floor_deg"] == pytest.approx(0.01125)


def test_vibration_metric_on_the_measured_strain_ignores_an_isolated_noise_peak():
    """Noise-free strain: a 16 Hz oscillation with a 0.2 s decay that falls inside a 1e-5 band at
    0.2 ln 10 = 0.46 s after the step. The measured strain is the same plus one 2e-5 spike at
    t = 2.0 s, with more than the dwell inside the band on both sides: an isolated peak, so both
    times agree; with no dwell (the last exit) the spike decides (1.5 s after the step)."""
    t = np.arange(0, 4, 1e-3)
    r = np.where(t >= 0.5, 1.0, 0.0)
    true = 1e-4 * np.exp(-(t - 0.5).clip(0) / 0.2) * np.sin(2 * np.pi * 16 * t) * (t >= 0.5)
    measured = true.copy()
    measured[np.argmin(np.abs(t - 2.0))] += 2e-5
    m = step_metrics(t, r, r, np.zeros_like(t), measured, strain_true=true, strain_band=1e-5)
    assert 0.40 < m["vibration_settling_time_true_s"] <= 0.2 * math.log(10) + 1e-3
    assert m["vibration_settling_time_s"] == m["vibration_settling_time_true_s"]
    assert m["strain_rms"] > m["strain_rms_true"]
    m = step_metrics(t, r, r, np.zeros_like(t), measured, strain_band=1e-5, vibration_dwell_s=0.0)
    assert m["vibration_settling_time_s"] == pytest.approx(1.5 + 1e-3, abs=1e-6)


def _ringing(t, f_hz, decay_s, amplitude, offset):
    """A decaying sinusoid on an offset (one side of the band sees the peaks first)."""
    return offset + amplitude * np.exp(-t / decay_s) * np.sin(2 * np.pi * f_hz * t)


def test_a_slow_ringing_is_not_split_into_isolated_peaks():
    """A 3.2 Hz ringing (Test 1's closed loop rings there) with an offset of 0.6 band: only the
    upper peaks leave the band, one per period (0.31 s apart), each for well under the dwell.
    The dwell (two periods of Table I's hub-clamped mode, 0.52 s) is longer than that period,
    so they stay one excursion: the time is the last exit, as with no dwell. The last upper
    peak above the band is found by scanning the analytic signal itself."""
    from flexlink_control.metrics import DEFAULT_VIBRATION_DWELL_S, vibration_settling_time
    t = np.arange(0, 6, 1e-3)
    x = _ringing(t, 3.2, 1.0, 2.0, 0.6)
    last_exit = t[np.flatnonzero(np.abs(x) > 1.0)[-1] + 1]
    assert last_exit > 1.0           # several periods outside: the case the rule must keep
    assert vibration_settling_time(t, x, 1.0, DEFAULT_VIBRATION_DWELL_S) == pytest.approx(last_exit)
    assert vibration_settling_time(t, x, 1.0, 0.0) == pytest.approx(last_exit)
    assert DEFAULT_VIBRATION_DWELL_S > 1 / 3.2


def test_the_dwell_rule_for_peaks_late_excursions_and_the_end_of_the_record():
    """Band 1, dwell 0.5 s, a signal inside but for what is placed: a lone peak with 1 s inside
    on both sides is ignored; a peak 0.3 s (within the dwell) after the last vibration exit
    belongs to it; an excursion that lasts longer than the dwell counts wherever it is; a lone
    peak in the last dwell of the record is still a lone peak; a vibration not yet inside for
    the dwell is not over (None)."""
    from flexlink_control.metrics import vibration_settling_time
    t = np.arange(0, 5, 1e-3)
    at = lambda s: int(round(s / 1e-3))   # noqa: E731
    x = np.zeros_like(t)
    x[at(0.0):at(0.4)] = 2.0                   # the vibration, from the step on: ends at 0.4 s
    assert vibration_settling_time(t, x, 1.0, 0.5) == pytest.approx(0.4)
    y = x.copy(); y[at(2.0)] = 2.0             # lone peak
    assert vibration_settling_time(t, y, 1.0, 0.5) == pytest.approx(0.4)
    y = x.copy(); y[at(0.7)] = 2.0             # within the dwell after the vibration
    assert vibration_settling_time(t, y, 1.0, 0.5) == pytest.approx(0.701)
    y = x.copy(); y[at(2.0):at(2.6)] = 2.0     # 0.6 s outside: a real excursion
    assert vibration_settling_time(t, y, 1.0, 0.5) == pytest.approx(2.6)
    y = x.copy(); y[at(4.8)] = 2.0             # a peak 0.2 s before the end
    assert vibration_settling_time(t, y, 1.0, 0.5) == pytest.approx(0.4)
    y = x.copy(); y[:at(4.7)] = 2.0            # inside for only the last 0.3 s
    assert vibration_settling_time(t, y, 1.0, 0.5) is None
    y = np.zeros_like(t); y[at(0.1)] = 2.0     # a single peak 0.1 s after the step: the
    assert vibration_settling_time(t, y, 1.0, 0.5) == pytest.approx(0.101)   # step's own
    assert vibration_settling_time(t, np.zeros_like(t), 1.0, 0.5) == 0.0
    with pytest.raises(ValueError, match="dwell_s"):
        vibration_settling_time(t, x, 1.0, -1.0)
