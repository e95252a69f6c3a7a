"""Identify, then tune, then verify on the true plant, all through the nodes and the installed
commands as a user runs them (issue 29).

1. ``flexlink-bringup --experiment E --lockstep --record``: the simulator (lock-step) plays the
   TRUE rig, the excitation node drives it; one rosbag2 per experiment, whose commands must be
   what the experiment defines for the samples recorded.
2. ``flexlink-identify`` fits the bags from the nominal (Table I) start -> the identified link.
3. ``flexlink-tune`` on the identified link, over its default move set (Test 1, a -20 -> +20 deg
   and a 0 -> 2 deg step), worst step -> preset.
4. ``flexlink-bringup --lockstep --record``: the simulator plays the TRUE rig again, the
   estimator and the MPC run on the identified link with the tuned preset, on Test 1 followed
   by two steps the tuner never saw (see VERIFY); every step of the report meets the spec,
   with no QP failure (counted from the MPC's own status in the bag).

The rig is the "stiffer" named rig of tools/identification_coverage.py (EJ x1.15, damping
alpha 0.5 / beta 3.8e-5, viscous 0.02, Coulomb 0.05 N m), one the identification recovers
within 3 % on every parameter (docs/identification-uncertainty.md).

CPU is kept to what the claim needs, each cut said where it is made.
"""
import json
import math
import os
import re

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from flexlink_control.mpc_settings import MPCSettings
from flexlink_model import FlexibleLinkModel, LinkParameters, load_parameters, save_parameters
from flexlink_sim.identification import (HoldController, amplitude_for, excitation,
                                         experiments_from, read_bag)
from flexlink_sim.tune import load_spec, violations
from support.ros_process import NodeProcess

NOMINAL = LinkParameters()
#: tools/identification_coverage.py NAMED["stiffer"], written out (tools/ is not a package).
TRUTH = NOMINAL.replace(flexural_stiffness=NOMINAL.flexural_stiffness * 1.15,
                        young_modulus=NOMINAL.young_modulus * 1.15, rayleigh_alpha=0.5,
                        rayleigh_beta=3.8e-5, hub_viscous_friction=0.02,
                        hub_coulomb_friction=0.05)

# Two short experiments (the process start-ups cost more than their lock-step): 1.5 s of chirp
# and of PRBS at 1 kHz hold ~25 periods of the first bending mode, which fix the stiffness and
# its damping, and the hub's response to the torque (inertia, friction, gain).
EXPERIMENTS = ("experiments:\n"
               "  - {kind: chirp, q_op_deg: 5.0, duration_s: 1.5}\n"
               "  - {kind: prbs, q_op_deg: -5.0, duration_s: 1.5, f1_hz: 100.0, seed: 77}\n")
DT = 1e-3

#: The spec. Offline on the true rig (3 s moves), the Test 1 preset overshoots 18.1 % on its
#: worst step and the preset with its vibration weight doubled 13.6 % (rise 0.27 s, settling
#: 0.88 s, vibration 0.84 s): 16 % takes the second and refuses the first, so the tuner has a
#: choice to make and the spec can fail; the time bounds leave 0.3 s for the identification's
#: error and the steps of the scenario it never saw.
SPEC = ("rise_time_s_max: 0.5\novershoot_pct_max: 16\nsettling_time_s_max: 1.2\n"
        "vibration_settling_time_s_max: 1.2\n")

