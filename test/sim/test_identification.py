"""Identification experiments (decay, chirp, PRBS) and the output-error fit.

The experiments must keep the hub within +-20 deg and the strain within the gauge's range on
the nonlinear rig, whatever the link; the bags they write are real rosbag2 files read back.
The fit must recover a simulated rig whose parameters differ from the nominal ones (the
heavier-hub rig, which a fit once got wrong with every gate passed): every physical parameter
within 3 %, the viscous friction within 10 % (issue 29), held-out NRMSE of hub angle under 5 %.
"""
import math
from pathlib import Path

import numpy as np
import pytest

from flexlink_model import FlexibleLinkModel, LinkParameters, load_parameters
from flexlink_sim.identification import (GAUGE_RANGE_VOLTS, HUB_LIMIT_DEG, IDENTIFY_PRESET,
                                         Experiment, read_bag, run_experiment,
                                         write_bag)
from flexlink_sim.identify import identify, nrmse, simulate_recording
from flexlink_sim.rig import RigConfig

CONFIG = Path(__file__).resolve().parents[2] / "config"

# The module fixture's fit is CPU-bound: 56 s of CPU in 198 s of wall in a two-worker run of the
# suite, and in a three-worker run beside a busy process at load ~20 it got a tenth of a core
# (31.6 s of CPU in 309 s) and ran into pytest-timeout's 300 s. The timeout only bounds a hang:
# 1200 s (as test/control/test_qp_backends.py's module fixture has).
pytestmark = pytest.mark.timeout(1200)


@pytest.mark.parametrize("link", ["table1", "aluminium"])
def test_identify_preset_stays_inside_the_hub_range_and_the_gauge_range(link):
    params = (LinkParameters() if link == "table1"
              else load_parameters(CONFIG / "link_aluminium_payload.yaml"))
    model = FlexibleLinkModel(params)
    for exp in IDENTIFY_PRESET:
        rec = run_experiment(model, exp, rig_config=RigConfig(seed=1))
        assert np.max(np.abs(np.degrees(rec.position))) < HUB_LIMIT_DEG, exp.kind
        assert np.max(np.abs(rec.strain)) * params.strain_gauge_gain < GAUGE_RANGE_VOLTS, exp.kind
        assert np.max(np.abs(rec.effort)) <= params.torque_limit
        # ... and they excite something: the hub moves by more than 20 encoder counts
        # (4000 cpr x 4 = 0.0225 deg each) and the strain leaves the +-70 mV detection band.
        assert np.ptp(np.degrees(rec.position)) > 20 * 0.0225, exp.kind
        assert np.max(np.abs(rec.strain)) * params.strain_gauge_gain > 0.07, exp.kind


@pytest.mark.parametrize("link", ["table1", "aluminium"])
def test_ramps_turn_the_hub_at_distinct_constant_speeds_within_the_budget(link):
    """The ramps experiment (not in the preset; an experiments file adds it), 8 s: on the
    nonlinear rig the hub stays in range, the strain in the gauge's range and no command
    reaches the torque limit; the hub turns at two distinct speeds in each direction: the
    median speed over the middle half of each segment has the plan's sign, and the fast
    segments are at least 3 times the slow ones of the same direction (planned 4: the hold, at
    1 Hz, lags each change by about its 0.3 s time constant, and the short fast segments feel
    it most)."""
    from flexlink_sim.identification import RAMPS_LEAD_S, RAMPS_SEGMENTS, RAMPS_TAIL_S
    params = (LinkParameters() if link == "table1"
              else load_parameters(CONFIG / "link_aluminium_payload.yaml"))
    exp = Experiment("ramps", q_op_deg=0.0, duration_s=8.0)
    rec = run_experiment(FlexibleLinkModel(params), exp, rig_config=RigConfig(seed=3))
    assert np.max(np.abs(np.degrees(rec.position))) < HUB_LIMIT_DEG
    assert np.max(np.abs(rec.strain)) * params.strain_gauge_gain < GAUGE_RANGE_VOLTS
    assert np.max(np.abs(rec.effort)) < params.torque_limit
    shares = np.array([share for _, share in RAMPS_SEGMENTS])
    moving = exp.duration_s - RAMPS_LEAD_S - RAMPS_TAIL_S
    ends = RAMPS_LEAD_S + moving * np.cumsum(shares) / shares.sum()
    starts = np.concatenate([[RAMPS_LEAD_S], ends[:-1]])
    speeds = {}
    for (v, _), a, b in zip(RAMPS_SEGMENTS, starts, ends):
        middle = (rec.t > a + 0.25 * (b - a)) & (rec.t < b - 0.25 * (b - a))
        speed = float(np.median(rec.velocity[middle]))
        assert np.sign(speed) == np.sign(v), (v, speed)
        speeds.setdefault(v, []).append(abs(speed))
    for direction in (1.0, -1.0):
        assert min(speeds[4.0 * direction]) >= 3.0 * max(speeds[direction]), speeds


