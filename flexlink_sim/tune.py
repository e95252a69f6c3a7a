"""Controller tuning on a given link against a spec, robust over an uncertainty set (ROS-free).

Each candidate (a settings mapping: MPC weights and horizon, or LQ weights) runs the scenario on
the nominal link and on links drawn from the uncertainty set, as one sweep
(:mod:`flexlink_sim.sweeps`: local pool or Dask). The links are plants: the observer and the
controller are always built on the model link, so the worst case is over model error. A
candidate's score is its worst case over the links; it meets the spec when the worst case does,
with the torque inside its limits, no QP failure, no run ending in a sustained oscillation, and
a stable loop with a positive disk margin on every link by the linear check
(:mod:`flexlink_control.robustness`) always required. The trade-off printed and plotted is worst settling time against worst
vibration settling time, with its Pareto front; the chosen candidate is the feasible one that
settles first.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence


from flexlink_control import construction
from flexlink_model import LinkParameters

from .sweeps import RunSpec, read_mapping, run_sweep, sample_parameters

__all__ = ["SPEC_KEYS", "load_spec", "violations", "mpc_candidates", "lq_candidates",
           "CANDIDATE_GRIDS", "candidates", "tune",
           "TuneResult", "pareto_front", "plot_tradeoff", "tradeoff_figure"]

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
    for key, bound in spec.items():
        value = metrics.get(SPEC_KEYS[key])
        if value is None or not (value <= bound):
            out.append(f"{SPEC_KEYS[key]} = {value} > {bound}")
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
    if controller not in CANDIDATE_GRIDS:
        raise ValueError(f"controller {controller!r} has no candidate grid; tunable: "
                         f"{sorted(CANDIDATE_GRIDS)}")
    return CANDIDATE_GRIDS[controller](base, angle_scales, vibration_scales, horizons)


@dataclass
class TuneResult:
    candidates: list[dict]
    worst: list[dict]            # worst-case metrics of each candidate over the links
    broken: list[list[str]]      # spec violations of each (empty: meets the spec)
    chosen: int | None
    front: list[int]
    runs_per_second: float
    engine: str


def _worst(outcomes) -> dict:
    if any(o.error for o in outcomes):
        return {"error": next(o.error for o in outcomes if o.error), "qp_failures": 1}
    worst: dict[str, Any] = {}
    for key in set(SPEC_KEYS.values()) | {"qp_failures", "peak_torque_nm"}:
        vals = [o.metrics.get(key) for o in outcomes]
        worst[key] = None if any(v is None for v in vals) else max(vals)
    worst["torque_limit_exceeded"] = any(o.metrics.get("torque_limit_exceeded") for o in outcomes)
    worst["oscillating"] = any(o.metrics.get("oscillating") for o in outcomes)
    return worst


def linear_check(controller: str, candidate: Mapping[str, Any], model: LinkParameters,
                 links: Sequence[LinkParameters], period: float = 1e-3) -> list[str]:
    """The linear robustness check (flexlink_control.robustness) of a candidate built on
    ``model``, on every plant of ``links``: what fails (an unstable loop, or no disk margin)."""
    from flexlink_control.robustness import analyze_loop, controller_system, link_plant
    from flexlink_model import FlexibleLinkModel
    K = controller_system(controller, FlexibleLinkModel(model), dict(candidate), period=period)
    out = []
    for i, p in enumerate(links):
        a = analyze_loop(link_plant(p, period), K)
        if not a.margins_positive:
            out.append(f"linear check: link {i} unstable (spectral radius "
                       f"{a.spectral_radius:.4f}, least-damped mode {a.least_damped_hz:.0f} Hz)")
    return out


def pareto_front(points: Sequence[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats in both coordinates (lower is better)."""
    return [i for i, (a, b) in enumerate(points)
            if not any((c <= a and d <= b) and (c < a or d < b) for c, d in points)]


def tune(controller: str, link: LinkParameters, spec: Mapping[str, float], scenario,
         candidates: Sequence[Mapping[str, Any]], *, uncertainty=None, samples: int = 0,
         seed: int = 0, scheduler=None, workers: int | None = None, duration_s=None,
         progress: bool = True, model: LinkParameters | None = None) -> TuneResult:
    """Run every candidate on the nominal link and ``samples`` links drawn from ``uncertainty``.

    The drawn links are plants; the observer and controller are always built on ``model``
    (default: ``link``), so the worst case is over plants that differ from the model.
    """
    construction.controller_kind(controller)          # a clear error for an unknown name
    if not candidates:
        raise ValueError("tune: no candidates given")
    if samples and not uncertainty:
        raise ValueError("tune: samples > 0 needs an uncertainty set")
    links = [link] + (sample_parameters(link, uncertainty, samples, seed=seed) if samples else [])
    specs = []
    for ci, cand in enumerate(candidates):
        for li, p in enumerate(links):
            specs.append(RunSpec(scenario, controller, link=p.to_dict(), settings=dict(cand),
                                 model_link=(model if model is not None else link).to_dict(),
                                 seed=seed + li, duration_s=duration_s,
                                 tag={"candidate": ci, "link": li}))
    sweep = run_sweep(specs, scheduler=scheduler, workers=workers, progress=progress, label="tune")
    worst, broken = [], []
    for ci in range(len(candidates)):
        w = _worst([o for o in sweep.outcomes if o.tag["candidate"] == ci])
        worst.append(w)
        broken.append(([w["error"]] if "error" in w else violations(w, spec))
                      + linear_check(controller, candidates[ci],
                                     model if model is not None else link, links))
    inf = math.inf
    points = [(w.get("settling_time_s") if w.get("settling_time_s") is not None else inf,
               w.get("vibration_settling_time_s") if w.get("vibration_settling_time_s") is not None
               else inf) for w in worst]
    feasible = [i for i, b in enumerate(broken) if not b]
    chosen = min(feasible, key=lambda i: points[i]) if feasible else None
    return TuneResult(list(map(dict, candidates)), worst, broken, chosen, pareto_front(points),
                      sweep.runs_per_second, sweep.engine)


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
