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
    entry of ``steps`` has the analytic tau ln 9 rise and tau ln 50 settling; the top level is
    the last step."""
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
    assert m["step_time_s"] == pytest.approx(3.0) and m["rise_time_s"] == m["steps"][1]["rise_time_s"]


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


def test_vibration_metric_on_the_measured_strain_sees_the_noise():
    """Noise-free strain: a 16 Hz oscillation with a 0.2 s decay that falls inside a 1e-5 band at
    0.2 ln 10 = 0.46 s after the step. The measured strain is the same plus one 2e-5 spike at
    t = 2.0 s: its band time is then 1.5 s (the sample after the spike), the true one unchanged."""
    t = np.arange(0, 4, 1e-3)
    r = np.where(t >= 0.5, 1.0, 0.0)
    true = 1e-4 * np.exp(-(t - 0.5).clip(0) / 0.2) * np.sin(2 * np.pi * 16 * t) * (t >= 0.5)
    measured = true.copy()
    measured[np.argmin(np.abs(t - 2.0))] += 2e-5
    m = step_metrics(t, r, r, np.zeros_like(t), measured, strain_true=true, strain_band=1e-5)
    assert 0.40 < m["vibration_settling_time_true_s"] <= 0.2 * math.log(10) + 1e-3
    assert m["vibration_settling_time_s"] == pytest.approx(1.5 + 1e-3, abs=1e-6)
    assert m["strain_rms"] > m["strain_rms_true"]
