"""flexlink: the flexible-link manipulator from Python (a thin facade over the packages).

What is here (``docs/python-api.md``):

- :func:`simulate` runs a scenario offline, the loop the nodes run (no ROS), and
  :func:`read_bag` reads a recorded run; both return :class:`RunData`;
- the link (:class:`LinkParameters`, :class:`FlexibleLinkModel`, :func:`link_parameters`), the
  scenarios (:data:`SCENARIOS`, :class:`Scenario`, :func:`get_scenario`), the controllers and
  estimators (:data:`CONTROLLERS`, :data:`ESTIMATORS`, :class:`IncrementalMPC`,
  :class:`LQIntegral`, :class:`KalmanObserver`, :class:`ExtendedKalmanFilter`);
- what a controller, an estimator and a driver must offer (:class:`Controller`,
  :class:`Estimator`, :class:`Driver`; :class:`ControllerBase` for the optional parts,
  ``docs/extending.md``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from flexlink_control.construction import CONTROLLERS, ESTIMATORS, ControllerKind
from flexlink_control.control_result import ControlResult
from flexlink_control.protocols import Controller, ControllerBase, Driver, Estimator
from flexlink_control.run_data import RunData
from flexlink_control.scenarios import PRESETS as SCENARIOS
from flexlink_control.scenarios import Scenario, get_scenario
from flexlink_control.settings_io import SettingsFile
from flexlink_model import FlexibleLinkModel, LinkParameters, link_parameters

__all__ = ["simulate", "read_bag", "RunData", "Scenario", "SCENARIOS", "get_scenario",
           "LinkParameters", "FlexibleLinkModel", "link_parameters", "CONTROLLERS", "ESTIMATORS",
           "Controller", "ControllerBase", "Estimator", "Driver", "ControlResult",
           "ControllerKind", "SettingsFile",
           "IncrementalMPC", "LQIntegral", "KalmanObserver", "ExtendedKalmanFilter"]

#: Loaded on first use (their modules compile kernels and load solvers).
_LAZY = {"IncrementalMPC": "flexlink_control.mpc", "LQIntegral": "flexlink_control.lq",
         "KalmanObserver": "flexlink_control.kalman", "ExtendedKalmanFilter": "flexlink_control.ekf"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'flexlink' has no attribute {name!r}")


def _model(link, what: str) -> FlexibleLinkModel | None:
    """A model from a link file, LinkParameters or a model (None stays None)."""
    if link is None or isinstance(link, FlexibleLinkModel):
        return link
    if isinstance(link, LinkParameters):
        return FlexibleLinkModel(link)
    if isinstance(link, (str, Path)):
        return FlexibleLinkModel(link_parameters(str(link)))
    raise TypeError(f"{what}: expected a link parameters file, LinkParameters or a "
                    f"FlexibleLinkModel, got {type(link).__name__}")


def simulate(scenario: str | Path | Scenario, controller: Any = "mpc", estimator: Any = "kalman",
             plant=None, model=None, settings=None, **options: Any) -> RunData:
    """Run ``scenario`` offline: the simulated rig, the estimator and the controller in one
    process, the same loop the nodes run (a lock-step run through topics gives the same numbers).

    Parameters
    ----------
    scenario : str, Path or Scenario
        A preset (``"test1"``, ``"test2"``, ``"lq-vs-mpc"``, :data:`SCENARIOS`), a scenario file
        or a :class:`Scenario`.
    controller : str or Controller
        A name of :data:`CONTROLLERS`, or an object meeting :class:`Controller` (built for the
        1 ms period, or the ``rig_config``'s).
    estimator : str or Estimator
        A name of :data:`ESTIMATORS`, or an object meeting :class:`Estimator`.
    plant : path, LinkParameters or FlexibleLinkModel, optional
        The simulated rig's link (default: the paper's Table I).
    model : path, LinkParameters or FlexibleLinkModel, optional
        The link the estimator and controller are built on (default: ``plant``; another one
        simulates model error).
    settings : preset name, path, mapping or settings object, optional
        The named controller's settings (default: the scenario's for it, else its preset).
    **options
        Passed on to :func:`flexlink_sim.experiment.run_closed_loop`: ``estimator_settings``,
        ``rig_config``, ``linearization_angle``, ``duration_s``, ``progress``.

    Returns
    -------
    RunData
    """
    from flexlink_sim.experiment import run_closed_loop

    if not isinstance(scenario, Scenario):
        scenario = get_scenario(str(scenario))
    if settings is not None and not isinstance(controller, str):
        raise ValueError("settings go with a controller name; a controller object carries its own")
    return run_closed_loop(scenario, controller, settings=settings, estimator=estimator,
                           model=_model(plant, "plant"), controller_model=_model(model, "model"),
                           **options)


def read_bag(path: str | Path, namespace: str | None = None, link=None) -> RunData:
    """A recorded run (a rosbag2 directory ``flexlink-bringup --record`` wrote) as
    :class:`RunData`, the type :func:`simulate` returns. ``link``: the rig's link (path or
    LinkParameters) for the torque limit and gauge gain of the metrics (default Table I)."""
    from flexlink_bringup.bag_series import read_run

    if isinstance(link, (str, Path)):
        link = link_parameters(str(link))
    return read_run(path, namespace, link)
