"""What flexlink-identify promises beyond a fit (issue 29): an excitation inside its torque
budget, a spectrum check that finds the modes, intervals from the residuals' own correlation,
and quality gates that refuse a link the data contradict.

References are independent of the code under test: the analytic pinned-free frequencies of an
Euler-Bernoulli beam, a linear regression whose estimate's covariance is known in closed form,
and a glass-fibre link built from its own numbers.
"""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.signal

from flexlink_model import FlexibleLinkModel, LinkParameters, load_parameters
from flexlink_sim.identification import (IDENTIFY_PRESET, Experiment, HoldController,
                                         run_experiment, write_bag)
from flexlink_sim.identify import _covariance, _inseparable, spectrum_check, strain_peaks
from flexlink_sim.rig import RigConfig

CONFIG = Path(__file__).resolve().parents[2] / "config"

# The glass-fibre fits are CPU-bound (37 and 60 s of CPU in 122 and 220 s of wall in a
# two-worker run of the suite); in a three-worker run beside a busy process at load ~20 the
# refused one got a tenth of a core and ran into pytest-timeout's 300 s. The timeout only bounds
# a hang: 1200 s (test_identification.py's).
pytestmark = pytest.mark.timeout(1200)


@pytest.mark.parametrize("ej_factor", [1.0, 1.5, 0.6], ids=["nominal", "stiffer", "softer"])
def test_identify_preset_commands_saturate_on_under_one_percent_of_the_samples(ej_factor):
    """The amplitude is planned for 80 % of the torque limit counting the hold's feedback to
    the motion the excitation makes (main's PRBS, which counted only the hold's feed-forward,
    sat at +-10 N m on 8.7-10.2 % of its samples on these three links). What the linear plan
    misses (the quantised, filtered speed in the hold's damping, friction) must stay inside
    the remaining 20 %: under 1 % of the samples at the limit (issue 29)."""
    nominal = LinkParameters()
    params = nominal.replace(flexural_stiffness=nominal.flexural_stiffness * ej_factor,
                             young_modulus=nominal.young_modulus * ej_factor)
    model = FlexibleLinkModel(params)
    for i, exp in enumerate(IDENTIFY_PRESET):
        rec = run_experiment(model, exp, rig_config=RigConfig(seed=i))
        saturated = np.mean(np.abs(rec.effort) >= params.torque_limit * (1 - 1e-9))
        assert saturated < 0.01, (exp.kind, saturated)
        # ... and it still excites: the hub moves by more than 20 encoder counts
        assert np.ptp(np.degrees(rec.position)) > 20 * 0.0225, exp.kind


def _response_peaks(params: LinkParameters, q_op: float, dt: float) -> list[float]:
    """Resonances [Hz] of the sampled linear link with the PD hold closed at ``q_op``: the local
    maxima of |H(e^{j w dt})| from excitation torque to strain on a 0.01 Hz grid, H = C (zI -
    A_cl)^-1 B (a frequency response: a second formulation beside the eigenvalues the code
    uses), those standing 6 dB (12 dB in power) above the response around them."""
    model = FlexibleLinkModel(params)
    lin = model.linearize(q_op).discretize(dt)
    hold = HoldController(model, q_op, dt=dt)
    a_cl = lin.A.copy()
    a_cl[:, model.q_index] -= lin.B[:, 0] * hold.kp
    a_cl[:, -1] -= lin.B[:, 0] * hold.kd
    f = np.arange(2.0, 120.0, 0.01)
    eye = np.eye(a_cl.shape[0])
    db = np.array([20 * math.log10(abs(lin.C_strain[0] @ np.linalg.solve(
        np.exp(2j * math.pi * fk * dt) * eye - a_cl, lin.B[:, 0]))) for fk in f])
    idx, _ = scipy.signal.find_peaks(db, prominence=6.0)
    return [float(x) for x in f[idx]]


