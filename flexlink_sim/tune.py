"""Controller tuning on a given link against a spec, robust over an uncertainty set (ROS-free).

Each candidate (a settings mapping: MPC weights and horizon, or LQ weights) runs every move (a
scenario: by default :data:`DEFAULT_MOVES`, Test 1 and a large and a small step) on the nominal
link and on links drawn from the uncertainty set, as one sweep (:mod:`flexlink_sim.sweeps`:
local pool or Dask). The links are plants: the observer and the controller are always built on
the model link, so the worst case is over model error. A candidate's score is its worst step:
each metric's worst over every step of every move on every link. It meets the spec when that
worst case does, with the torque inside its limits, no QP failure, no run ending in a sustained
oscillation, and a stable loop with a positive disk margin by the linear check
(:mod:`flexlink_control.robustness`) on every plant of the set: the nominal link, the 2^k
corners of the uncertainty intervals, and the drawn links (the simulated ones and
``linear_draws`` more; the check costs a fraction of a second per plant, a simulation seconds).
The trade-off printed and plotted is worst settling time against worst vibration settling time,
with its Pareto front; the chosen candidate is the feasible one that settles first.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence


from flexlink_control import construction
from flexlink_control.scenarios import Scenario, get_scenario
from flexlink_model import LinkParameters

from .sweeps import (RunSpec, corner_parameters, read_mapping, relative_change, run_sweep,
                     sample_parameters)

__all__ = ["SPEC_KEYS", "DEFAULT_MOVES", "load_spec", "violations", "mpc_candidates",
           "lq_candidates", "CANDIDATE_GRIDS", "candidates", "tune", "worst_step",
           "linear_check", "TuneResult", "pareto_front", "plot_tradeoff",
           "tradeoff_figure"]

#: The moves a candidate is judged on when none is named: the paper's Test 1 (+15 -> -10 deg),
#: a large step (-20 -> +20 deg: the torque and its rate saturate for longest) and a small one
#: (0 -> 2 deg: nothing saturates, the linear loop alone sets the overshoot). A preset tuned on
#: one step size can miss its spec on another (issue 29: 2 % overshoot met on the 5 deg step,
#: 2.21 % on Test 1).
DEFAULT_MOVES: tuple = (
    "test1",
    Scenario("large-step", ((0.0, math.radians(-20.0)), (0.5, math.radians(20.0))), 4.0,
             ("mpc", "lq")),
    Scenario("small-step", ((0.0, 0.0), (0.5, math.radians(2.0))), 4.0, ("mpc", "lq")),
)

#: Spec keys: the metric each bounds from above.
SPEC_KEYS = {"rise_time_s_max": "rise_time_s", "overshoot_pct_max": "overshoot_pct",
             "settling_time_s_max": "settling_time_s",
             "vibration_settling_time_s_max": "vibration_settling_time_s"}


def load_spec(source: str | Path | Mapping[str, Any]) -> dict[str, float]:
    """Read a spec (YAML file or mapping) of upper bounds, e.g. ``settling_time_s_max: 1.5``."""
    where, data = read_mapping(source, "spec", f"{sorted(SPEC_KEYS)} to bounds")
    out = {}
    for key, value in data.items():
        if key not in SPEC_KEYS:
            raise ValueError(f"{where}: unknown spec key {key!r}; allowed: {sorted(SPEC_KEYS)} "
                             f"(torque within limits and 0 QP failures are always required)")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and value >= 0):
            raise ValueError(f"{where}: {key} = {value!r}: must be a finite number >= 0")
        out[key] = float(value)
    return out


def violations(metrics: Mapping[str, Any], spec: Mapping[str, float]) -> list[str]:
    """What in ``metrics`` breaks ``spec`` (empty: it meets it). A metric that is None (never
    rose, never settled) breaks its bound."""
    out = []
    where = metrics.get("worst_at", {})
    for key, bound in spec.items():
        value = metrics.get(SPEC_KEYS[key])
        if value is None or not (value <= bound):
            at = where.get(SPEC_KEYS[key])
            shown = "never" if value is None else f"{value:.4g}"
            out.append(f"{SPEC_KEYS[key]} = {shown} > {bound:.4g}" + (f" on {at}" if at else ""))
    if metrics.get("torque_limit_exceeded"):
        out.append("torque outside its limits")
    if metrics.get("qp_failures"):
        out.append(f"{metrics['qp_failures']} QP failures")
    if metrics.get("oscillating"):
        out.append("ends in a sustained oscillation")
    return out


def mpc_candidates(base: Mapping[str, Any], angle_scales: Sequence[float],
                   vibration_scales: Sequence[float], horizons: Sequence[int]) -> list[dict]:
    """Grid of MPC settings: the base's q_weights = [Q(u_mid), Q(q)] scaled, and Hp."""
    out = []
    for sa, sv, hp in itertools.product(angle_scales, vibration_scales, horizons):
        qv, qa = base["q_weights"]
        out.append({**base, "q_weights": [float(qv * sv), float(qa * sa)],
                    "prediction_horizon": int(hp)})
    return out


