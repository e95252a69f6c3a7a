"""flexlink-tune: candidates are judged by their worst case over the uncertain links, the spec
check is re-done here on an independent run of the chosen preset, and the preset is a file the
controllers read."""
import math

import pytest

from flexlink_control.lq import LQSettings
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_sim.experiment import run_closed_loop
from flexlink_control.scenarios import Scenario
from flexlink_sim.tune import load_spec, pareto_front, violations

SHORT = Scenario("short", ((0.0, 0.0), (0.05, math.radians(2.0))), 1.0, ("lq",))


def test_tune_cli_lq_picks_a_candidate_that_meets_the_spec(tmp_path, capsys):
    from flexlink_sim.tune_cli import main
    scen = tmp_path / "s.yaml"
    scen.write_text("duration_s: 1.0\ncontrollers: [lq]\nsteps:\n  - {t: 0.0, q_ref_deg: 0.0}\n"
                    "  - {t: 0.05, q_ref_deg: 2.0}\n")
    spec = tmp_path / "spec.yaml"
    # On this 2 deg step the config/lq.yaml weights overshoot ~30 %; 1/100 of them leaves the
    # feed-forward nearly alone against a weak feedback and overshoots ~59 %: a 40 % bound
    # separates them (both rise within 0.4 s).
    spec.write_text("rise_time_s_max: 0.4\novershoot_pct_max: 40\n")
    unc = tmp_path / "u.yaml"
    unc.write_text("flexural_stiffness: 0.05\nhub_inertia: 0.1\n")
    out = tmp_path / "lq_tuned.yaml"
    rc = main(["--controller", "lq", "--spec", str(spec), "--output", str(out), "--scenario",
               str(scen), "--angle-scales", "0.01", "1.0", "--vibration-scales", "0.0",
               "--uncertainty", str(unc), "--samples", "1", "--linear-draws", "2", "--workers", "2",
               "--no-progress",
               "--plot", str(tmp_path / "tradeoff.png")])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert (tmp_path / "tradeoff.png").exists()
    chosen = LQSettings.from_yaml(out)
    from flexlink_common.config_files import config_path
    base = LQSettings.from_yaml(config_path("lq"))
    assert chosen.q_weights[1] == pytest.approx(base.q_weights[1])   # the fast candidate (x1)
    res = run_closed_loop(SHORT, "lq", model=FlexibleLinkModel(LinkParameters()), settings=chosen)
    assert not violations(res.metrics, load_spec(spec))
    assert "overshoot_pct = " in err and "meets the spec" in err


def test_spec_and_pareto():
    with pytest.raises(ValueError, match="unknown spec key 'rise_time'"):
        load_spec({"rise_time": 1.0})
    with pytest.raises(ValueError, match="must be a finite number >= 0"):
        load_spec({"overshoot_pct_max": -1})
    spec = load_spec({"settling_time_s_max": 1.0})
    assert violations({"settling_time_s": None, "qp_failures": 0}, spec)
    assert violations({"settling_time_s": 0.5, "qp_failures": 2}, spec) == ["2 QP failures"]
    assert not violations({"settling_time_s": 0.5, "qp_failures": 0}, spec)
    assert pareto_front([(1, 3), (2, 2), (3, 1), (2, 3), (math.inf, 0.5)]) == [0, 1, 2, 4]


def _deg_step(name, start_deg, end_deg, controller):
    return Scenario(name, ((0.0, math.radians(start_deg)), (0.05, math.radians(end_deg))), 1.5,
                    (controller,))


def _write_scenario(path, scenario):
    steps = "".join(f"  - {{t: {t}, q_ref_deg: {math.degrees(q):.6f}}}\n"
                    for t, q in scenario.steps)
    path.write_text(f"duration_s: {scenario.duration_s}\ncontrollers: [lq]\nsteps:\n{steps}")
    return str(path)


def test_a_candidate_that_meets_the_spec_on_one_move_and_misses_it_on_another_is_rejected(
        tmp_path, capsys):
    """flexlink-tune judges a candidate by its worst step over the moves (issue 29): the LQ
    preset on a -20 -> +20 deg step (the torque saturates, which holds the overshoot down) and
    on a 0 -> 2 deg step (nothing saturates: the linear loop overshoots more). The bound is set
    between the two overshoots measured here by independent runs, so the candidate meets it on
    the large move and misses it on the small one."""
    from flexlink_common.config_files import config_path
    from flexlink_sim.rig import RigConfig
    from flexlink_sim.tune_cli import main
    large, small = _deg_step("large", -20.0, 20.0, "lq"), _deg_step("small", 0.0, 2.0, "lq")
    preset = LQSettings.from_yaml(config_path("lq"))
    overshoot = {s.name: run_closed_loop(s, "lq", model=FlexibleLinkModel(LinkParameters()),
                                         settings=preset, rig_config=RigConfig(seed=0),
                                         progress=False).metrics["overshoot_pct"]
                 for s in (large, small)}
    # Precondition (measured ~19 % and ~28 %): the moves differ by far more than the noise moves
    # an overshoot between seeds (the encoder's count, 0.3 % of a 2 deg step).
    assert overshoot["small"] - overshoot["large"] > 3.0, overshoot
    bound = (overshoot["small"] + overshoot["large"]) / 2
    spec = tmp_path / "spec.yaml"
    spec.write_text(f"overshoot_pct_max: {bound}\n")
    files = [_write_scenario(tmp_path / f"{s.name}.yaml", s) for s in (large, small)]
    common = ["--controller", "lq", "--spec", str(spec), "--angle-scales", "1.0",
              "--vibration-scales", "1.0", "--workers", "1", "--no-progress"]

    out = tmp_path / "both.yaml"
    assert main(common + ["--output", str(out), "--scenario", *files]) == 1
    err = capsys.readouterr().err
    assert not out.exists()
    line = next(ln for ln in err.splitlines() if "overshoot_pct = " in ln)
    for shown in ("rise ", "overshoot ", "settling ", "vibration "):
        assert shown in line, line
    # The worst step is the small move's, with its own overshoot, and the violation names it.
    assert (f"overshoot_pct = {overshoot['small']:.4g} > {bound:.4g} on small on nominal, step "
            "+0 -> +2 deg") in line, line
    assert "moves large, small" in err

    out = tmp_path / "large_only.yaml"
    assert main(common + ["--output", str(out), "--scenario", files[0]]) == 0, \
        capsys.readouterr().err
    assert LQSettings.from_yaml(out) == preset


