"""The paper's experiments reproduced offline: plant (nonlinear, sensors) + observer + controller."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_model.parameters import save_parameters
from flexlink_sim.experiment import run_closed_loop
from flexlink_sim.experiment_cli import main
from flexlink_control.scenarios import PRESETS, load_scenario

TWO_COUNTS_DEG = 2 * 360.0 / 16000  # 0.045 deg


@pytest.fixture(scope="module")
def lq_vs_mpc():
    """The MPC and both LQ variants (eq. 29 with the elastic weight, and angle-only), each
    preset tuned to the MPC's rise time with --tune-lq."""
    sc = PRESETS["lq-vs-mpc"]
    out = {c: run_closed_loop(sc, c).metrics for c in ("mpc", "lq")}
    out["lq_angle_only"] = run_closed_loop(sc, "lq", settings="lq_angle_only").metrics
    return out


@pytest.mark.parametrize("name", ["test1", "test2"])
def test_table_ii_tests_meet_the_paper_claims(name):
    m = run_closed_loop(PRESETS[name], "mpc", duration_s=5.0).metrics
    # The simulated gauge (12 mV rms, the band 5.8 sigma above it): the measured vibration time
    # lies within one dwell (0.52 s) of the noise-free one, the margin of the dwell rule (a
    # noise exit within a dwell of the vibration's end belongs to it; a later lone one is not
    # counted): 0.01-0.06 s later over 6 noise seeds of 10 s runs, 0.19 s in this 5 s run.
    late = m["vibration_settling_time_s"] - m["vibration_settling_time_true_s"]
    assert abs(late) <= m["vibration_dwell_s"]
    assert len(m["steps"]) == 1 and m["range_exceeded"] is False
    assert m["steady_state_error_deg"] < TWO_COUNTS_DEG          # measured (encoder)
    assert m["steady_state_error_true_deg"] < TWO_COUNTS_DEG
    assert m["overshoot_pct"] < 10.0        # "very small overshoot": we see ~2-5 %
    assert m["torque_limit_exceeded"] is False
    assert m["vibration_settling_time_s"] is not None and m["vibration_settling_time_s"] < 3.0
    assert m["estimation_error_rms"] < 0.3  # observer strain vs true strain, relative RMS
    assert m["qp_failures"] <= 5


@pytest.mark.parametrize("name", ["test1", "test2"])
def test_the_measured_vibration_time_ignores_isolated_noise_peaks_on_a_noisy_gauge(name):
    """A gauge noisier than the simulated one (20 mV rms white, the +-70 mV band 3.5 sigma
    above it: a white-noise sample outside the band every ~2 s, the bursts more often): the
    last exit from the band (no dwell) is a noise peak seconds after the vibration ended,
    while the dwell rule's measured time stays within one dwell (0.52 s) of the noise-free one.
    One dwell is the margin: a noise exit within a dwell of the vibration's end belongs to it
    (it cannot be told apart), a later lone one is ignored. Seed 0, the first tried (on seeds
    1-3 the rule gave 0.06-0.32 s, but 1.4 s (Test 1) and 1.7 s (Test 2) on seed 3, where noise
    exits chained less than a dwell apart: docs/fidelity.md)."""
    from flexlink_control.metrics import vibration_settling_time
    from flexlink_sim.rig import RigConfig
    from flexlink_sim.sensors import StrainNoise
    run = run_closed_loop(PRESETS[name], "mpc", duration_s=5.0,
                          rig_config=RigConfig(seed=0, noise=StrainNoise(white_std_v=0.02)))
    m = run.metrics
    late = m["vibration_settling_time_s"] - m["vibration_settling_time_true_s"]
    assert abs(late) <= m["vibration_dwell_s"]
    k0 = int(np.flatnonzero(np.diff(run.q_ref))[-1]) + 1
    t, strain = run.t[k0:] - run.t[k0], run.strain[k0:]
    deviation = strain - strain[t >= t[-1] - 0.5].mean()
    last_exit = vibration_settling_time(t, deviation, run.strain_band, 0.0)
    assert last_exit - m["vibration_settling_time_true_s"] > 2.0