def lq_candidates(base: Mapping[str, Any], angle_scales: Sequence[float],
                  vibration_scales: Sequence[float]) -> list[dict]:
    """Grid of LQ settings relative to ``base``: its angle and integral weights scaled together,
    and its Q(u_mid) scaled (a factor 0 drops the vibration weight)."""
    out = []
    for sa, sv in itertools.product(angle_scales, vibration_scales):
        out.append({**base, "q_weights": [float(base["q_weights"][0] * sv),
                                          float(base["q_weights"][1] * sa)],
                    "integral_weight": float(base["integral_weight"] * sa)})
    return out


def _mpc_grid(base, angle_scales, vibration_scales, horizons) -> list[dict]:
    if any(s <= 0 for s in (*angle_scales, *vibration_scales)):
        raise ValueError("--angle-scales and --vibration-scales must be > 0")
    if any(h < base["control_horizon"] for h in horizons):
        raise ValueError(f"--horizons must be >= the control horizon {base['control_horizon']}")
    return mpc_candidates(base, angle_scales, vibration_scales, horizons)


def _lq_grid(base, angle_scales, vibration_scales, horizons) -> list[dict]:
    return lq_candidates(base, angle_scales, vibration_scales)    # no horizon to vary


#: The candidate grid of each controller that can be tuned here:
#: ``grid(base settings dict, angle_scales, vibration_scales, horizons) -> [settings dict]``.
CANDIDATE_GRIDS = {"mpc": _mpc_grid, "lq": _lq_grid}


def candidates(controller: str, base: Mapping[str, Any], angle_scales: Sequence[float],
               vibration_scales: Sequence[float], horizons: Sequence[int]) -> list[dict]:
    """The grid of ``controller`` around ``base`` (:data:`CANDIDATE_GRIDS`); a ValueError for a
    controller without one or for scales and horizons it cannot take."""
    grid = CANDIDATE_GRIDS.get(controller) or construction.controller_kind(controller).candidate_grid
    if grid is None:
        raise ValueError(f"controller {controller!r} has no candidate grid (its ControllerKind's "
                         f"candidate_grid); tunable: {sorted(CANDIDATE_GRIDS)} and controllers "
                         "that give one")
    return grid(base, angle_scales, vibration_scales, horizons)


@dataclass
class TuneResult:
    candidates: list[dict]
    worst: list[dict]            # worst-step metrics of each candidate over moves and links
    broken: list[list[str]]      # spec violations of each (empty: meets the spec)
    chosen: int | None
    front: list[int]
    runs_per_second: float
    engine: str
    moves: list[str] | None = None    # names of the moves every candidate ran
    linear_plants: int = 0       # plants of the linear check of each candidate


#: Per-step metrics whose worst (largest) value over the steps judges a candidate.
_STEP_KEYS = tuple(SPEC_KEYS.values())