def test_bag_round_trip_and_replay(tmp_path):
    """A recording written as a rosbag2 reads back sample for sample; replaying its commands
    on the same link reproduces the hub angle within 3 encoder counts (the replay starts at
    rest at the quantised first angle, up to half a count from the true one, and that offset
    swings freely, lightly damped; the measurement adds its own half count) and the strain to
    its noise (20 %: the rig's noise and burst on a small signal)."""
    model = FlexibleLinkModel(LinkParameters())
    rec = run_experiment(model, Experiment("chirp", q_op_deg=4.0, duration_s=2.0),
                         rig_config=RigConfig(seed=2))
    write_bag(rec, tmp_path / "bag")
    back = read_bag(tmp_path / "bag")
    np.testing.assert_array_equal(back.position, rec.position)
    np.testing.assert_array_equal(back.effort[:-1], rec.effort[:-1])
    np.testing.assert_array_equal(back.strain, rec.strain)
    np.testing.assert_allclose(back.t, rec.t, atol=1e-9)
    q, s = simulate_recording(model.params, back)
    resolution = 2 * math.pi / 16000
    assert np.max(np.abs(q - back.position)) <= 3 * resolution
    assert nrmse(back.strain, s) < 20.0


def test_the_hub_residual_is_zero_inside_the_count_read_and_the_distance_to_it_outside():
    """The fit's hub residual (outside_count of encoder_reading): an encoder of resolution r
    reads c = floor(angle / r) r, so a simulated angle b fits a reading c exactly when
    c <= b < c + r, and otherwise misses it by its distance to the interval [c, c + r] (signed:
    above positive). Reference written from that interval, not from the code's centred clip;
    the truth's own angles (the readings' sources) must score 0 whatever their place in
    the count, a resting hub's included."""
    from flexlink_sim.identify import encoder_reading, outside_count
    r = 2 * math.pi / 16000
    rng = np.random.default_rng(4)
    true = rng.uniform(-0.3, 0.3, 2000)
    reading = np.floor(true / r) * r
    np.testing.assert_allclose(outside_count(encoder_reading(true, r) - reading, r), 0.0,
                               atol=1e-15)
    simulated = true + rng.normal(0.0, 2 * r, true.size)
    expected = np.where(simulated < reading, simulated - reading,
                        np.where(simulated > reading + r, simulated - (reading + r), 0.0))
    np.testing.assert_allclose(outside_count(encoder_reading(simulated, r) - reading, r),
                               expected, atol=1e-15)
    assert np.count_nonzero(expected) > 500          # both branches are exercised


@pytest.mark.parametrize("kwargs, match", [
    ({"kind": "sweep"}, "expected one of"),
    ({"kind": "chirp", "q_op_deg": 21.0}, r"inside \+-20"),
    ({"kind": "chirp", "f0_hz": 10.0, "f1_hz": 5.0}, "0 < f0_hz < f1_hz"),
    ({"kind": "prbs", "seed": 0}, "1..511"),
    ({"kind": "decay", "amplitude_nm": -1.0}, "must be > 0"),
])
def test_experiment_settings_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Experiment(**kwargs)


