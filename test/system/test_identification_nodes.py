"""Identification experiments through the rig's nodes (``flexlink-bringup --experiment``):
the experiment files are read and checked, and the bring-up plans one run per experiment with
the excitation in place of the loop. The experiments run through the nodes, their bags'
commands checked and identified, in test_identify_tune_verify (issue 29), which goes on to
tune and verify on the true rig.
"""
import math
import re

import pytest

from flexlink_sim.identification import Experiment, experiments_from

EXPERIMENTS = (Experiment("chirp", q_op_deg=5.0, duration_s=1.5),
               Experiment("prbs", q_op_deg=-5.0, duration_s=1.5, f1_hz=100.0, seed=77))


def _experiments_yaml(path):
    lines = ["experiments:"]
    for e in EXPERIMENTS:
        lines.append(f"  - {{kind: {e.kind}, q_op_deg: {e.q_op_deg}, duration_s: {e.duration_s}, "
                     f"f1_hz: {e.f1_hz}, seed: {e.seed}}}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_experiment_files_are_read_and_checked(tmp_path):
    assert experiments_from(_experiments_yaml(tmp_path / "e.yaml")) == EXPERIMENTS
    assert experiments_from("identify")[0].kind == "decay"
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiments:\n  - {kind: chirp, q_op_deg: 30}\n")
    with pytest.raises(ValueError, match=r"entry 0: q_op_deg = 30.*inside \+-20"):
        experiments_from(bad)
    bad.write_text("experiments:\n  - {kind: chirp, amplitude: 3}\n")
    with pytest.raises(ValueError, match="unknown.*amplitude.*allowed keys"):
        experiments_from(bad)
    with pytest.raises(ValueError, match="expected a preset"):
        experiments_from("sweep")


@pytest.mark.parametrize("extra, message", [
    (["--plant", "hw"], "run one experiment per bring-up"),
    (["--composed"], "separate processes"),
    (["--restart-policy", "restart"], "nothing to restart|does not apply"),
    (["--controller", "lq"], "--controller lq would have no effect"),
    (["--scenario", "test2"], "--scenario test2 would have no effect"),
])
def test_bringup_refuses_experiment_options_that_cannot_take_effect(extra, message, capsys):
    from flexlink_bringup.bringup import main
    assert main(["--experiment", "identify", "--dry-run", *extra]) == 2
    assert re.search(message, capsys.readouterr().err)


def test_bringup_plans_one_run_per_experiment_with_the_excitation_in_place_of_the_loop(capsys):
    from flexlink_bringup.bringup import main
    assert main(["--experiment", "identify", "--lockstep", "--dry-run"]) == 0
    out = capsys.readouterr().out
    runs = out.split("# ")[1:]
    assert len(runs) == 3
    for run, exp in zip(runs, experiments_from("identify")):
        assert f"kind:={exp.kind}" in run and f"q_op_deg:={exp.q_op_deg}" in run
        assert f"initial_angle:={math.radians(exp.q_op_deg)!r}" in run
        assert "estimator_node" not in run and "_node --ros-args" in run
        assert "mpc_node" not in run and "scenario_node" not in run