@pytest.mark.parametrize("variant", ["lq", "lq_angle_only"])
def test_mpc_beats_lq_on_overshoot_and_settling_at_equal_rise_time(lq_vs_mpc, variant):
    mpc, lq = lq_vs_mpc["mpc"], lq_vs_mpc[variant]
    # Both LQ presets were tuned to the MPC's rise time; 20 % covers later retuning drift.
    assert lq["rise_time_s"] == pytest.approx(mpc["rise_time_s"], rel=0.2)
    assert mpc["overshoot_pct"] < lq["overshoot_pct"]
    assert mpc["settling_time_s"] < lq["settling_time_s"]


def test_the_elastic_weight_is_what_damps_the_lq_vibration(lq_vs_mpc):
    """Eq. 29's weight on u_mid is what damps the link: at the same rise time the paper's LQ
    settles its noise-free strain faster than the angle-only one, and faster than the MPC, so
    the paper's "MPC damps vibration faster" does not reproduce on the noise-free strain
    (docs/fidelity.md); on the measured strain the noise floor brings the times together."""
    mpc, lq, angle = lq_vs_mpc["mpc"], lq_vs_mpc["lq"], lq_vs_mpc["lq_angle_only"]
    assert lq["vibration_settling_time_true_s"] < angle["vibration_settling_time_true_s"]
    assert lq["vibration_settling_time_true_s"] < mpc["vibration_settling_time_true_s"]
    for m in (mpc, lq, angle):
        assert m["vibration_settling_time_s"] is not None


def test_a_multi_step_run_reports_every_step_and_a_hub_that_left_the_range(tmp_path):
    """0 -> +20 -> -22 -> +3 deg: three steps reported; the LQ overshoots the -22 deg step by
    ~18 % of its 42 deg, past the rig's -25 deg stop, and the flag says so (checked against the
    recorded true angle). The top level is the worst step of each metric, not the last: the
    42 deg step (-22 deg) rises slowest (0.28 s against 0.24 s for the others: the torque
    limit), and the first overshoots most."""
    steps = tmp_path / "multi.yaml"
    steps.write_text("duration_s: 6.0\ncontrollers: [lq]\nsteps:\n  - {t: 0.0, q_ref_deg: 0.0}\n"
                     "  - {t: 0.5, q_ref_deg: 20.0}\n  - {t: 2.5, q_ref_deg: -22.0}\n"
                     "  - {t: 4.5, q_ref_deg: 3.0}\n")
    res = run_closed_loop(load_scenario(steps), "lq")
    m = res.metrics
    assert [round(s["step_to_deg"], 6) for s in m["steps"]] == [20.0, -22.0, 3.0]
    assert [round(s["step_from_deg"], 6) for s in m["steps"]] == [0.0, 20.0, -22.0]
    assert m["worst_step"]["rise_time_s"] == 1 and m["worst_step"]["overshoot_pct"] == 0
    assert m["rise_time_s"] == max(s["rise_time_s"] for s in m["steps"])
    assert m["rise_time_s"] > m["steps"][-1]["rise_time_s"]
    assert m["overshoot_pct"] == max(s["overshoot_pct"] for s in m["steps"])
    for key, i in m["worst_step"].items():
        assert m[key] == m["steps"][i][key], key
    true_max = float(np.degrees(np.abs(res.q_true)).max())
    assert true_max > 25.0 and m["range_exceeded"] is True
    assert m["max_abs_angle_deg"] >= true_max


def test_cli_writes_json_and_plot(tmp_path):
    steps = tmp_path / "steps.yaml"
    steps.write_text("duration_s: 1.5\ncontrollers: [mpc, lq]\nsteps:\n"
                     "  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.2, q_ref_deg: 3.0}\n")
    out, png = tmp_path / "m.json", tmp_path / "p.png"
    assert main(["--scenario", str(steps), "--json", str(out), "--plot", str(png), "--no-progress"]) == 0
    data = json.loads(out.read_text())
    assert set(data) == {"mpc", "lq"} and "rise_time_s" in data["mpc"]
    assert len(data["mpc"]["steps"]) == 1 and data["mpc"]["range_exceeded"] is False
    assert png.stat().st_size > 10_000


