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