def test_spectrum_check_finds_the_modes_the_model_with_the_hold_has():
    """Table I's rod with the rig's strain noise and burst, a chirp (0.3-60 Hz) and a PRBS
    (100 Hz bits) at +-5 deg: each resonance of the linear model with the hold below 100 Hz
    (found by its frequency response, :func:`_response_peaks`) must be among the merged peaks
    within 5 %: the hold's damping gives the mode a damping ratio of about 0.15 on this light
    hub, a half-power band of +-15 %, and the chirp's 1/f spectrum tilts that broad peak down
    by a few percent (seen: 2.3 %); Welch bins are 0.12 Hz. Each must be paired by the check
    with the model's mode, and no two peaks of one recording may lie within the merge distance (main listed 48.4 / 50.9 / 52.6 Hz and missed a mode).
    The hub-free modes (16.6 and 49.6 Hz) are not what a held run shows: they are reported
    for reference only."""
    params = LinkParameters()
    model = FlexibleLinkModel(params)
    recs = [run_experiment(model, Experiment("chirp", q_op_deg=5.0, duration_s=6.0),
                           rig_config=RigConfig(seed=3)),
            run_experiment(model, Experiment("prbs", q_op_deg=-5.0, duration_s=6.0, f1_hz=100.0,
                                             seed=77), rig_config=RigConfig(seed=4))]
    # one resonance shows in the strain below the PRBS's 100 Hz (20.0 Hz; the held second
    # mode, 67 Hz, has the gauge near its strain node and no peak in the response)
    expected = [f for f in _response_peaks(params, math.radians(5.0), 1e-3) if f < 100.0]
    assert len(expected) >= 1, expected
    check = spectrum_check(recs, params)
    peaks = np.array(check["measured_strain_peaks_hz"])
    for f in expected:
        assert np.min(np.abs(peaks - f) / f) < 0.05, (f, peaks)
        pair = min(check["pairs"], key=lambda p: abs(p["model_hz"] - f))
        # the check's model frequency (the eigenvalue's damped frequency w_n sqrt(1 - zeta^2),
        # at the chirp's +5 deg) and the response's peak on a 0.01 Hz grid: one resonance, the
        # two within zeta^2 / 2 + the grid (about 1.2 % at zeta 0.15): 2 %
        assert abs(pair["model_hz"] - f) / f < 0.02, (f, check["pairs"])
        assert pair["measured_hz"] is not None and abs(pair["measured_hz"] - f) / f < 0.05
    for r in recs:
        own = strain_peaks(r)
        assert np.all(np.diff(own) / own[:-1] > 0.08), own


