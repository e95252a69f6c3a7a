"""flexlink-report says, in its exit code and its report, when a recorded run ends in a
sustained oscillation (issue 28): on real bags of lock-step runs through the nodes (sim,
estimator, MPC, scenario, recorder over the middleware). The runs are ``--composed`` (every node
on one executor in one process): the claim is about the recorded loop, not about processes, and
a composed run costs half the CPU of one with a process per node (5 start-ups fewer, no process
switch per message).

The plant is the issue's (Table I with EJ -5 % and Jh +10 %), the estimator and the MPC are
built on Table I. With the paper's Test 1 weights (`mpc_test1`) that loop locks into a limit
cycle at the third free-hub mode (~86 Hz, torque +-1.1 N m, strain amplitude ~5e-5 in the
offline loop: 7 times the metric's floor of 3 noise sigmas, 7.2e-6), within a few tenths of a
second of a 20 deg step; with `mpc_robust` the same plant and step settle (strain ~3e-6 at the
end, below the floor). The nodes run the same classes on the same inputs as the offline loop,
so 1.5 s after the step leaves the last 0.5 s (the metric's window) well inside the cycle.
"""
import json
from pathlib import Path
import re

import pytest

from flexlink_bringup.report_cli import main as report_main
from flexlink_model import LinkParameters, save_parameters
from support.ros_process import NodeProcess

SCENARIO = ("duration_s: 1.7\ncontrollers: [mpc]\nsteps:\n  - {t: 0.0, q_ref_deg: 0.0}\n"
            "  - {t: 0.2, q_ref_deg: 20.0}\ncontroller_settings: {mpc: PRESET}\n")


def _lockstep_bag(tmp_path: Path, preset: str) -> str:
    nominal = LinkParameters()
    plant = nominal.replace(flexural_stiffness=nominal.flexural_stiffness * 0.95,
                            young_modulus=nominal.young_modulus * 0.95,
                            hub_inertia=nominal.hub_inertia * 1.10)
    save_parameters(plant, tmp_path / "plant.yaml")
    save_parameters(nominal, tmp_path / "model.yaml")
    (tmp_path / "run.yaml").write_text(SCENARIO.replace("PRESET", preset))
    (tmp_path / "nodes.yaml").write_text(
        f"sim_node:\n  ros__parameters:\n    link_parameters_file: {tmp_path / 'plant.yaml'}\n"
        + "".join(f"{node}:\n  ros__parameters:\n    link_parameters_file: "
                  f"{tmp_path / 'model.yaml'}\n" for node in ("estimator_node", "mpc_node")))
    with NodeProcess(["flexlink-bringup", "--composed", "--controller", "mpc", "--lockstep",
                      "--scenario", str(tmp_path / "run.yaml"),
                      "--params", str(tmp_path / "nodes.yaml"), "--record", str(tmp_path / "runs"),
                      "--timeout", "400"]) as run:
        run.wait(480)
    bag = re.search(r"\[bringup\] bag: (\S+)", run.output)
    assert bag, run.output[-4000:]
    return bag.group(1)


@pytest.mark.ros
@pytest.mark.timeout(1200)
@pytest.mark.parametrize("preset, oscillates", [("mpc_test1", True), ("mpc_robust", False)])
def test_report_exit_code_says_whether_a_recorded_run_oscillates(tmp_path, capsys, preset,
                                                                 oscillates):
    bag = _lockstep_bag(tmp_path, preset)
    rc = report_main([bag, "--out", str(tmp_path / "report")])
    err = capsys.readouterr().err
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    assert metrics["oscillating"] is oscillates, metrics
    if oscillates:
        assert rc == 1, err
        # the third free-hub mode shifted by the stiffness error (85.6-86.6 Hz offline), and
        # the torque chattering at the rate limit's scale (+-1.1 N m offline)
        assert 80.0 < metrics["oscillation_frequency_hz"] < 92.0, metrics
        assert metrics["oscillation_torque_amplitude_nm"] > 0.5, metrics
        assert "ENDS IN A SUSTAINED OSCILLATION at" in err, err
    else:
        assert rc == 0, err
        assert "OSCILLATION" not in err, err
        assert metrics["settling_time_s"] is not None, metrics