def worst_step(outcomes, places: Sequence[str] | None = None) -> dict:
    """Worst case of runs over every step of every run.

    For each per-step metric of :data:`SPEC_KEYS` its largest value over the runs' worst steps
    (each run's top level, ``step_metrics``; None when a step never reached it), with ``worst_at`` naming
    where (``places[i]`` of the run, and the step's set-point change); over the runs the most QP
    failures, the largest peak torque, and whether any run left the torque limits or ends in a
    sustained oscillation. A run that stopped with an error makes the whole case that error.
    """
    if any(o.error for o in outcomes):
        return {"error": next(o.error for o in outcomes if o.error), "qp_failures": 1}
    worst: dict[str, Any] = {key: -math.inf for key in _STEP_KEYS}
    worst_at: dict[str, str] = {}
    for i, o in enumerate(outcomes):
        place = places[i] if places is not None else f"run {i}"
        m = o.metrics
        # A run's top level already holds its worst step per metric (step_metrics), with
        # ``worst_step`` pointing into ``steps``: only the worst over the runs is left to find.
        for key in _STEP_KEYS:
            if worst[key] is None or key not in m.get("worst_step", {}):
                continue
            value = m[key]
            if value is None or value > worst[key]:
                step = m["steps"][m["worst_step"][key]]
                worst[key] = value
                worst_at[key] = (f"{place}, step {step['step_from_deg']:+.0f} -> "
                                 f"{step['step_to_deg']:+.0f} deg")
    for key in _STEP_KEYS:
        if worst[key] == -math.inf:       # no step in any run (a scenario without a change)
            worst[key] = None
    for key in ("qp_failures", "peak_torque_nm"):
        vals = [o.metrics.get(key) for o in outcomes]
        worst[key] = None if any(v is None for v in vals) else max(vals)
    worst["torque_limit_exceeded"] = any(o.metrics.get("torque_limit_exceeded") for o in outcomes)
    worst["oscillating"] = any(o.metrics.get("oscillating") for o in outcomes)
    worst["worst_at"] = worst_at
    return worst


def _plants(links: Sequence[LinkParameters], period: float) -> list:
    from flexlink_control.robustness import link_plant
    return [link_plant(p, period) for p in links]


def linear_check(controller: str, candidate: Mapping[str, Any], model: LinkParameters,
                 links: Sequence[LinkParameters], period: float = 1e-3, *,
                 labels: Sequence[str] | None = None, plants: Sequence | None = None) -> list[str]:
    """The linear robustness check (flexlink_control.robustness) of a candidate built on
    ``model``, on every plant of ``links`` (named by ``labels``, default ``link i``; ``plants``:
    their linearisations, when already built): what fails, one entry per plant whose loop is
    unstable or has no disk margin. A controller with no linear form there (one from outside
    the package) is not checked: see :data:`NO_LINEAR_CHECK`."""
    from flexlink_control.robustness import LINEAR_FORMS, analyze_loop, controller_system
    from flexlink_model import FlexibleLinkModel
    if controller not in LINEAR_FORMS:
        return []
    K = controller_system(controller, FlexibleLinkModel(model), dict(candidate), period=period)
    out = []
    for i, p in enumerate(plants if plants is not None else _plants(links, period)):
        a = analyze_loop(p, K)
        if not a.margins_positive:
            name = labels[i] if labels is not None else f"link {i}"
            why = (f"stable but disk margin {a.disk_margin:.3g}" if a.stable else "unstable")
            out.append(f"linear check: {name} {why} (spectral radius "
                       f"{a.spectral_radius:.4f}, least-damped mode {a.least_damped_hz:.0f} Hz)")
    return out


def _short_linear(failures: list[str], plants: int, shown: int = 3) -> list[str]:
    """The linear check's failures, the first ``shown`` named and the rest counted."""
    if len(failures) <= shown:
        return failures
    return failures[:shown] + [f"linear check: {len(failures) - shown} more of {plants} plants "
                               f"fail"]