def test_block_covariance_covers_correlated_noise_the_white_one_does_not():
    """Linear regression y = X theta + e with AR(1) noise (rho 0.95, the correlation of a
    quantised, slowly moving hub): the estimate's covariance is (X^T X)^-1 X^T S X (X^T X)^-1
    with S_ij = s^2 rho^|i-j| / (1 - rho^2), computed here in closed form. The white-noise
    formula underestimates the spread by about sqrt((1 + rho) / (1 - rho)) = 6x; the block
    sandwich (blocks of 200 samples, 10 times the correlation length 1 / (1 - rho)) must be
    within a factor 1.6 of the truth in standard deviation (each
    is estimated from one noise draw of 20 blocks: a relative spread of about 1 / sqrt(20) =
    22 % in variance terms, so 1.6 in standard deviation is beyond 2 sigma), the white one
    below half of it."""
    rng = np.random.default_rng(5)
    n, rho = 4000, 0.95
    t = np.arange(n) / 1000.0
    X = np.column_stack([np.sin(2 * math.pi * 0.7 * t), np.cos(2 * math.pi * 1.3 * t), np.ones(n)])
    lag = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    S = rho ** lag / (1 - rho ** 2)
    bread = np.linalg.inv(X.T @ X)
    true_sd = np.sqrt(np.diag(bread @ X.T @ S @ X @ bread))
    e = np.empty(n)
    e[0] = rng.standard_normal() / math.sqrt(1 - rho ** 2)
    for k in range(1, n):
        e[k] = rho * e[k - 1] + rng.standard_normal()
    theta = bread @ X.T @ e
    fun = e - X @ theta                       # the residual at the optimum
    covs = _covariance(X, fun, np.arange(n) // 200, [((0, n),)], replicates=400)
    ratio = np.sqrt(np.diag(covs["block"])) / true_sd
    assert np.all((ratio > 1 / 1.6) & (ratio < 1.6)), ratio
    assert np.all(np.sqrt(np.diag(covs["white"])) / true_sd < 0.5)
    # The shift estimate's known blind spot (why it is not the reported one): a residual
    # shifted in time keeps its sum, which the fit made zero, so a parameter whose Jacobian
    # column is constant (here the mean; in the link, the torque offset) gets almost no spread.
    shift = np.sqrt(np.diag(covs["shift"])) / true_sd
    assert shift[2] < 0.2, shift


def test_inseparable_pairs_are_reported_from_the_correlation():
    corr = {"a": {"a": 1.0, "b": -0.96, "c": 0.2}, "b": {"a": -0.96, "b": 1.0, "c": 0.1},
            "c": {"a": 0.2, "b": 0.1, "c": 1.0}}
    assert _inseparable(corr) == [{"a": "a", "b": "b", "correlation": -0.96}]


def _glass_truth() -> LinkParameters:
    """The glass-fibre rig of issue 29 (0.8 m, EJ about 4 N m^2): the measured file
    (config/link_glass_fibre.yaml) with the dynamics a rig has that the file does not know."""
    measured = load_parameters(CONFIG / "link_glass_fibre.yaml")
    return measured.replace(hub_inertia=0.002, rayleigh_alpha=0.6, rayleigh_beta=1.0e-4,
                            hub_viscous_friction=0.004, hub_coulomb_friction=0.01,
                            torque_gain=1.04, torque_offset=0.005)


@pytest.fixture(scope="module")
def glass_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("glass")
    model = FlexibleLinkModel(_glass_truth())
    bags = []
    for i, exp in enumerate(IDENTIFY_PRESET):
        write_bag(run_experiment(model, exp, rig_config=RigConfig(seed=i)), root / f"{i:02d}-{exp.kind}")
        bags.append(str(root / f"{i:02d}-{exp.kind}"))
    return root, bags


@pytest.mark.slow
def test_glass_fibre_link_started_from_table1_is_refused(glass_bags, capsys):
    """Started from the steel rod's file (1.5 m, EJ 191.67), the fit of the glass-fibre data
    must not be written as a success: exit 1, no link file, and the message names the
    geometry gate and what to try; Young's modulus is never rewritten silently. The command
    as a user runs it (validation on): its first stage's EJ is already beyond the gate's factor
    squared, so it stops there and says so, without the second stage and the three
    leave-one-out refits (which can add failures, never remove one)."""
    from flexlink_sim.identify_cli import main
    root, bags = glass_bags
    out = root / "from-table1.yaml"
    rc = main(bags + ["--params", str(CONFIG / "link_table1.yaml"), "--output", str(out),
                      "--json", str(root / "from-table1.json")])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert not out.exists()
    report = json.loads((root / "from-table1.json").read_text())
    assert not report["passed"] and report["link_file"] is None
    gates = {f["gate"] for f in report["failures"]}
    assert "geometry" in gates, report["failures"]
    assert "FAILED (geometry)" in err and "measure them again" in err
    assert "young_modulus written as" in err or "young_modulus" not in report["rewritten_measured_keys"]
    assert "stopped after its first stage" in report["stopped_early"] and "first stage" in err
    assert report["validation"] == []


@pytest.mark.slow
def test_glass_fibre_link_from_its_measured_geometry_is_accepted(glass_bags, capsys):
    """The same data from the measured file: every gate passes, the link is written, and the
    stiffness and drive gain are those of the rig (within 3 %, issue 29)."""
    from flexlink_sim.identify_cli import main
    root, bags = glass_bags
    out = root / "measured.yaml"
    rc = main(bags + ["--params", str(CONFIG / "link_glass_fibre.yaml"), "--output", str(out),
                      "--json", str(root / "measured.json")])
    err = capsys.readouterr().err
    assert rc == 0, err
    truth = _glass_truth()
    found = load_parameters(out)
    for key in ("flexural_stiffness", "hub_inertia", "torque_gain"):
        assert abs(getattr(found, key) - getattr(truth, key)) / getattr(truth, key) < 0.03, key
    report = json.loads((root / "measured.json").read_text())
    assert report["passed"] and len(report["validation"]) == 3
    assert report["stopped_early"] is None


def test_the_first_stage_stops_the_fit_only_far_beyond_the_geometry_gate():
    """flexlink-identify stops after its first stage when EJ or the drive gain is beyond the
    geometry gate's factor squared (1.3^2 = 1.69), and only then: EJ at 1.7 and 1/1.7 times the
    file's E a b^3 / 12, or the gain at 1.7, stop it; 1.6 (refused by the gate at the end, yet
    close enough that the second stage is still run) and the file's own link do not."""
    from flexlink_sim.identify import decisive_geometry
    measured = LinkParameters()
    stop_if = decisive_geometry(measured)
    ej = measured.young_modulus * measured.width * measured.thickness ** 3 / 12.0
    for factor in (1.7, 1 / 1.7):
        assert "first stage" in stop_if(measured.replace(flexural_stiffness=ej * factor,
                                                         young_modulus=measured.young_modulus
                                                         * factor))
    assert "first stage" in stop_if(measured.replace(torque_gain=1.7))
    assert stop_if(measured.replace(flexural_stiffness=ej * 1.6,
                                    young_modulus=measured.young_modulus * 1.6)) is None
    assert stop_if(measured) is None



def test_the_fit_simulates_a_start_angles_column_on_its_recording_alone_and_a_refit_reuses_its_simulations(
        monkeypatch):
    """The fit keeps its latest simulations (:meth:`_Problem.simulate`). The reference is the
    fit as it was, written here: ``least_squares`` with its forward differences on residuals
    that simulate every recording anew at every point (the first stage's: the hub reading's
    distance to the count's middle, the strain, with the problem's weights). The fit must end at
    the reference's estimate exactly (the same simulations give the same numbers) in the same
    evaluations, and simulate fewer recordings by exactly the start angles' columns: a start
    angle moves only its own recording, so its column simulates that one (the others are the
    point's own), 3 recordings x 2 fewer per Jacobian. A leave-one-out refit starts where the
    fit ended: given the fit's simulations it simulates nothing for its first residuals and
    Jacobian (its two recordings once at the point and once per link parameter, and each once
    for its start angle: fewer by as many) and ends where the refit that simulates them anew ends, exactly."""
    from concurrent.futures import ThreadPoolExecutor

    import scipy.optimize

    import flexlink_sim.identify as fit
    from flexlink_sim.identify import FITTED, _Problem, encoder_reading
    truth = LinkParameters().replace(hub_inertia=0.015, hub_coulomb_friction=0.05)
    model = FlexibleLinkModel(truth)
    recs = [run_experiment(model, Experiment(kind, q_op_deg=q, duration_s=1.0),
                           rig_config=RigConfig(seed=i))
            for i, (kind, q) in enumerate((("decay", 0.0), ("chirp", 8.0), ("prbs", -8.0)))]
    nominal = LinkParameters()
    plain, calls = fit.simulate_recording, []
    monkeypatch.setattr(fit, "simulate_recording",
                        lambda *a, **k: calls.append(1) or plain(*a, **k))

    def problem(runs, **kwargs):
        return _Problem(runs, nominal, dict(FITTED), False, 1.0, nominal.torque_limit, **kwargs)

    fitted = problem(recs)
    k = len(fitted.keys)

    def anew(theta):
        p = fitted.to_params(theta)
        out = []
        for r, (wq, ws, wn), res, q0 in zip(recs, fitted.weights, fitted.resolution,
                                            fitted.start_angles(theta)):
            q, s = plain(p, r, q0=q0)
            calls.append(1)
            out += [wn * wq * (encoder_reading(q, res) - r.position), wn * ws * (s - r.strain)]
        return np.concatenate(out)

    with ThreadPoolExecutor(max_workers=2) as pool:
        theta0 = np.zeros(fitted.n_theta)
        sol = fitted.solve(theta0, 8, pool)
        fit_calls, calls[:] = len(calls), []
        reference = scipy.optimize.least_squares(anew, theta0,
                                                 bounds=(fitted.lower, fitted.upper),
                                                 method="dogbox", x_scale=1.0, diff_step=1e-4,
                                                 max_nfev=8, ftol=1e-7)
        reference_calls, calls[:] = len(calls), []
        # the leave-one-out refit of the first recording, with and without the fit's simulations
        warm = np.delete(sol.x, k)
        refits = []
        for known in (fitted.simulations, None):
            rest = problem(recs[1:], weights=fitted.weights[1:], known=known)
            refits.append((rest.solve(warm, 2, pool).x, len(calls)))
            calls[:] = []
    np.testing.assert_array_equal(sol.x, reference.x)
    assert sol.nfev == reference.nfev and sol.njev == reference.njev and sol.njev > 2
    assert reference_calls - fit_calls == sol.njev * len(recs) * (len(recs) - 1), \
        (reference_calls, fit_calls)
    (x_known, calls_known), (x_anew, calls_anew) = refits
    np.testing.assert_array_equal(x_known, x_anew)
    assert calls_anew - calls_known == 2 * (1 + k) + 2, (calls_anew, calls_known)