#: The heavier-hub rig of docs/identification-uncertainty.md (tools/identification_coverage.py,
#: NAMED): Table I with a hub three times heavier and a direct drive's frictions. Identified
#: before from the nominal start with alpha -4.5 %, beta +6.5 %, viscous +48 %, and every gate
#: passed: the fit placed the decay's resting hub inside its encoder count by bending the
#: damping (flexlink_sim.identify.outside_count).
HEAVIER_HUB = {"hub_inertia": 0.015, "hub_viscous_friction": 0.02, "hub_coulomb_friction": 0.05}


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    """The heavier-hub rig identified as a user does it: ``flexlink-identify-runs`` records the
    preset on the rig (noise seeds 20-22, the study's), ``flexlink-identify`` fits the bags from
    Table I's file, a further PRBS bag held out. Without the leave-one-out validation (its three
    refits would double the cost; the glass-fibre tests run it) and 30 evaluations per stage."""
    import json

    from flexlink_model import save_parameters
    from flexlink_sim.identify_cli import main, main_runs
    root = tmp_path_factory.mktemp("heavier_hub")
    truth = LinkParameters().replace(**HEAVIER_HUB)
    save_parameters(truth, root / "rig.yaml")
    assert main_runs(["--params", str(root / "rig.yaml"), "--output", str(root / "bags"),
                      "--seed", "20"]) == 0
    held = root / "held-prbs"
    write_bag(run_experiment(FlexibleLinkModel(truth),
                             Experiment("prbs", q_op_deg=3.0, duration_s=4.0, f1_hz=50.0,
                                        seed=200), rig_config=RigConfig(seed=9)), held)
    bags = sorted(str(p) for p in (root / "bags").iterdir())
    rc = main(bags + ["--params", str(CONFIG / "link_table1.yaml"), "--held-out", str(held),
                      "--no-cross-validation", "--max-evaluations", "30",
                      "--json", str(root / "id.json"), "--output", str(root / "link.yaml")])
    report = json.loads((root / "id.json").read_text())
    return rc, report, truth.to_dict(), root / "link.yaml"


def _rel(identified, key):
    _, report, true, _ = identified
    return abs(report["parameters"][key]["value"] - true[key]) / true[key]


@pytest.mark.slow
def test_identification_recovers_a_simulated_rig(identified):
    """Issue 29's bound on the heavier-hub rig from the nominal start: the command passes its
    gates (exit 0, link written), every physical parameter within 3 % (the rig is in the
    model's family, so only the sensors' noise, quantisation and the drive's burst stand
    between data and truth), the torque offset (truth 0) within 0.5 mN m (half of the 1.1 mN m
    the fit against the count's middle left on this rig; the study's interval half-width is
    0.02 mN m), the held-out hub NRMSE under 5 %."""
    rc, report, _, link = identified
    assert rc == 0 and report["passed"] and link.exists(), report["failures"]
    for key in ("flexural_stiffness", "hub_inertia", "torque_gain", "rayleigh_alpha",
                "rayleigh_beta", "hub_coulomb_friction"):
        assert _rel(identified, key) < 0.03, key
    assert abs(report["parameters"]["torque_offset"]["value"]) < 0.5e-3
    assert report["held_out"][0]["nrmse_q_pct"] < 5.0


@pytest.mark.slow
def test_identification_recovers_the_viscous_friction(identified):
    """Within issue 29's 10 %."""
    assert _rel(identified, "hub_viscous_friction") < 0.10