def test_cli_params_and_model_params_run_another_link_and_a_mismatched_model(tmp_path):
    """--params sets the plant and the controllers' model; --model-params only the model. A
    heavier hub in the plant than in the controller's model must change the response; a hub
    ten times the model's destabilises the default preset (flexlink-robustness: spectral radius
    1.01 at 13 Hz), and the run says so in its exit code."""
    steps = tmp_path / "steps.yaml"
    steps.write_text("duration_s: 1.5\nsteps:\n  - {t: 0.0, q_ref_deg: 0.0}\n"
                     "  - {t: 0.2, q_ref_deg: 3.0}\n")
    nominal, heavy = tmp_path / "nominal.yaml", tmp_path / "heavy.yaml"
    save_parameters(LinkParameters(), nominal)
    # +50 %: inside what the default preset (mpc_robust) holds with a disk margin of 0.5.
    save_parameters(LinkParameters(hub_inertia=0.0075), heavy)
    results = {}
    for name, args in {"nominal": ["--params", nominal],
                       "mismatch": ["--params", heavy, "--model-params", nominal]}.items():
        out = tmp_path / f"{name}.json"
        assert main(["--scenario", str(steps), "--json", str(out), "--no-progress", *map(str, args)]) == 0
        results[name] = json.loads(out.read_text())["mpc"]
    # The same controller on a hub heavier than it thinks: a different response.
    assert results["mismatch"]["rise_time_s"] != results["nominal"]["rise_time_s"]
    assert not results["mismatch"]["oscillating"]
    far = tmp_path / "far.yaml"
    save_parameters(LinkParameters(hub_inertia=0.05), far)
    out = tmp_path / "far.json"
    assert main(["--scenario", str(steps), "--json", str(out), "--no-progress", "--params",
                 str(far), "--model-params", str(nominal)]) == 1
    assert json.loads(out.read_text())["mpc"]["oscillating"] is True
    assert main(["--scenario", str(steps), "--no-progress", "--params", str(tmp_path / "no.yaml")]) == 2


@pytest.mark.parametrize("text, match", [
    ("steps:\n  - {t: 0.0, q_ref_deg: 40.0}\n", "outside the rig's range"),
    ("steps:\n  - {t: 0.5, q_ref_deg: 1.0}\n", "first step must be at t = 0"),
    ("steps:\n  - {t: 0.0, q_ref_deg: 1.0}\n  - {t: 0.0, q_ref_deg: 2.0}\n", "increase by at least"),
    ("steps: []\n", "non-empty"),
    ("stepz: []\n", "unknown key"),
    ("steps:\n  - {t: 0.0, angle: 1.0}\n", "exactly the keys"),
])
def test_bad_scenario_files_are_rejected(tmp_path, text, match):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_scenario(path)
    assert main(["--scenario", str(path), "--no-progress"]) == 2


@pytest.mark.parametrize("base_weights", [(0.0, 1000.0), (10000.0, 1000.0)])
def test_tune_lq_scales_all_weights_by_one_factor(tmp_path, base_weights):
    """--tune-lq tunes one common factor on Q_y and Q_w: the u_mid : q : integral ratios and R
    of the preset it starts from stay (a zero u_mid weight stays zero), and the rise time moves
    towards a target 40 % faster than the preset's (three bisection steps, 3 deg step): that
    needs heavier weights, a scale above 1."""
    from flexlink_control.lq import LQSettings
    from flexlink_sim.experiment import tune_lq_rise_time
    steps = tmp_path / "short.yaml"
    steps.write_text("duration_s: 1.2\ncontrollers: [lq]\nsteps:\n  - {t: 0.0, q_ref_deg: 0.0}\n"
                     "  - {t: 0.2, q_ref_deg: 3.0}\n")
    scenario = load_scenario(steps)
    base = LQSettings(q_weights=base_weights, integral_weight=3000.0)
    base_rise = run_closed_loop(scenario, "lq", settings=base).metrics["rise_time_s"]
    target = 0.6 * base_rise
    tuned, rise = tune_lq_rise_time(target, scenario, base, iterations=3)
    scale = tuned.q_weights[1] / base.q_weights[1]
    assert scale > 1.0 and tuned.r_weight == base.r_weight
    assert tuned.q_weights[0] == pytest.approx(base.q_weights[0] * scale, rel=1e-12)
    assert tuned.integral_weight == pytest.approx(base.integral_weight * scale, rel=1e-12)
    assert abs(rise - target) < abs(base_rise - target)


