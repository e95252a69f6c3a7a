"""The LQ controller through topics (sim in lock-step + estimator + lq_node + scenario, four
processes over the real middleware) reproduces the offline experiment
``run_closed_loop(..., controller="lq")`` for the same scenario.

Same set-up and reasoning as test/system/test_closed_loop.py (the MPC one), whose helpers this reuses
(:func:`support.ros_process.run_lockstep_loop`): Test 1's angles (+15 deg at encoder count 667, where the
measured and true start angles are the same number, then -10 deg) on a shortened time base (step at
0.5 s, 3 s in all), the LQ settings of ``config/lq.yaml`` in both runs, the set-point change at
the 0.5 s sample in both (lq_node reports where it took effect, ``reference_changes``).
Then model, rig, noise seed, observer, controller and loop order are the same code with the same
inputs, so the tolerance is *none* on the signals: any difference is a bug in the nodes (a lost or
duplicated message, a sample answered twice, a conversion). The LQ's rise is slower than the MPC's
and it overshoots (docs/control.md), but 2.5 s after the step cover its rise and overshoot, which
is what the metrics compared here need; its settling (about 3 s in the paper) may not fit, and
then both runs must say so (None) alike.
"""
from __future__ import annotations

import math

import pytest

from support.offline_comparison import (assert_metrics_equal, assert_signals_equal_offline,
                                lockstep_signals, write_step_scenario)
from support.ros_process import parse_reference_changes, run_lockstep_loop

pytestmark = pytest.mark.ros

RUN_TIMEOUT_S = 240.0        # 3000 lock-step round trips; bounds a hang, does not time anything
DT = 1e-3
DURATION_S = 3.0
STEP_TIME_S = 0.5
ENCODER_COUNT_RAD = 2 * math.pi / 16000     # 4000 cpr, x4 decoding
Q0_RAD = 667 * ENCODER_COUNT_RAD            # +15.0075 deg, an encoder count (see module doc)
Q0_DEG, Q1_DEG = math.degrees(Q0_RAD), -10.0


@pytest.fixture(scope="module")
def lq_runs(tmp_path_factory):
    from flexlink_sim.experiment import run_closed_loop
    from flexlink_control.scenarios import load_scenario

    scenario_file = write_step_scenario(tmp_path_factory.mktemp("lq_closed_loop") / "short_test1.yaml", DURATION_S, Q0_DEG,
                                        STEP_TIME_S, Q1_DEG, "{mpc: mpc_test1}")
    online = run_lockstep_loop("lq", scenario_file, Q0_RAD, DURATION_S, "lq",
                               run_timeout_s=RUN_TIMEOUT_S, probe_name="lq_loop_probe")
    changes = parse_reference_changes(online["controller_diag"].get("reference_changes", ""))
    assert len(changes) == 2, f"expected the start set-point and one change, got {changes}"
    (t0, q0), (t1, q1) = changes
    assert t0 == 0.0 and q0 == Q0_RAD
    assert q1 == pytest.approx(math.radians(Q1_DEG), abs=1e-12)
    # The schedule is looked up by the sample stamps: the change takes effect at its own sample.
    assert t1 == STEP_TIME_S, t1
    return online, run_closed_loop(load_scenario(scenario_file), "lq"), t1


def test_lq_loop_through_topics_reproduces_the_offline_experiment(lq_runs):
    from flexlink_control.metrics import step_metrics
    from flexlink_model import LinkParameters
    from flexlink_control.metrics import DETECTION_BAND_VOLTS

    online, offline, t_step = lq_runs
    n = int(round(DURATION_S / DT))
    sig = lockstep_signals(online)
    assert sig["t"].size == n, f"{sig['t'].size} distinct samples, expected {n}"
    assert sig["torque"].size == n, "one command per sample"
    q_ref, _ = assert_signals_equal_offline(sig, offline, t_step, Q0_DEG, Q1_DEG,
                                            online["controller_diag"])
    assert online["controller_diag"].get("rejected") == "0"
    t, position, torque = sig["t"], sig["position"], sig["torque"]
    strain, estimated = sig["strain"], sig["estimated"]

    # Metrics of the same signals must then be the same numbers; this is what a user compares.
    band = DETECTION_BAND_VOLTS / LinkParameters().strain_gauge_gain
    kwargs = dict(torque_limit=10.0, strain_band=band)
    online_m = step_metrics(t, position, q_ref, torque, strain, strain_estimate=estimated, **kwargs)
    offline_m = step_metrics(offline.t, offline.position, offline.q_ref, offline.torque,
                             offline.strain, strain_estimate=offline.strain_estimate,
                             **kwargs)
    print("\nLQ metrics through topics:", online_m)
    print("LQ offline experiment:    ", offline.metrics)
    assert_metrics_equal(online_m, offline_m)
    # The LQ response is a real step response here, not a degenerate one.
    assert online_m["rise_time_s"] is not None and online_m["rise_time_s"] < 1.0
    assert online_m["torque_limit_exceeded"] is False