#: The verification: Test 1, then two steps of other sizes and signs that no move of the
#: tuner's has (+22 deg and -30 deg), in one bring-up (one set of process start-ups). Step 0 is
#: Test 1's move (+15 deg, -10 deg at 0.5 s); what comes after it cannot change its metrics, so
#: its window is Test 1 ended 1.75 s after the step instead of 9.5 s. Each step's window is
#: 1.75 s: the spec's settling bound plus the dwell of the vibration rule (2 periods of the
#: hub-clamped first mode of the report's link, 0.52 s), so a step that has not settled, or
#: leaves the band again, within its bounds is seen; a departure later than that at rest would
#: not be: offline, the whole 10 s Test 1 on this rig with the preset chosen here gives the
#: same settling (0.647 s) and vibration time (0.734 s) as the nodes in this window. Lock-step
#: costs about 4 s of CPU per simulated second, so the 10 s of Test 1 alone would cost more
#: than the rest of the test.
VERIFY = ("duration_s: 5.75\ncontrollers: [mpc]\nsteps:\n  - {t: 0.0, q_ref_deg: 15.0}\n"
          "  - {t: 0.5, q_ref_deg: -10.0}\n  - {t: 2.25, q_ref_deg: 12.0}\n"
          "  - {t: 4.0, q_ref_deg: -18.0}\n")


def _last_status_counts(bag, node):
    """``status.*`` values of ``node``'s last status on the bag's /diagnostics."""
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
    with Reader(bag) as reader:
        return sum(c.msgcount for c in reader.connections if c.topic == topic)


def _torque_commands(bag):
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/torque_command")]
        return np.array([ts.deserialize_cdr(raw, c.msgtype).data
                         for c, _t, raw in reader.messages(connections=conns)])


