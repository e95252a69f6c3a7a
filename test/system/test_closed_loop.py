"""The closed loop through topics (sim in lock-step + estimator + MPC + scenario, four processes
over the real middleware) reproduces the offline experiment (:mod:`flexlink_sim.experiment`:
the same plant loop, estimator and controller policies, in one process) for the same scenario.

Scenario: Test 1's angles and MPC preset (+15 deg, then -10 deg, ``config/mpc_test1.yaml``) on a
shorter time base (step at 0.5 s, 2 s in all) so the test stays short: a lock-step round trip
through three processes costs about 2-3 ms of wall time on this machine, so the paper-length
10 s run (10 000 round trips) would take ~25-30 s; 2000 round trips take ~5 s. The run still
holds what the comparison is about: the set-point change, the constrained steps (the torque at
its 10 N m limit right after the step) and a complete step response. The offline run of this
scenario settles 0.70 s after the step (2 % band; strain band 0.73 s), so the steady-state
window of the metrics (the last 0.5 s, from 1.0 s after the step) lies after settling:
``settling_time_s``, rise, overshoot and peak torque are those of the 3 s run to the last digit,
only the steady-state error is averaged over a later or earlier window (measured 2026-12-19:
0.0112 deg at 3 s, 0.0212 deg at 2 s, both within one encoder count of 0.0225 deg).

What can differ between the two runs, and why the comparison is still nearly exact:

- *When* the set-point change takes effect. The scenario node publishes the whole schedule once
  (transient-local) and the controller looks each set-point up by the sample's stamp, as the
  offline run does, so the change takes effect at the 0.5 s sample in both; the MPC node reports
  the stamp of the sample at which each new set-point was first used (``reference_changes`` on
  ``diagnostics``) and the test checks it is that sample.
- The start. The nodes initialise from what a real rig can know: the observer from the
  equilibrium at the first *measured* (encoder-quantised, 4000 cpr x4 = 0.0225 deg) angle and the
  MPC from the equilibrium torque at the estimated angle; the offline loop uses the true start
  angle for both. From 15 deg exactly (666.67 counts) the observer would start 1/3 count
  (1.3e-4 rad) off, and through the quantised encoder that changes the torque by up to ~0.3 N m
  at single samples later on (a count flips one sample earlier or later; measured while
  writing this test) although the responses look the same. So the run starts on an encoder
  count, +15.0075 deg (count 667), where measured and true start angle are the same number.

Then everything (model, rig and its noise seed, observer, controller, loop order, floating-point
operations) is the same code with the same inputs, and the run through topics must give the
*same numbers* as the offline run: any difference is a bug in the nodes (a lost or duplicated
message, a sample answered twice, a wrong conversion).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from support.offline_comparison import (assert_metrics_equal, assert_signals_equal_offline,
                                lockstep_signals, write_step_scenario)
from support.ros_process import parse_reference_changes, run_lockstep_loop

pytestmark = pytest.mark.ros

START_TIMEOUT_S = 60.0
RUN_TIMEOUT_S = 240.0        # 2000 lock-step round trips; bounds a hang, does not time anything
DT = 1e-3
DURATION_S = 2.0            # see the module docstring: settled 0.70 s after the step
STEP_TIME_S = 0.5
ENCODER_COUNT_RAD = 2 * math.pi / 16000     # 4000 cpr, x4 decoding
# Test 1 starts at +15 deg, 666.67 encoder counts. We start at count 667 (+15.0075 deg) so the
# measured start angle is the true one (see the module docstring), then step to -10 deg.
Q0_RAD = 667 * ENCODER_COUNT_RAD
Q0_DEG, Q1_DEG = math.degrees(Q0_RAD), -10.0


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    """Run the loop through topics once; return what the test process recorded."""
    folder = tmp_path_factory.mktemp("closed_loop")
    scenario_file = write_step_scenario(folder / "short_test1.yaml", DURATION_S, Q0_DEG,
                                        STEP_TIME_S, Q1_DEG, "{mpc: mpc_test1}")
    rec = run_lockstep_loop("mpc", scenario_file, Q0_RAD, DURATION_S, "mpc_test1",
                            run_timeout_s=RUN_TIMEOUT_S)
    rec["mpc_diag"] = rec["controller_diag"]
    rec["scenario_file"] = scenario_file
    return rec


@pytest.fixture(scope="module")
def offline_run(lockstep_run):
    """The offline experiment of the same scenario file, and the stamp of the set-point change."""
    from flexlink_sim.experiment import run_closed_loop
    from flexlink_control.scenarios import load_scenario

    changes = parse_reference_changes(lockstep_run["mpc_diag"].get("reference_changes", ""))
    assert len(changes) == 2, f"expected the start set-point and one change, got {changes}"
    (t0, q0), (t1, q1) = changes
    assert t0 == 0.0 and q0 == Q0_RAD, "the scenario's start set-point must be count 667 exactly"
    assert q1 == pytest.approx(math.radians(Q1_DEG), abs=1e-12)
    # The schedule is looked up by the sample stamps: the change takes effect at its own sample.
    assert t1 == STEP_TIME_S, t1
    return run_closed_loop(load_scenario(lockstep_run["scenario_file"]), "mpc"), t1


def test_no_message_lost_or_duplicated(lockstep_run):
    """Each of the 2000 samples (t = 0 .. 1.999 s) was seen once and answered by one command."""
    stamps = np.array([s[0] for s in lockstep_run["joint_states"]])
    n = int(round(DURATION_S / DT))
    unique = np.unique(stamps)
    # Re-published samples (lock-step re-publication after a timeout) carry the same stamp;
    # there should be none in a healthy run, but they would not be an error.
    assert unique.size == n, f"{unique.size} distinct sample stamps, expected {n}"
    np.testing.assert_allclose(unique, np.arange(n) * DT, atol=1e-9)
    assert len(lockstep_run["torque"]) == n, "one command per sample"
    assert len(lockstep_run["strain"]) == stamps.size
    assert np.unique(lockstep_run["estimate_stamps"]).size == n
    assert len(lockstep_run["estimated_strain"]) == len(lockstep_run["estimate_stamps"])
    assert lockstep_run["mpc_diag"].get("rejected") == "0"


def test_the_estimator_and_the_mpc_ran_their_kernels_without_numba(lockstep_run):
    """Both nodes ran their compiled kernels every sample, ahead of time (make venv builds
    them, flexlink_common.kernels): neither process ever loaded numba's compiler, seen from
    outside it (its mapped libraries). The same numbers as numba's JIT are the next test's
    (the offline run's kernels) and test_kernels_ahead_of_time.py's."""
    loaded = lockstep_run["loaded_numba"]
    assert loaded["estimator_node"] is False and loaded["mpc_node"] is False, loaded


def test_lockstep_loop_reproduces_the_offline_experiment(lockstep_run, offline_run):
    from flexlink_control.metrics import step_metrics
    from flexlink_control.metrics import DETECTION_BAND_VOLTS
    from flexlink_model import LinkParameters

    offline, t_step = offline_run
    n = int(round(DURATION_S / DT))
    sig = lockstep_signals(lockstep_run)
    q_ref, online_status = assert_signals_equal_offline(sig, offline, t_step, Q0_DEG, Q1_DEG,
                                                        lockstep_run["mpc_diag"])
    t, position, torque = sig["t"], sig["position"], sig["torque"]
    strain, estimated = sig["strain"], sig["estimated"]

    # Metrics of the same signals (what a bag holds: measured angle and strain).
    band = DETECTION_BAND_VOLTS / LinkParameters().strain_gauge_gain
    kwargs = dict(torque_limit=10.0, strain_band=band)
    online_m = step_metrics(t, position, q_ref, torque, strain, strain_estimate=estimated,
                            qp_failures=sum(v for k, v in online_status.items() if k != "solved"),
                            **kwargs)
    offline_m = step_metrics(offline.t, offline.position, offline.q_ref, offline.torque,
                             offline.strain, strain_estimate=offline.strain_estimate,
                             qp_failures=sum(v for k, v in offline.status_counts.items()
                                             if k != "solved"), **kwargs)
    print("\nmetrics through topics:", online_m)
    print("same, offline:         ", offline_m)
    print("offline experiment:    ", offline.metrics)
    assert_metrics_equal(online_m, offline_m)

    # And against the offline experiment's own metrics, which it computes from the *true* hub
    # angle (the bag only has the encoder angle, quantised to one count = 0.0225 deg):
    truth = offline.metrics
    # A threshold crossing of the quantised angle can be up to one count away from that of the
    # true angle: in time, one count divided by the hub's speed at the crossing (slow near the
    # end of settling), plus one sample for the sampling of the crossing itself.
    speed = np.abs(np.gradient(offline.q_true, offline.t))
    for key in ("rise_time_s", "settling_time_s"):
        k = int(np.searchsorted(offline.t, t_step + truth[key]))
        hub_speed = speed[max(k - 5, 0):k + 5].mean()
        tolerance = ENCODER_COUNT_RAD / hub_speed + DT
        print(f"{key}: {online_m[key]:.4f} s from topics, {truth[key]:.4f} s offline "
              f"(true angle); allowed difference {tolerance * 1e3:.2f} ms")
        assert online_m[key] == pytest.approx(truth[key], abs=tolerance), key
    # one count is 0.09 % of the 25 deg step
    assert online_m["overshoot_pct"] == pytest.approx(truth["overshoot_pct"], abs=0.1)
    assert online_m["steady_state_error_deg"] == pytest.approx(
        truth["steady_state_error_deg"], abs=math.degrees(ENCODER_COUNT_RAD))
    # the torque is the same signal in both
    assert online_m["peak_torque_nm"] == truth["peak_torque_nm"]
    assert online_m["torque_limit_exceeded"] == truth["torque_limit_exceeded"] is False
    assert online_m["qp_failures"] == truth["qp_failures"]
