"""Monte Carlo and tuning with model error: the plant is drawn, the model stays where it is.

What each run received is judged on its trajectories, not on its inputs: a run's digest (its
hub angle, torque and strains, hashed) must equal that of a run built here directly with
``run_closed_loop(model=<the draw>, controller_model=<the fixed model>)``, and differ from the
old behaviour (the draw used as its own model). The Monte Carlo runs on a real Dask LocalCluster.
"""
from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

from flexlink_control.scenarios import Scenario
from flexlink_model import FlexibleLinkModel, LinkParameters, save_parameters
from flexlink_sim.experiment import run_closed_loop
from flexlink_sim.rig import RigConfig
from flexlink_sim.sweeps import load_uncertainty, sample_parameters

# A 2 deg step, 0.4 s: long enough for the model error to change the torque.
STEPS = "duration_s: 0.4\ncontrollers: [mpc]\nsteps:\n  - {t: 0.0, q_ref_deg: 0.0}\n" \
        "  - {t: 0.05, q_ref_deg: 2.0}\n"
SHORT = Scenario("s", ((0.0, 0.0), (0.05, math.radians(2.0))), 0.4, ("mpc",))
UNCERTAINTY = "uncertainty:\n  hub_inertia: [-0.1, 0.3]\n  flexural_stiffness: 0.05\n"


def _digest(run):
    h = hashlib.sha256()
    for arr in (run.q_true, run.torque, run.strain_true, run.strain):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def test_monte_carlo_draws_the_plant_and_keeps_the_model_on_a_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    from flexlink_sim.experiment_cli import main
    scen, unc = tmp_path / "s.yaml", tmp_path / "u.yaml"
    scen.write_text(STEPS)
    unc.write_text(UNCERTAINTY)
    # The model: a hub 20 % lighter than the plants' nominal (Table I), so "model = nominal
    # plant" and "model = --model-params" differ too.
    model = LinkParameters(hub_inertia=0.004)
    model_file = tmp_path / "model.yaml"
    save_parameters(model, model_file)
    out = tmp_path / "mc.json"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        rc = main(["--scenario", str(scen), "--monte-carlo", "3", "--uncertainty", str(unc),
                   "--model-params", str(model_file), "--scheduler", cluster.scheduler_address,
                   "--seed", "5", "--no-progress", "--json", str(out)])
    report = json.loads(out.read_text())
    assert rc == 0 and report["engine"] == "dask" and report["model"] == str(model_file)
    assert report["model_link"] == model.to_dict()         # the JSON names the held model
    runs = report["mpc"]["runs_detail"]
    draws = sample_parameters(LinkParameters(), load_uncertainty(unc), 3, seed=5)
    assert [r["sample"] for r in runs] == [0, 1, 2]
    assert len({r["digest"] for r in runs}) == 3          # the plant differs per draw
    for r, plant in zip(runs, draws):
        # The draw is named by its relative change, as the summary lists failures.
        assert r["draw"]["hub_inertia"] == pytest.approx(plant.hub_inertia / 0.005 - 1.0)
        assert r["plant_link"] == plant.to_dict()            # ... and each run's drawn plant
        seeded = RigConfig(seed=5 + r["sample"])
        kept = run_closed_loop(SHORT, "mpc", model=FlexibleLinkModel(plant),
                               controller_model=FlexibleLinkModel(model), rig_config=seeded)
        assert r["digest"] == _digest(kept)                # built on the fixed model
        own = run_closed_loop(SHORT, "mpc", model=FlexibleLinkModel(plant), rig_config=seeded)
        assert r["digest"] != _digest(own)                 # not on the draw itself


def test_tune_builds_every_candidate_on_the_given_model():
    """flexlink-tune's worst case on a plant that is not the model: with no draws its worst
    case is the one run on ``link`` with the controller on ``model``."""
    from flexlink_sim.tune import tune
    plant, model = LinkParameters(hub_inertia=0.006), LinkParameters()
    cand = [{"prediction_horizon": 200}]
    result = tune("mpc", plant, {}, SHORT, cand, model=model, workers=1, progress=False)
    from flexlink_control.mpc_settings import MPCSettings
    settings = MPCSettings(prediction_horizon=200)
    kept = run_closed_loop(SHORT, "mpc", model=FlexibleLinkModel(plant),
                           controller_model=FlexibleLinkModel(model), settings=settings,
                           rig_config=RigConfig(seed=0))
    own = run_closed_loop(SHORT, "mpc", model=FlexibleLinkModel(plant), settings=settings,
                          rig_config=RigConfig(seed=0))
    assert result.worst[0]["peak_torque_nm"] == kept.metrics["peak_torque_nm"]
    assert kept.metrics["peak_torque_nm"] != own.metrics["peak_torque_nm"]


def test_tune_cli_refuses_a_model_file_that_does_not_exist(tmp_path, capsys):
    from flexlink_sim.tune_cli import main
    spec = tmp_path / "spec.yaml"
    spec.write_text("settling_time_s_max: 1.0\n")
    assert main(["--spec", str(spec), "--output", str(tmp_path / "o.yaml"),
                 "--model-params", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err


def test_tunes_linear_check_rejects_the_paper_preset_on_the_issues_plant():
    """flexlink-tune's stability check: Table II Test 1 built on Table I is unstable on EJ -5 %,
    Jh +10 % (the issue's limit cycle); mpc_robust is not."""
    from flexlink_control.mpc_settings import MPCSettings
    from flexlink_common.config_files import config_path
    from flexlink_sim.tune import linear_check
    nominal = LinkParameters()
    bad = nominal.replace(flexural_stiffness=191.67 * 0.95, young_modulus=230e9 * 0.95,
                          hub_inertia=0.0055)
    broken = linear_check("mpc", MPCSettings().to_dict(), nominal, [nominal, bad])
    assert len(broken) == 1 and broken[0].startswith("linear check: link 1 unstable")
    robust = MPCSettings.from_yaml(config_path("mpc_robust")).to_dict()
    assert linear_check("mpc", robust, nominal, [nominal, bad]) == []
