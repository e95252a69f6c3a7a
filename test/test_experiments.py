"""The paper's experiments reproduced offline: plant (nonlinear, sensors) + observer + controller."""
import json
import math

import pytest

from flexlink_sim.experiment import run_closed_loop
from flexlink_sim.experiment_cli import main
from flexlink_control.scenarios import PRESETS, load_scenario

TWO_COUNTS_DEG = 2 * 360.0 / 16000  # 0.045 deg


@pytest.fixture(scope="module")
def lq_vs_mpc():
    sc = PRESETS["lq-vs-mpc"]
    return {c: run_closed_loop(sc, c).metrics for c in ("mpc", "lq")}


@pytest.mark.parametrize("name", ["test1", "test2"])
def test_table_ii_tests_meet_the_paper_claims(name):
    m = run_closed_loop(PRESETS[name], "mpc", duration_s=5.0).metrics
    assert m["steady_state_error_deg"] < TWO_COUNTS_DEG
    assert m["overshoot_pct"] < 10.0        # "very small overshoot": we see ~2-5 %
    assert m["torque_limit_exceeded"] is False
    assert m["vibration_settling_time_s"] is not None and m["vibration_settling_time_s"] < 3.0
    assert m["estimation_error_rms"] < 0.3  # observer strain vs true strain, relative RMS
    assert m["qp_failures"] <= 5


def test_mpc_beats_lq_at_equal_rise_time(lq_vs_mpc):
    mpc, lq = lq_vs_mpc["mpc"], lq_vs_mpc["lq"]
    # config/lq.yaml was tuned to the MPC's rise time; 20 % covers later retuning drift.
    assert lq["rise_time_s"] == pytest.approx(mpc["rise_time_s"], rel=0.2)
    assert mpc["overshoot_pct"] < lq["overshoot_pct"]
    assert mpc["settling_time_s"] < lq["settling_time_s"]
    assert mpc["vibration_settling_time_s"] < lq["vibration_settling_time_s"]


def test_cli_writes_json_and_plot(tmp_path):
    steps = tmp_path / "steps.yaml"
    steps.write_text("duration_s: 1.5\ncontrollers: [mpc, lq]\nsteps:\n"
                     "  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.2, q_ref_deg: 3.0}\n")
    out, png = tmp_path / "m.json", tmp_path / "p.png"
    assert main(["--scenario", str(steps), "--json", str(out), "--plot", str(png), "--no-progress"]) == 0
    data = json.loads(out.read_text())
    assert set(data) == {"mpc", "lq"} and "rise_time_s" in data["mpc"]
    assert png.stat().st_size > 10_000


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
