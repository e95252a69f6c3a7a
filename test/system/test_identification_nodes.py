"""Identification experiments through the rig's nodes (``flexlink-bringup --experiment``).

The simulator (lock-step, real processes over the middleware) plays a rig that differs from
the nominal link; ``excitation_node`` answers its samples with hold + excitation; the recorder
writes one real rosbag2 per experiment. The commands in the bags must be what the experiment
defines for the samples recorded, and ``flexlink-identify`` must recover the rig's stiffness
from them within 2 % (issue 19).
"""
import json
import math
import re

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from flexlink_model import FlexibleLinkModel, LinkParameters, save_parameters
from flexlink_sim.identification import (Experiment, HoldController, amplitude_for, excitation,
                                         experiments_from, read_bag)
from support.ros_process import NodeProcess

# Short on purpose (the run is about 40 s of process start-up and 3 s of lock-step): 1.5 s at
# 1 kHz still holds ~25 periods of the first bending mode (~16 Hz), which is what fixes the
# stiffness.
EXPERIMENTS = (Experiment("chirp", q_op_deg=5.0, duration_s=1.5),
               Experiment("prbs", q_op_deg=-5.0, duration_s=1.5, f1_hz=100.0, seed=77))
DT = 1e-3


def _experiments_yaml(path):
    lines = ["experiments:"]
    for e in EXPERIMENTS:
        lines.append(f"  - {{kind: {e.kind}, q_op_deg: {e.q_op_deg}, duration_s: {e.duration_s}, "
                     f"f1_hz: {e.f1_hz}, seed: {e.seed}}}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _torque_commands(bag):
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/torque_command")]
        return np.array([ts.deserialize_cdr(raw, c.msgtype).data
                         for c, _t, raw in reader.messages(connections=conns)])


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


@pytest.mark.ros
@pytest.mark.timeout(420)
def test_lockstep_experiments_through_the_nodes_are_identified(tmp_path):
    from flexlink_sim.identify_cli import main as identify_main
    nominal = LinkParameters()
    # The rig the user has: stiffer or softer than the data sheet, with friction and a drive
    # gain error (values of the size test_identification's seeded rigs draw).
    ej = nominal.flexural_stiffness * 0.94
    truth = nominal.replace(flexural_stiffness=ej, young_modulus=nominal.young_modulus * 0.94,
                            hub_viscous_friction=0.02, hub_coulomb_friction=0.05,
                            torque_gain=1.05)
    save_parameters(truth, tmp_path / "truth.yaml")
    (tmp_path / "sim.yaml").write_text(
        f"sim_node:\n  ros__parameters:\n    link_parameters_file: {tmp_path / 'truth.yaml'}\n")
    with NodeProcess(["flexlink-bringup", "--experiment", str(_experiments_yaml(tmp_path / "e.yaml")),
                      "--lockstep", "--record", str(tmp_path / "runs"),
                      "--params", str(tmp_path / "sim.yaml"), "--timeout", "300"]) as run:
        assert run.wait(360) == 0, run.output[-4000:]
    bags = re.findall(r"\[bringup\] bag: (\S+)", run.output)
    assert [b.rsplit("/", 1)[1] for b in bags] == ["00-chirp", "01-prbs"]

    model = FlexibleLinkModel(nominal)      # what the excitation node knows (its default link)
    for bag, exp in zip(bags, EXPERIMENTS):
        rec = read_bag(bag)
        n = int(round(exp.duration_s / DT))
        # Lock-step: samples 0..n at k DT (the last one shows the last command applied).
        assert len(rec.t) == n + 1
        np.testing.assert_allclose(rec.t, np.arange(n + 1) * DT, atol=1e-9)
        assert rec.position[0] == pytest.approx(math.radians(exp.q_op_deg), abs=2 * math.pi / 16000)
        # The commands the experiment defines for the recorded samples, derived here from its
        # parts: PD hold + gravity feed-forward on the measured angle and speed, plus the
        # excitation at the link's amplitude, saturated at the torque limit. The node runs the
        # same float64 operations on the same values (CDR keeps float64 exact): equal to 1e-12.
        hold = HoldController(model, math.radians(exp.q_op_deg), dt=DT)
        signal = excitation(exp, DT, amplitude_for(model, exp, DT))
        limit = nominal.torque_limit
        expected = np.clip([hold.command(p, v) + u for p, v, u in
                            zip(rec.position[:n], rec.velocity[:n], signal)], -limit, limit)
        assert np.ptp(signal) > 0.1           # there is an excitation to compare
        # Applied by the plant (joint_states effort) and published on torque_command alike.
        np.testing.assert_allclose(rec.effort[:n], expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(_torque_commands(bag), expected, rtol=0, atol=1e-12)

    # Both bags fitted, each validated by the fit on the other. 30 evaluations per stage: the
    # fit from the nominal start converges in about 6-15 on these bags (each evaluation
    # simulates 3 s of data once per fitted parameter); the quality gates judge convergence.
    out = tmp_path / "id.json"
    save_parameters(nominal, tmp_path / "nominal.yaml")
    assert identify_main([*bags, "--params", str(tmp_path / "nominal.yaml"), "--json", str(out),
                          "--max-evaluations", "30"]) == 0
    report = json.loads(out.read_text())
    assert report["passed"] and report["fitted_bags"] == bags and report["held_out_bags"] == []
    found = report["parameters"]["flexural_stiffness"]["value"]
    assert abs(found - ej) / ej < 0.02, found
    assert abs(report["parameters"]["torque_gain"]["value"] - 1.05) / 1.05 < 0.05
    assert [v["bag"] for v in report["validation"]] == bags
    assert all(v["nrmse_q_pct"] < 5.0 for v in report["validation"])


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