def test_identify_cli_refuses_an_unconverged_fit_and_writes_it_only_when_forced(tmp_path, capsys):
    """One evaluation cannot converge: exit 1, the report says which gate and what to try, no
    link file; with --force the file is written, marked as failed in its first lines, and
    still a link file the nodes accept. Every bag is fitted and validated by leaving it out."""
    import json

    from flexlink_sim.identify_cli import main
    model = FlexibleLinkModel(LinkParameters())
    bags = []
    for i, exp in enumerate([Experiment("chirp", q_op_deg=4.0, duration_s=1.5),
                             Experiment("prbs", q_op_deg=-4.0, duration_s=1.5, f1_hz=50.0)]):
        write_bag(run_experiment(model, exp, rig_config=RigConfig(seed=i)), tmp_path / f"b{i}")
        bags.append(str(tmp_path / f"b{i}"))
    out = tmp_path / "link.yaml"
    args = bags + ["--params", str(CONFIG / "link_table1.yaml"), "--max-evaluations", "1",
                   "--json", str(tmp_path / "id.json"), "--output", str(out),
                   "--plot", str(tmp_path / "plots")]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "FAILED (convergence)" in err and "raise --max-evaluations" in err
    assert "no link file written" in err and not out.exists()
    report = json.loads((tmp_path / "id.json").read_text())
    assert not report["passed"] and report["link_file"] is None
    assert "convergence" in {f["gate"] for f in report["failures"]}
    assert set(report["parameters"]) >= {"flexural_stiffness", "torque_gain", "hub_coulomb_friction"}
    assert report["held_out_bags"] == [] and report["fitted_bags"] == bags
    assert [v["bag"] for v in report["validation"]] == bags      # each left out once
    assert all(Path(p).exists() for p in report["plots"])
    assert any(p.endswith("spectrum.png") for p in report["plots"])

    assert main(args + ["--force"]) == 1
    assert "marked as failed" in capsys.readouterr().err
    text = out.read_text()
    assert text.startswith("# FAILED the identification's quality gates")
    assert load_parameters(out).length == 1.5          # a link file the nodes accept
    assert main([str(tmp_path / "nope"), "--params", str(CONFIG / "link_table1.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_identification_fits_the_strain_gauge_gain_and_bias():
    """A link file whose amplifier gain is 12 % low records strain 1.12 times too large (the
    plant divides the volts by the file's gain), plus what the zeroing at start-up left: the
    fit must find the true gain within 2 % and the bias within 10 % of its size, and without
    the option report neither. Short records (1.5 s each, chirp and PRBS, EJ 6 % off the
    nominal): the gain is fixed by the ratio of strain to hub motion, which every sample
    shows; 12 evaluations, the fit converges in fewer."""
    nominal = LinkParameters()
    ej = nominal.flexural_stiffness * 0.94
    truth = nominal.replace(flexural_stiffness=ej, young_modulus=nominal.young_modulus * 0.94,
                            hub_coulomb_friction=0.05)
    true_gain, bias = 1.12 * nominal.strain_gauge_gain, 3e-6
    model = FlexibleLinkModel(truth)
    recs = []
    for i, exp in enumerate([Experiment("chirp", q_op_deg=5.0, duration_s=1.5),
                             Experiment("prbs", q_op_deg=-5.0, duration_s=1.5, f1_hz=100.0,
                                        seed=77)]):
        rec = run_experiment(model, exp, rig_config=RigConfig(seed=i))
        rec.strain = rec.strain * (true_gain / nominal.strain_gauge_gain) + bias
        recs.append(rec)
    res = identify(recs, nominal, fit_strain_gauge=True, max_nfev=12, cross_validate=False)
    gain = res.estimates["strain_gauge_gain"]["value"]
    assert abs(gain - true_gain) / true_gain < 0.02, gain
    assert res.params.strain_gauge_gain == pytest.approx(gain)
    assert abs(res.estimates["strain_bias"]["value"] - bias) < 0.1 * bias
    assert abs(res.estimates["flexural_stiffness"]["value"] - ej) / ej < 0.02
    assert res.fit[0]["nrmse_strain_pct"] < 10.0
    plain = identify(recs, nominal, max_nfev=1, cross_validate=False)
    assert "strain_gauge_gain" not in plain.estimates and "strain_bias" not in plain.estimates