def _draw_label(nominal: LinkParameters, link: LinkParameters, names: Sequence[str]) -> str:
    return ", ".join(f"{n} {v:+.1%}" for n, v in relative_change(nominal, link, names).items())


#: What ``flexlink-tune`` says of a controller :func:`linear_check` cannot judge.
NO_LINEAR_CHECK = ("linear check: not available for {controller} (no linear form in "
                   "flexlink_control.robustness): candidates judged on the simulated runs only")


def pareto_front(points: Sequence[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats in both coordinates (lower is better)."""
    return [i for i, (a, b) in enumerate(points)
            if not any((c <= a and d <= b) and (c < a or d < b) for c, d in points)]


def _moves(scenario) -> list[Scenario]:
    """``scenario`` (a Scenario, a preset name or file, or a sequence of them; None: the
    :data:`DEFAULT_MOVES`) as a list of Scenarios."""
    if scenario is None:
        scenario = DEFAULT_MOVES
    if isinstance(scenario, (Scenario, str)):
        scenario = [scenario]
    moves = [s if isinstance(s, Scenario) else get_scenario(s) for s in scenario]
    if not moves:
        raise ValueError("tune: no moves (scenarios) given")
    names = [m.name for m in moves]
    if len(set(names)) != len(names):
        raise ValueError(f"tune: moves named twice: {names}; give each scenario once")
    return moves


def tune(controller: str, link: LinkParameters, spec: Mapping[str, float], scenario,
         candidates: Sequence[Mapping[str, Any]], *, uncertainty=None, samples: int = 0,
         seed: int = 0, scheduler=None, workers: int | None = None, duration_s=None,
         progress: bool = True, model: LinkParameters | None = None, corners: bool = False,
         linear_draws: int = 0) -> TuneResult:
    """Run every candidate on every move, on the nominal link and ``samples`` links drawn from
    ``uncertainty`` (and its corners with ``corners``), and judge it by its worst step.

    ``scenario`` is one move or a sequence of them (Scenarios, preset names or files; None:
    :data:`DEFAULT_MOVES`); ``duration_s`` overrides every move's duration. The drawn links are
    plants; the observer and controller are always built on ``model`` (default: ``link``), so
    the worst case is over plants that differ from the model. The linear check runs on the
    nominal link, on the corners of ``uncertainty`` (always, when it is given) and on the first
    ``max(samples, linear_draws)`` seeded draws, of which the first ``samples`` are simulated.
    """
    construction.controller_kind(controller)          # a clear error for an unknown name
    if not candidates:
        raise ValueError("tune: no candidates given")
    if (samples or corners or linear_draws) and not uncertainty:
        raise ValueError("tune: samples, corners and linear draws need an uncertainty set")
    for name, n in (("samples", samples), ("linear_draws", linear_draws)):
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"tune: {name} must be an integer >= 0, got {n!r}")
    moves = _moves(scenario)
    names = sorted(uncertainty) if uncertainty else []
    draws = (sample_parameters(link, uncertainty, max(samples, linear_draws), seed=seed)
             if max(samples, linear_draws) else [])
    corner_links = corner_parameters(link, uncertainty) if uncertainty else []
    named_draws = [(f"draw {j} ({_draw_label(link, p, names)})", p) for j, p in enumerate(draws)]
    named_corners = [(f"corner {j} ({_draw_label(link, p, names)})", p)
                     for j, p in enumerate(corner_links)]
    simulated = [("nominal", link)] + named_draws[:samples] + (named_corners if corners else [])
    link_names, links = [n for n, _ in simulated], [p for _, p in simulated]
    checked = [("nominal", link)] + named_corners + named_draws
    linear_names, linear_links = [n for n, _ in checked], [p for _, p in checked]
    model_link = model if model is not None else link
    specs = []
    for ci, cand in enumerate(candidates):
        for mi, move in enumerate(moves):
            for li, p in enumerate(links):
                specs.append(RunSpec(move, controller, link=p.to_dict(), settings=dict(cand),
                                     model_link=model_link.to_dict(), seed=seed + li,
                                     duration_s=duration_s,
                                     tag={"candidate": ci, "move": mi, "link": li}))
    sweep = run_sweep(specs, scheduler=scheduler, workers=workers, progress=progress, label="tune")
    plants = _plants(linear_links, 1e-3)
    worst, broken = [], []
    for ci in range(len(candidates)):
        outs = [o for o in sweep.outcomes if o.tag["candidate"] == ci]
        w = worst_step(outs, [f"{moves[o.tag['move']].name} on {link_names[o.tag['link']]}"
                              for o in outs])
        worst.append(w)
        linear = linear_check(controller, candidates[ci], model_link, linear_links,
                              labels=linear_names, plants=plants)
        broken.append(([w["error"]] if "error" in w else violations(w, spec))
                      + _short_linear(linear, len(linear_links)))
    inf = math.inf
    points = [(w.get("settling_time_s") if w.get("settling_time_s") is not None else inf,
               w.get("vibration_settling_time_s") if w.get("vibration_settling_time_s") is not None
               else inf) for w in worst]
    feasible = [i for i, b in enumerate(broken) if not b]
    chosen = min(feasible, key=lambda i: points[i]) if feasible else None
    return TuneResult(list(map(dict, candidates)), worst, broken, chosen, pareto_front(points),
                      sweep.runs_per_second, sweep.engine, [m.name for m in moves],
                      len(linear_links))


def tradeoff_figure(result: TuneResult, title: str, spec: Mapping[str, float] | None = None):
    """The trade-off figure: worst settling time against worst vibration settling time, one
    marker per candidate (filled green: meets the spec in its worst case; hollow red: breaks
    it), the Pareto front joined, the chosen one ringed, the spec's two bounds as target
    lines; every marker in the legend."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 5.5))
    pts = [(w.get("settling_time_s"), w.get("vibration_settling_time_s")) for w in result.worst]
    shown = [i for i, p in enumerate(pts) if None not in p]
    for ok, style, label in ((True, dict(color="tab:green"), "meets the spec (worst case)"),
                             (False, dict(color="tab:red", mfc="none"), "breaks the spec")):
        group = [i for i in shown if (not result.broken[i]) == ok]
        if group:
            ax.plot([pts[i][0] for i in group], [pts[i][1] for i in group], "o", ls="none",
                    label=f"candidate: {label} ({len(group)})", **style)
    front = sorted((pts[i] for i in result.front if None not in pts[i]), key=lambda p: p[0])
    if front:
        ax.plot([p[0] for p in front], [p[1] for p in front], "k--", lw=1, label="Pareto front")
    if result.chosen is not None and None not in pts[result.chosen]:
        ax.plot(*pts[result.chosen], "o", ms=14, mfc="none", mec="k", label="chosen")
    for key, line in (("settling_time_s_max", ax.axvline), ("vibration_settling_time_s_max",
                                                            ax.axhline)):
        if spec and key in spec:
            line(spec[key], color="firebrick", ls=":", label=f"spec: {SPEC_KEYS[key]} <= "
                                                              f"{spec[key]:g} s")
    ax.set_xlabel("worst settling time [s]")
    ax.set_ylabel("worst vibration settling time [s]")
    unsettled = len(pts) - len(shown)
    ax.set_title(title + (f"\n({unsettled} candidates never settled: not shown)" if unsettled
                          else ""), fontsize=10)
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return fig


def plot_tradeoff(result: TuneResult, path: str | Path, title: str,
                  spec: Mapping[str, float] | None = None) -> None:
    """:func:`tradeoff_figure` written to ``path`` (PNG)."""
    import matplotlib.pyplot as plt
    fig = tradeoff_figure(result, title, spec)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
