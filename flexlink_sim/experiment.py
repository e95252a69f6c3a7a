"""Closed-loop experiments in one process: the loop the ROS nodes run, without ROS.

:func:`run_closed_loop` runs the very pieces the nodes run, in the order the messages take
between them in lock-step: the simulated rig as a plant driver
(:class:`~flexlink_sim.sim_driver.SimDriver`) under the plant loop
(:class:`~flexlink_plant.plant_loop.PlantLoop`, with its safety path), the estimator's rules
(:class:`~flexlink_control.estimator_policy.EstimatorPolicy`) and the controller's
(:class:`~flexlink_control.controller_policy.ControllerPolicy`). Where the nodes pass messages,
this module passes the same values in memory: sample k goes to the estimator, its estimate to
the controller, whose command the plant loop validates, applies and answers with sample k+1. A
lock-step run through topics therefore gives the same numbers (``test/test_closed_loop.py``).
"""
from __future__ import annotations

import math
import time
from typing import Any, Sequence

import numpy as np

from flexlink_common.stamps import stamp_ns_seconds
from flexlink_control import construction
from flexlink_control.controller_policy import STALE_AFTER_PERIODS, Answer, ControllerPolicy
from flexlink_control.estimator_policy import EstimatorPolicy
from flexlink_control.lq import LQSettings
from flexlink_control.metrics import DETECTION_BAND_VOLTS
from flexlink_control.run_data import RunData, link_vibration_dwell_s
from flexlink_control.scenarios import Scenario
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_plant.plant_loop import PlantLoop
from flexlink_plant.plant_safety import PlantSafety

from .rig import RigConfig, SimulatedRig
from .sim_driver import SimDriver, sim_safety_limits

__all__ = ["run_closed_loop", "run_scenario", "tune_lq_rise_time", "load_lq_settings"]


def load_lq_settings(preset: str | LQSettings | None) -> LQSettings:
    """LQ settings from a preset name, a YAML path or an object (None: the default preset)."""
    return construction.load_controller_settings("lq", preset)


def _progress(total: int, enabled: bool, label: str):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=label, unit="step", mininterval=0.5, leave=False)


class OfflineLoopError(RuntimeError):
    """The offline loop could not answer a sample (e.g. the period check failed)."""


