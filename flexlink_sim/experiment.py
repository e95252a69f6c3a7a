"""Closed-loop experiments in one process: simulated rig + observer + controller (no ROS).

The loop is the one the ROS nodes run, in the same order: the rig publishes a sample (encoder
angle, torque actually applied, strain), the observer takes angle and torque, the controller takes
the estimate and the set-point, and its torque goes to the rig for the next period.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from flexlink_control import construction
from flexlink_control.control_result import ControlResult
from flexlink_control.kalman_settings import KalmanSettings
from flexlink_control.lq import LQSettings
from flexlink_control.metrics import DETECTION_BAND_VOLTS, HUB_RANGE_DEG, step_metrics
from flexlink_control.mpc_settings import MPCSettings
from flexlink_control.scenarios import Scenario
from flexlink_model import FlexibleLinkModel, LinkParameters

from .rig import RigConfig, SimulatedRig

__all__ = ["ClosedLoopRun", "run_closed_loop", "run_scenario", "tune_lq_rise_time",
           "load_mpc_settings", "load_lq_settings"]


@dataclass
class ClosedLoopRun:
    """Recorded signals of one closed-loop run (one row per control period) and its metrics."""

    controller: str
    t: np.ndarray
    q: np.ndarray               # true hub angle [rad]
    position: np.ndarray        # encoder angle [rad]
    q_ref: np.ndarray
    torque: np.ndarray          # torque command (already inside the limits) [N m]
    strain_true: np.ndarray      # relative to the start-up rest configuration, like the others
    strain_measured: np.ndarray  # bias removed at the start, as the bridge does
    strain_estimate: np.ndarray  # relative to the strain of the start-up equilibrium
    solve_time_s: np.ndarray
    statuses: list[str]
    wall_time_s: float
    metrics: dict[str, Any] = field(default_factory=dict)
    states: np.ndarray | None = None   # (N, n_state) true states, one row per period (animation)


def load_mpc_settings(preset: str | MPCSettings | None) -> MPCSettings:
    """MPC settings from a preset name, a YAML path or an object (None: the default preset)."""
    return construction.load_controller_settings("mpc", preset)


def load_lq_settings(preset: str | LQSettings | None) -> LQSettings:
    """LQ settings from a preset name, a YAML path or an object (None: the default preset)."""
    return construction.load_controller_settings("lq", preset)


def _progress(total: int, enabled: bool, label: str):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=label, unit="step", mininterval=0.5, leave=False)


def run_closed_loop(scenario: Scenario, controller: str = "mpc", *, model: FlexibleLinkModel | None = None,
                    mpc_settings: str | MPCSettings | None = None, lq_settings: str | LQSettings | None = None,
                    kalman_settings: KalmanSettings | None = None, estimator: str = "kalman",
                    controller_model: FlexibleLinkModel | None = None,
                    rig_config: RigConfig | None = None, linearization_angle: float = 0.0,
                    duration_s: float | None = None, progress: bool = False) -> ClosedLoopRun:
    """Run ``scenario`` with one controller on the simulated rig and compute its metrics.

    Parameters
    ----------
    scenario : Scenario
    controller : str
        A key of :data:`flexlink_control.construction.CONTROLLERS`.
    model : FlexibleLinkModel, optional
        The plant (the simulated rig). Default: Table I parameters.
    mpc_settings, lq_settings : preset name, path or settings object, optional
        Default: the scenario's MPC preset and ``config/lq.yaml``.
    kalman_settings : KalmanSettings, optional
        Default: ``config/kalman.yaml``.
    estimator : str
        A key of :data:`flexlink_control.construction.ESTIMATORS`.
    controller_model : FlexibleLinkModel, optional
        The model the observer and controller are built on. Default: ``model`` (no mismatch);
        a different one simulates model error (e.g. a wrong hub inertia or stiffness).
    rig_config : RigConfig, optional
    linearization_angle : float
        Angle [rad] of the equilibrium the controller's and observer's linear model is built at.
    duration_s : float, optional
        Override of the scenario's duration.
    progress : bool
        Show a tqdm progress bar.
    """
    construction.controller_kind(controller)          # a clear error for an unknown name
    construction.estimator_kind(estimator)
    model = model if model is not None else FlexibleLinkModel(LinkParameters())
    rig = SimulatedRig(model, rig_config if rig_config is not None else RigConfig())
    dt = rig.config.dt
    plant_model = model
    model = controller_model if controller_model is not None else plant_model
    dlin = model.linearize(linearization_angle).discretize(dt)
    observer = construction.build_estimator(estimator, model, kalman_settings, dt, dlin=dlin)
    if controller == "mpc":
        settings: Any = mpc_settings or scenario.mpc_preset
    else:
        settings = lq_settings
    ctrl: Any = construction.build_controller(controller, model, settings, dt, dlin=dlin)
    limit = ctrl.settings.torque_max

    duration = scenario.duration_s if duration_s is None else float(duration_s)
    n_steps = int(round(duration / dt))
    q0 = scenario.initial_angle
    sample = rig.reset(q0)
    # Start the observer and controller from what the sensors say, as the nodes must: the rest
    # equilibrium at the measured (encoder-quantised) angle.
    eq0 = model.equilibrium(sample.position)
    observer.reset(eq0.x)
    ctrl.reset(sample.effort)          # the torque actually applied, as the nodes do
    # Strain is reported relative to the start-up rest configuration (the gauge's bias is removed
    # there), so the estimate is referred to the same zero: the strain of that equilibrium.
    strain_zero = model.strain(eq0.x)
    true_strain_zero = sample.true_strain

    rec = np.empty((n_steps, 9))
    states = np.empty((n_steps, model.n_state))
    statuses: list[str] = []
    q_index = plant_model.q_index
    bar = _progress(n_steps, progress, f"{scenario.name}/{controller}")
    wall0 = time.perf_counter()
    times = [s[0] for s in scenario.steps]
    values = [s[1] for s in scenario.steps]
    step_i = 0
    for k in range(n_steps):
        t_k = sample.t
        while step_i + 1 < len(times) and t_k + 1e-9 >= times[step_i + 1]:
            step_i += 1
        q_ref = values[step_i]
        x_hat = observer.update(sample.position, sample.effort)
        result: ControlResult = ctrl.step(x_hat, q_ref)
        rec[k] = (t_k, sample.true_state[q_index], sample.position, q_ref, result.torque,
                  sample.true_strain - true_strain_zero, sample.strain,
                  observer.strain_estimate() - strain_zero, result.solve_time_s)
        statuses.append(result.status)
        states[k] = sample.true_state
        sample = rig.step(result.torque)
        if bar is not None and k % 500 == 0:
            bar.update(min(500, n_steps - k))
    wall = time.perf_counter() - wall0
    if bar is not None:
        bar.close()
    res = ClosedLoopRun(controller, rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3], rec[:, 4], rec[:, 5],
                    rec[:, 6], rec[:, 7], rec[:, 8], statuses, wall, states=states)
    band = DETECTION_BAND_VOLTS / plant_model.params.strain_gauge_gain
    # Measured angle and strain, as the paper's figures show them; the truth beside them.
    res.metrics = step_metrics(
        res.t, res.position, res.q_ref, res.torque, res.strain_measured,
        strain_estimate=res.strain_estimate, q_true=res.q, strain_true=res.strain_true,
        solve_times_s=res.solve_time_s, qp_failures=sum(s != "solved" for s in statuses),
        torque_limit=min(limit, plant_model.params.torque_limit), strain_band=band,
        hub_range_deg=HUB_RANGE_DEG)
    res.metrics["wall_time_s"] = wall
    if controller == "mpc":   # KKT certificate failures of applied QP solutions (docs/control.md)
        res.metrics["qp_uncertified"] = ctrl.uncertified_solutions
    return res


def run_scenario(scenario: Scenario, controllers: Sequence[str] | None = None, **kwargs: Any) -> dict[str, ClosedLoopRun]:
    """Run every controller of the scenario (or ``controllers``); keyword arguments go to
    `run_closed_loop`."""
    return {c: run_closed_loop(scenario, c, **kwargs) for c in (controllers or scenario.controllers)}


def tune_lq_rise_time(target_rise_s: float, scenario: Scenario, base: LQSettings | None = None, *,
                      model: FlexibleLinkModel | None = None, iterations: int = 10,
                      **kwargs: Any) -> tuple[LQSettings, float]:
    """Scale the LQ weights so the rise time matches ``target_rise_s``.

    What is tuned: one common factor on Q_y = diag(q_weights) and Q_w, with R fixed. The ratios
    u_mid : q : integral of ``base`` stay as they are, so the paper's variant (a weight on the
    elastic displacement, ``config/lq.yaml``) and the angle-only one (u_mid weight 0,
    ``config/lq_angle_only.yaml``) are each tuned within their own family; a zero stays zero.
    Bisection on log(scale), a higher weight giving a faster rise. Each trial is a full
    closed-loop run on the rig (keyword arguments go to `run_closed_loop`).

    Returns
    -------
    settings : LQSettings
    rise_time_s : float
        Rise time the returned settings give.
    """
    base = base if base is not None else load_lq_settings(None)
    model = model if model is not None else FlexibleLinkModel(LinkParameters())
    lo, hi = math.log(1e-3), math.log(1e3)
    best = (base, math.inf, math.inf)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        scale = math.exp(mid)
        trial = LQSettings(**{**base.to_dict(), "q_weights": (base.q_weights[0] * scale, base.q_weights[1] * scale),
                              "integral_weight": base.integral_weight * scale})
        res = run_closed_loop(scenario, "lq", model=model, lq_settings=trial, **kwargs)
        rise = res.metrics["rise_time_s"]
        rise = math.inf if rise is None else rise
        if abs(rise - target_rise_s) < best[2]:
            best = (trial, rise, abs(rise - target_rise_s))
        if rise > target_rise_s:
            lo = mid  # too slow: heavier weights
        else:
            hi = mid
    return best[0], best[1]