def _check_experiment_commands(bags, experiments):
    """The commands in the bags are what each experiment defines for the samples recorded."""
    model = FlexibleLinkModel(NOMINAL)      # what the excitation node knows (its default link)
    for bag, exp in zip(bags, experiments):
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
        limit = NOMINAL.torque_limit
        expected = np.clip([hold.command(p, v) + u for p, v, u in
                            zip(rec.position[:n], rec.velocity[:n], signal)], -limit, limit)
        assert np.ptp(signal) > 0.1           # there is an excitation to compare
        # Applied by the plant (joint_states effort) and published on torque_command alike.
        np.testing.assert_allclose(rec.effort[:n], expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(_torque_commands(bag), expected, rtol=0, atol=1e-12)


def _run(command, timeout):
    """Run an installed command as a user would; its exit status and output."""
    with NodeProcess(command) as proc:
        rc = proc.wait(timeout)
    return rc, proc.output


@pytest.mark.ros
@pytest.mark.timeout(900)
def test_identified_and_tuned_mpc_meets_the_spec_on_the_true_rig_through_the_nodes(tmp_path):
    truth_file, nominal_file = tmp_path / "truth.yaml", tmp_path / "nominal.yaml"
    save_parameters(TRUTH, truth_file)
    save_parameters(NOMINAL, nominal_file)
    sim_only = tmp_path / "sim.yaml"
    sim_only.write_text(f"sim_node:\n  ros__parameters:\n    link_parameters_file: {truth_file}\n")
    (tmp_path / "experiments.yaml").write_text(EXPERIMENTS)

    # 1. The experiments on the true rig, through the nodes.
    rc, out = _run(["flexlink-bringup", "--experiment", str(tmp_path / "experiments.yaml"),
                    "--lockstep", "--record", str(tmp_path / "id"), "--params", str(sim_only),
                    "--timeout", "300"], 360)
    assert rc == 0, out[-4000:]
    bags = re.findall(r"\[bringup\] bag: (\S+)", out)
    assert [b.rsplit("/", 1)[1] for b in bags] == ["00-chirp", "01-prbs"], out[-4000:]
    _check_experiment_commands(bags, experiments_from(tmp_path / "experiments.yaml"))

    # 2. Identified from the nominal start. No leave-one-out validation (it would fit twice
    # more): step 4, the identified model's controller on the true plant, is the validation
    # that matters here, and the quality gates still judge the fit. 30 evaluations per stage:
    # the fit converges in about 6-15 on such bags (12 here).
    link = tmp_path / "identified.yaml"
    rc, out = _run(["flexlink-identify", *bags, "--params", str(nominal_file), "--output",
                    str(link), "--json", str(tmp_path / "id.json"), "--no-cross-validation",
                    "--max-evaluations", "30"], 400)
    assert rc == 0, out[-4000:]
    identified = load_parameters(link)
    assert identified != TRUTH and identified != NOMINAL       # a fit, not a copy
    report = json.loads((tmp_path / "id.json").read_text())
    assert report["passed"] and report["fitted_bags"] == bags
    # The stiffness within 2 % (issue 19's bound; the fit lands within 0.1 % here).
    ej = TRUTH.flexural_stiffness
    assert abs(identified.flexural_stiffness - ej) / ej < 0.02, identified.flexural_stiffness

    # 3. Tuned on the identified link over the default moves. Two candidates (the Test 1
    # preset and its vibration weight doubled, horizon 200; see SPEC). Every move at 3 s (2.5 s
    # after its step: the 1.75 s a step needs, see VERIFY, with margin): 6 offline runs of 3 s.
    (tmp_path / "spec.yaml").write_text(SPEC)
    preset = tmp_path / "mpc_tuned.yaml"
    rc, out = _run(["flexlink-tune", "--controller", "mpc", "--base", "mpc_test1", "--params",
                    str(link), "--spec", str(tmp_path / "spec.yaml"), "--output", str(preset),
                    "--angle-scales", "1.0", "--vibration-scales", "1.0", "2.0",
                    "--horizons", "200", "--duration", "3", "--workers", "1", "--no-progress"],
                   400)
    assert rc == 0, out[-4000:]
    MPCSettings.from_yaml(preset)                       # a preset the MPC node reads
    # One candidate per line, the chosen one starred: the spec refused one and took the other.
    rows = [line.strip() for line in out.splitlines() if "'q_weights'" in line]
    assert len(rows) == 2, out[-4000:]
    chosen = [r for r in rows if r.startswith("*")]
    assert len(chosen) == 1 and chosen[0].endswith("meets the spec"), rows
    assert not [r for r in rows if not r.startswith("*")][0].endswith("meets the spec"), rows

    # 4. Verified on the true rig: the simulator on the truth, the estimator and the MPC on
    # the identified link with the tuned preset.
    nodes = tmp_path / "nodes.yaml"
    nodes.write_text(f"sim_node:\n  ros__parameters:\n    link_parameters_file: {truth_file}\n"
                     + "".join(f"{node}:\n  ros__parameters:\n    link_parameters_file: {link}\n"
                               for node in ("estimator_node", "mpc_node")))
    spec = load_spec(tmp_path / "spec.yaml")
    scenario = tmp_path / "verify.yaml"
    scenario.write_text(VERIFY + f"controller_settings: {{mpc: {preset}}}\n")
    rc, out = _run(["flexlink-bringup", "--controller", "mpc", "--lockstep", "--scenario",
                    str(scenario), "--params", str(nodes), "--record", str(tmp_path / "verify"),
                    "--timeout", "400"], 480)
    assert rc == 0, out[-4000:]
    assert f"settings_file:={preset}" in out
    bag = re.search(r"\[bringup\] bag: (\S+)", out).group(1)
    metrics = json.loads(open(os.path.join(os.path.dirname(bag), "report",
                                           "metrics.json")).read())
    steps = metrics["steps"]
    assert len(steps) == 3, steps          # Test 1's step, then the two the tuner never saw
    for i, step in enumerate(steps):
        assert violations(step, spec) == [], (i, step)
    assert violations(metrics, spec) == [], metrics
    # No QP failure, from the MPC's own counts: its last status (published as it stops,
    # before the recorder stops) counts every step, one per command in the bag.
    status = _last_status_counts(bag, "mpc_node")
    assert sum(status.values()) == _message_count(bag, "/torque_command") > 5000, status
    assert {k: v for k, v in status.items() if k != "status.solved" and v} == {}, status