def test_tune_refuses_a_preset_the_linear_check_finds_unstable_on_a_corner_that_oscillates():
    """flexlink-tune's stability check covers every corner of the uncertainty set, not only
    the simulated plants: with no draw simulated (samples 0) the paper's Test 1 preset still
    fails it on a corner, and that corner, simulated here with the controller on the nominal
    model, ends in a sustained oscillation (the issue's limit cycle), while mpc_robust is chosen."""
    import re

    from flexlink_common.config_files import config_path
    from flexlink_control.mpc_settings import MPCSettings
    from flexlink_sim.sweeps import corner_parameters, load_uncertainty
    from flexlink_sim.tune import tune
    from flexlink_control.scenarios import PRESETS
    nominal = LinkParameters()
    unc = load_uncertainty(config_path("uncertainty_default"))
    move = Scenario("test1-short", PRESETS["test1"].steps, 1.5, ("mpc",))
    cands = [MPCSettings.from_yaml(config_path(p)).to_dict() for p in ("mpc_test1", "mpc_robust")]
    result = tune("mpc", nominal, {}, move, cands, uncertainty=unc, workers=1, progress=False)
    assert result.linear_plants == 1 + 16                # nominal and the 2^4 corners
    assert result.chosen == 1, result.broken
    assert result.broken[0] and all(b.startswith("linear check: ") for b in result.broken[0])
    assert not result.worst[0]["oscillating"]             # on the nominal plant it is fine
    first = re.match(r"linear check: corner (\d+) \(", result.broken[0][0])
    assert first, result.broken[0]
    corner = corner_parameters(nominal, unc)[int(first.group(1))]
    run = run_closed_loop(move, "mpc", model=FlexibleLinkModel(corner),
                          controller_model=FlexibleLinkModel(nominal),
                          settings=MPCSettings.from_dict(cands[0]), progress=False)
    assert run.metrics["oscillating"], run.metrics["oscillation_frequency_hz"]


def test_the_tradeoff_figure_names_every_marker_and_draws_the_spec_bounds():
    """Four candidates: two meet the spec, one breaks it, one never settled (not drawn, said in
    the title); the legend names each kind of marker with its count, the Pareto front, the
    chosen one and both spec bounds, and the bounds are drawn at the spec's values."""
    import matplotlib.pyplot as plt

    from flexlink_sim.tune import TuneResult, tradeoff_figure
    worst = [{"settling_time_s": 0.5, "vibration_settling_time_s": 0.8},
             {"settling_time_s": 0.7, "vibration_settling_time_s": 0.6},
             {"settling_time_s": 1.4, "vibration_settling_time_s": 0.5},
             {"settling_time_s": None, "vibration_settling_time_s": 0.5}]
    result = TuneResult([{}] * 4, worst, [[], [], ["settling_time_s = 1.4 > 1.0"], ["never"]],
                        0, [0, 1, 2], 1.0, "local")
    spec = {"settling_time_s_max": 1.0, "vibration_settling_time_s_max": 0.9}
    fig = tradeoff_figure(result, "scenario s: controller lq, plant Table I", spec)
    try:
        (ax,) = fig.axes
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels == ["candidate: meets the spec (worst case) (2)",
                          "candidate: breaks the spec (1)", "Pareto front", "chosen",
                          "spec: settling_time_s <= 1 s", "spec: vibration_settling_time_s <= 0.9 s"]
        assert "1 candidates never settled" in ax.get_title()
        assert "controller lq" in ax.get_title()
        bounds = {line.get_label(): (list(line.get_xdata()), list(line.get_ydata()))
                  for line in ax.lines if line.get_label().startswith("spec:")}
        assert bounds["spec: settling_time_s <= 1 s"][0] == [1.0, 1.0]
        assert bounds["spec: vibration_settling_time_s <= 0.9 s"][1] == [0.9, 0.9]
    finally:
        plt.close(fig)
