"""A plant sampling at another period than the estimator and controller were built for is
refused, not run: the issue's misconfiguration (a params file setting only the simulator's
``control_period`` to 2 ms) ends with a non-zero exit of the bring-up and an ERROR that says
why, instead of an exit 0 with a loop that overshoots and never settles."""
from __future__ import annotations

import pytest

from support.ros_process import NodeProcess

pytestmark = pytest.mark.ros

SCENARIO = "steps:\n  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.1, q_ref_deg: 3.0}\nduration_s: 0.6\n"


@pytest.mark.timeout(300)
def test_bringup_refuses_a_plant_at_another_period(tmp_path):
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SCENARIO)
    params = tmp_path / "sim_2ms.yaml"
    params.write_text("sim_node:\n  ros__parameters:\n    control_period: 0.002\n")
    # --composed (every node on one executor in one process, over the middleware): the refusal
    # is the estimator's own check of the sample stamps, not a matter of processes.
    with NodeProcess(["flexlink-bringup", "--composed", "--controller", "lq", "--lockstep",
                      "--scenario", str(scenario), "--params", str(params),
                      "--no-report", "--timeout", "240"]) as run:
        code = run.wait(240)
    assert code != 0, run.output[-3000:]
    # In lock-step the stamps are exact: the estimator judges the first interval.
    assert "the plant samples every 2 ms" in run.output, run.output[-3000:]
    assert "control_period is 1 ms" in run.output