def test_cli_refuses_tune_lq_without_both_controllers(capsys):
    """--tune-lq without an MPC to tune to, or without an LQ to tune, could not take effect."""
    assert main(["--scenario", "lq-vs-mpc", "--controllers", "lq", "--tune-lq", "--no-progress"]) == 2
    assert "needs both mpc and lq" in capsys.readouterr().err


def test_cli_settings_flags_come_from_the_controller_registry(tmp_path, monkeypatch, capsys):
    """Each registered controller has its --<name>-settings flag (a new entry gets one without
    an edit of the CLI), and the flag reaches that controller's run: the LQ run with its
    angle-only preset (no weight on the elastic displacement) differs from the default one's."""
    import dataclasses

    from flexlink_sim import experiment_cli
    extra = dataclasses.replace(experiment_cli.CONTROLLERS["lq"], name="lq-copy")
    monkeypatch.setitem(experiment_cli.CONTROLLERS, "lq-copy", extra)
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "--lq-copy-settings" in capsys.readouterr().out
    monkeypatch.delitem(experiment_cli.CONTROLLERS, "lq-copy")
    steps = tmp_path / "steps.yaml"
    steps.write_text("duration_s: 0.6\ncontrollers: [lq]\nsteps:\n"
                     "  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.1, q_ref_deg: 3.0}\n")
    runs = {}
    for preset in ("lq", "lq_angle_only"):
        out = tmp_path / f"{preset}.json"
        assert main(["--scenario", str(steps), "--json", str(out), "--no-progress",
                     "--lq-settings", preset]) == 0
        runs[preset] = json.loads(out.read_text())["lq"]
    # The whole metrics differ (the angle metrics alone may not: the encoder quantises the hub
    # angle to 0.0225 deg, and a 3 deg step can peak at the same count with both presets).
    assert runs["lq"] != runs["lq_angle_only"]


def test_a_controller_whose_run_diverges_is_reported_and_the_others_kept(tmp_path, capsys):
    """On a glass-fibre link with almost no damping (alpha 0, beta 5e-6; the file's 0.3 and
    2e-4 otherwise), an LQ with gains far beyond its preset's (r 1e-4, angle weight 1e8) pumps
    the link's modes at the torque limit until an elastic displacement passes the simulator's
    0.5 m (about 1.1 s after the step): SimulationDiverged. The MPC's run of the same command
    is kept whole, the LQ's entry says why it failed, the exit code is 1 and the command ends
    without a traceback (main returns)."""
    from flexlink_model import load_parameters
    link = tmp_path / "glass_light.yaml"
    save_parameters(load_parameters(Path(__file__).resolve().parents[2] / "config"
                                    / "link_glass_fibre.yaml").replace(
        rayleigh_alpha=0.0, rayleigh_beta=5e-6), link)
    wild = tmp_path / "lq_wild.yaml"
    wild.write_text("q_weights: [1.0e+9, 1.0e+8]\nintegral_weight: 1.0e+8\nr_weight: 1.0e-4\n"
                    "torque_min: -10.0\ntorque_max: 10.0\ntorque_rate_max: 10.0\n"
                    "feedforward: true\n")
    out = tmp_path / "m.json"
    code = main(["--scenario", "test1", "--controllers", "mpc", "lq", "--params", str(link),
                 "--lq-settings", str(wild), "--duration", "2", "--no-progress",
                 "--json", str(out)])
    assert code == 1
    data = json.loads(out.read_text())
    assert data["lq"]["failed"] is True and data["lq"]["error"].startswith("SimulationDiverged")
    assert "elastic displacement" in data["lq"]["error"]
    assert data["mpc"]["failed"] is False and data["mpc"]["rise_time_s"] is not None
    assert len(data["mpc"]["steps"]) == 1
    assert "1 of 2 controller run(s) failed: lq" in capsys.readouterr().err