def run_closed_loop(scenario: Scenario, controller: Any = "mpc", *, settings: Any = None,
                    estimator: Any = "kalman", estimator_settings: Any = None,
                    model: FlexibleLinkModel | None = None,
                    controller_model: FlexibleLinkModel | None = None,
                    rig_config: RigConfig | None = None, linearization_angle: float = 0.0,
                    duration_s: float | None = None, progress: bool = False) -> RunData:
    """Run ``scenario`` with one controller on the simulated rig (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    controller : str or Controller
        A key of :data:`flexlink_control.construction.CONTROLLERS`, or a controller object
        (:class:`flexlink_control.protocols.Controller`) built for the rig's period.
    settings : preset name, path, mapping or settings object, optional
        The controller's settings (with a name). Default: the scenario's settings for that
        controller (:meth:`Scenario.settings_for`), else the controller's default preset.
    estimator : str or Estimator
        A key of :data:`flexlink_control.construction.ESTIMATORS`, or an observer object.
    estimator_settings : optional
        The estimator's settings (with a name); default its preset (``config/kalman.yaml``).
    model : FlexibleLinkModel, optional
        The plant (the simulated rig). Default: Table I parameters.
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

    Returns
    -------
    RunData
        One row per sample, with the simulation's truth and each step's solve time.
    """
    plant_model = model if model is not None else FlexibleLinkModel(LinkParameters())
    rig = SimulatedRig(plant_model, rig_config if rig_config is not None else RigConfig())
    dt = rig.config.dt
    model = controller_model if controller_model is not None else plant_model
    dlin = None
    if isinstance(controller, str) or isinstance(estimator, str):
        dlin = model.linearize(linearization_angle).discretize(dt)
    if isinstance(estimator, str):
        observer = construction.build_estimator(estimator, model, estimator_settings, dt, dlin=dlin)
    else:
        observer = estimator
    if isinstance(controller, str):
        name = controller
        construction.controller_kind(name)          # a clear error for an unknown name
        ctrl = construction.build_controller(
            name, model, settings if settings is not None else scenario.settings_for(name), dt,
            dlin=dlin)
    else:
        name, ctrl = type(controller).__name__, controller

    duration = scenario.duration_s if duration_s is None else float(duration_s)
    n_steps = int(round(duration / dt))
    driver = SimDriver(rig, scenario.initial_angle, lockstep=True)
    driver.open()
    # The plant removes its strain bias at rest at the initial angle: the estimate's zero is the
    # rest configuration there (what flexlink-bringup gives the estimator node).
    estimation = EstimatorPolicy(model, observer, dt, window=1,
                                 strain_zero_angle=scenario.initial_angle)
    control = ControllerPolicy(ctrl, dt, STALE_AFTER_PERIODS * dt, window=1)
    # What the scenario player publishes on reference_trajectory: the whole schedule from t = 0.
    control.reference.set_schedule(0.0, [t for t, _ in scenario.steps],
                                   [q for _, q in scenario.steps])

    # Rows collected in lists, made arrays once at the end: writing a tuple into a numpy row
    # every sample costs more than the rest of the recording.
    rows: list[tuple] = []
    true_states: list[np.ndarray] = []   # the rig's fresh array per period, never mutated
    add_row, add_state = rows.append, true_states.append
    q_index = plant_model.q_index
    published = []

    def publish(sample) -> None:
        # sim_node's max_duration: the sample at the end is not published, the run ends.
        if driver.reached(duration):
            loop.finish(exit_code=0)
        else:
            published.append(sample)

    failures: list[BaseException] = []
    loop = PlantLoop(driver, PlantSafety(sim_safety_limits(rig, lockstep=True)), dt,
                     convert=driver.measure, publish=publish, ready=lambda: True, lockstep=True,
                     on_failure=failures.append)
    bar = _progress(n_steps, progress, f"{scenario.name}/{name}")
    # Bound once: the loop below runs once per sample.
    take, answer, take_command, pop = (estimation.take, control.answer, loop.take_command,
                                       published.pop)
    command = Answer.COMMAND
    wall0 = time.perf_counter()
    loop.poll_lockstep()                   # the loop is connected: sample 0
    k = 0
    while published:
        sample = pop()
        truth = driver.sample
        stamp = stamp_ns_seconds(sample.stamp_ns)
        effort = sample.effort
        estimate = take(stamp, sample.position, sample.velocity, effort)
        decision = answer(stamp, estimate.values, effort) if estimate else None
        if decision is None or decision.answer is not command:
            raise OfflineLoopError(
                f"sample {k} (t = {stamp:.6f} s) got no command: "
                f"{estimation.fault or control.fault or (decision and decision.answer.value)}")
        result = decision.result
        # t as a bag reader computes it from the stamp, the set-point looked up as the nodes do
        true_state = truth.true_state
        add_row((sample.stamp_ns * 1e-9, true_state[q_index], sample.position, control.applied_q_ref,
                 decision.torque, truth.true_strain, sample.strain, estimate.strain,
                 result.solve_time_s, effort))
        add_state(true_state)
        k += 1
        if bar is not None and k % 500 == 0:
            bar.update(500)
        take_command(decision.torque, None)
    wall = time.perf_counter() - wall0
    if bar is not None:
        bar.close()
    if failures:    # the loop made the plant safe and stopped: the run ends with its cause
        raise failures[0]
    rec = np.array(rows, dtype=float).reshape(k, 10)
    states = np.array(true_states, dtype=float).reshape(k, plant_model.n_state)
    extra = {"wall_time_s": wall, **ctrl.run_metrics()}
    return RunData(rec[:, 0], rec[:, 2], rec[:, 3], rec[:, 4], rec[:, 9], rec[:, 6], rec[:, 7],
                   torque_limit=plant_model.params.torque_limit,
                   strain_band=DETECTION_BAND_VOLTS / plant_model.params.strain_gauge_gain,
                   vibration_dwell_s=link_vibration_dwell_s(plant_model),
                   controller=name, source="offline", q_true=rec[:, 1],
                   strain_true=rec[:, 5] - rec[0, 5], states=states, solve_time_s=rec[:, 8],
                   status_counts=dict(control.status_counts), wall_time_s=wall,
                   extra_metrics=extra)


def run_scenario(scenario: Scenario, controllers: Sequence[str] | None = None, **kwargs: Any) -> dict[str, RunData]:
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
        res = run_closed_loop(scenario, "lq", model=model, settings=trial, **kwargs)
        rise = res.metrics["rise_time_s"]
        rise = math.inf if rise is None else rise
        if abs(rise - target_rise_s) < best[2]:
            best = (trial, rise, abs(rise - target_rise_s))
        if rise > target_rise_s:
            lo = mid  # too slow: heavier weights
        else:
            hi = mid
    return best[0], best[1]
