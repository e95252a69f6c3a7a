"""The oscillation metric (metrics.sustained_oscillation, and its fields in step_metrics).

Synthetic signals with a known answer (a sinusoid of known frequency and amplitude in white
noise; noise alone; a decaying vibration), then real closed loops of the simulated rig: the
paper's preset on the issue's plant EJ -5 %, Jh +10 % with the Table I model (a limit cycle at
the third free-hub mode, ~86 Hz) and on Table I itself (no oscillation).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from flexlink_control.metrics import (DETECTION_BAND_VOLTS, OSCILLATION_FLOOR_SIGMAS, OSCILLATION_MIN_CYCLES,
                                      STRAIN_NOISE_VOLTS, step_metrics, sustained_oscillation)
from flexlink_control.scenarios import get_scenario
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_sim.experiment import run_closed_loop

DT = 1e-3
SIGMA = 2.4e-6          # the simulated gauge's white noise, 12 mV at 5000 V per strain


def _t(duration=2.0):
    return np.arange(int(round(duration / DT))) * DT


def test_a_sinusoid_in_noise_is_found_with_its_frequency_and_amplitude():
    rng = np.random.default_rng(1)
    t = _t()
    strain = 2e-5 * np.sin(2 * math.pi * 86.3 * t + 0.4) + rng.normal(0, SIGMA, t.size) + 1e-4
    torque = 0.9 * np.sin(2 * math.pi * 86.3 * t - 1.0) + 0.5
    out = sustained_oscillation(t, strain, torque, noise_std=SIGMA)
    assert out["oscillating"] is True
    # 0.5 s window: the fit's frequency resolution is a tenth of its 2 Hz bin, 0.2 Hz; the
    # amplitude's noise is sigma sqrt(2/N) = 0.03 sigma (N = 500) plus the 0.1-bin detuning.
    assert out["oscillation_frequency_hz"] == pytest.approx(86.3, abs=0.2)
    assert out["oscillation_strain_amplitude"] == pytest.approx(2e-5, rel=0.02)
    assert out["oscillation_torque_amplitude_nm"] == pytest.approx(0.9, rel=0.02)
    assert out["oscillation_growth"] == pytest.approx(1.0, abs=0.05)


def test_noise_alone_and_a_sinusoid_below_the_floor_are_not_oscillations():
    rng = np.random.default_rng(2)
    t = _t()
    noise = rng.normal(0, SIGMA, t.size)
    assert sustained_oscillation(t, noise, 0 * t, noise_std=SIGMA)["oscillating"] is False
    weak = noise + 0.5 * OSCILLATION_FLOOR_SIGMAS * SIGMA * np.sin(2 * math.pi * 40 * t)
    out = sustained_oscillation(t, weak, 0 * t, noise_std=SIGMA)
    assert out["oscillating"] is False
    assert out["oscillation_strain_amplitude"] < out["oscillation_floor"]


def test_a_decaying_vibration_is_not_sustained():
    # 16 Hz, damping 2.7 %: over the last 0.25 s it decays to exp(-0.027 * 2 pi 16 * 0.25) =
    # 0.51 of itself, below the 0.8 of a sustained oscillation, though well above the floor
    # (a 0.7 s record: the window is its 0.2-0.7 s, where the amplitude is still ~5e-5).
    t = _t(0.7)
    strain = 1e-4 * np.exp(-0.027 * 2 * math.pi * 16 * t) * np.sin(2 * math.pi * 16 * t)
    out = sustained_oscillation(t, strain, 0 * t, noise_std=SIGMA)
    assert out["oscillation_strain_amplitude"] > out["oscillation_floor"]
    assert out["oscillation_growth"] == pytest.approx(0.51, abs=0.05)
    assert out["oscillating"] is False


def test_a_slow_transient_in_the_window_is_not_an_oscillation():
    # A run cut short mid-step: the last 0.5 s is the rise of a 0.7 s-period response (a ramp
    # bending over), far above the floor and "growing", but a single slow swing: the dominant
    # frequency (~2 Hz) gives one cycle in the window, below OSCILLATION_MIN_CYCLES.
    t = _t(0.6)
    strain = 2e-4 * np.sin(2 * math.pi * 1.4 * t) * t
    out = sustained_oscillation(t, strain, 0 * t, noise_std=SIGMA)
    assert out["oscillation_strain_amplitude"] > out["oscillation_floor"]
    assert out["oscillation_frequency_hz"] * 0.5 < OSCILLATION_MIN_CYCLES
    assert out["oscillating"] is False


def test_bad_input_is_refused():
    t = _t(0.01)
    with pytest.raises(ValueError, match="at least 20"):
        sustained_oscillation(t, 0 * t, 0 * t, noise_std=SIGMA)
    with pytest.raises(ValueError, match="noise_std"):
        sustained_oscillation(_t(), 0 * _t(), 0 * _t(), noise_std=0.0)


def test_step_metrics_floor_follows_the_band_and_the_judged_signal():
    t = _t()
    r = np.zeros_like(t)
    band = DETECTION_BAND_VOLTS / 5000.0
    m = step_metrics(t, r, r, r, r, strain_band=band)
    assert m["oscillation_floor"] == pytest.approx(
        OSCILLATION_FLOOR_SIGMAS * band * STRAIN_NOISE_VOLTS / DETECTION_BAND_VOLTS)
    assert m["oscillation_judged_on"] == "strain"
    assert step_metrics(t, r, r, r, r, strain_true=r)["oscillation_judged_on"] == "strain_true"
    assert step_metrics(t, r, r, r)["oscillating"] is None


def _plant(**relative):
    nominal = LinkParameters()
    d = nominal.to_dict()
    changes = {k: d[k] * (1.0 + v) for k, v in relative.items()}
    if "flexural_stiffness" in relative:
        changes["young_modulus"] = d["young_modulus"] * (1.0 + relative["flexural_stiffness"])
    return FlexibleLinkModel(nominal.replace(**changes))


@pytest.mark.parametrize("relative, oscillates", [
    ({"flexural_stiffness": -0.05, "hub_inertia": 0.1}, True),
    ({}, False),
])
def test_real_runs_of_the_paper_preset(relative, oscillates):
    run = run_closed_loop(get_scenario("test1"), "mpc", model=_plant(**relative),
                          controller_model=FlexibleLinkModel(LinkParameters()),
                          settings="mpc_test1")
    m = run.metrics
    assert m["oscillating"] is oscillates
    if oscillates:
        # The third free-hub mode (91 Hz on Table I) moved down by the stiffness and hub errors;
        # the torque chatters by about +-1 N m (the report), far above the floor.
        assert 80.0 < m["oscillation_frequency_hz"] < 90.0
        assert m["oscillation_torque_amplitude_nm"] > 0.5
        assert m["oscillation_strain_amplitude"] > 5 * m["oscillation_floor"]
    else:
        assert m["oscillation_strain_amplitude"] < m["oscillation_floor"]
