"""The MPC that flexlink-tune picks for a rig meets its spec in a closed loop through the nodes
(sim in lock-step, estimator, MPC, scenario, recorder: real processes over the middleware), with
0 QP failures (issue 19).

The rig is Table I with the stiffness 6 % low, friction and a 5 % drive gain error (the rig of
test_identification_nodes, whose identification recovers it within 2 %); here its link file
stands for the identified one, used by the tuner and by the estimator and the MPC, while the
simulator plays it too. The search is two candidates (the Test 1 preset and its angle weight
halved, horizon 200) on a 5 deg step, 2.5 s: offline on this rig the preset overshoots ~14 %
and settles in ~0.8 s, the halved one overshoots ~20 %; the spec (overshoot <= 16 %, settling
<= 1.2 s) takes the first and refuses the second, so the tuner has a choice to make and the
spec can fail. The nodes run the same classes on the same inputs as the offline loop (the step
starts at 0 deg, an encoder count, see test_closed_loop), so the margins (2 points of
overshoot, 0.4 s of settling) only absorb the set-point taking effect a sample or two late.
"""
import json
import os
import re

import pytest

from flexlink_control.mpc_settings import MPCSettings
from flexlink_model import LinkParameters, save_parameters
from flexlink_sim.tune import load_spec, violations
from support.ros_process import NodeProcess

SPEC = "settling_time_s_max: 1.2\novershoot_pct_max: 16\n"
SCENARIO = ("duration_s: 2.5\ncontrollers: [mpc]\nsteps:\n  - {t: 0.0, q_ref_deg: 0.0}\n"
            "  - {t: 0.2, q_ref_deg: 5.0}\n")


def _last_status_counts(bag, node):
    """``status.*`` values of ``node``'s last status on the bag's /diagnostics."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    last = {}
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == "/diagnostics"]
        for conn, _t, raw in reader.messages(connections=conns):
            for st in ts.deserialize_cdr(raw, conn.msgtype).status:
                if st.name.endswith("/" + node):
                    last = {kv.key: float(kv.value) for kv in st.values
                            if kv.key.startswith("status.")}
    return last


def _message_count(bag, topic):
    from rosbags.rosbag2 import Reader
    with Reader(bag) as reader:
        return sum(c.msgcount for c in reader.connections if c.topic == topic)


@pytest.mark.ros
@pytest.mark.timeout(600)
def test_mpc_tuned_for_the_rig_meets_its_spec_through_the_nodes(tmp_path, capsys):
    from flexlink_sim.tune_cli import main as tune_main
    nominal = LinkParameters()
    rig = nominal.replace(flexural_stiffness=nominal.flexural_stiffness * 0.94,
                          young_modulus=nominal.young_modulus * 0.94, hub_viscous_friction=0.02,
                          hub_coulomb_friction=0.05, torque_gain=1.05)
    link = tmp_path / "link.yaml"
    save_parameters(rig, link)
    (tmp_path / "spec.yaml").write_text(SPEC)
    (tmp_path / "step.yaml").write_text(SCENARIO)
    preset = tmp_path / "mpc_tuned.yaml"
    # The Test 1 preset named: the default base is mpc_robust, whose numbers this spec was not
    # written for.
    rc = tune_main(["--controller", "mpc", "--base", "mpc_test1", "--params", str(link), "--spec",
                    str(tmp_path / "spec.yaml"), "--output", str(preset), "--scenario",
                    str(tmp_path / "step.yaml"), "--angle-scales", "0.5", "1.0",
                    "--vibration-scales", "1.0", "--horizons", "200", "--workers", "2",
                    "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 0, err
    MPCSettings.from_yaml(preset)                       # a preset the MPC node reads

    (tmp_path / "run.yaml").write_text(SCENARIO + f"controller_settings: {{mpc: {preset}}}\n")
    (tmp_path / "nodes.yaml").write_text("".join(
        f"{node}:\n  ros__parameters:\n    link_parameters_file: {link}\n"
        for node in ("sim_node", "estimator_node", "mpc_node")))
    with NodeProcess(["flexlink-bringup", "--controller", "mpc", "--lockstep", "--scenario",
                      str(tmp_path / "run.yaml"), "--params", str(tmp_path / "nodes.yaml"),
                      "--record", str(tmp_path / "runs"), "--timeout", "400"]) as run:
        assert run.wait(480) == 0, run.output[-4000:]
    assert f"settings_file:={preset}" in run.output
    bag = re.search(r"\[bringup\] bag: (\S+)", run.output).group(1)
    metrics = json.loads(open(os.path.join(os.path.dirname(bag), "report",
                                           "metrics.json")).read())
    assert metrics["qp_failures"] == 0
    # ... counted from the MPC's own QP status counts in the bag: its last status (published
    # and acknowledged as it stops, before the recorder stops) counts every step, one per
    # command in the bag, and every one solved.
    status = _last_status_counts(bag, "mpc_node")
    assert sum(status.values()) == _message_count(bag, "/torque_command") > 2000, status
    assert {k: v for k, v in status.items() if k != "status.solved" and v} == {}, status
    assert violations(metrics, load_spec(tmp_path / "spec.yaml")) == [], metrics
