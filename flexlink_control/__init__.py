"""flexlink_control: estimation and control algorithms, ROS-free (their nodes are in flexlink_ros).

The names below are loaded on first use (PEP 562 ``__getattr__``), not when the package is
imported: a process that needs one light module (``flexlink-bringup`` and ``scenario_node`` need
``construction`` and ``scenarios``) would otherwise import ``kalman``, ``lq`` and ``mpc`` and with
them scipy.linalg and numba, 0.6-0.7 CPU s per process start (docs/performance.md, "Start-up").
"""
from flexlink_common.lazy_exports import lazy_exports

#: public name -> the submodule that defines it
_EXPORTS = {
    "ControlResult": "control_result", "ExtendedKalmanFilter": "ekf", "KalmanObserver": "kalman",
    "KalmanSettings": "kalman_settings", "LQIntegral": "lq", "LQSettings": "lq",
    "step_metrics": "metrics", "IncrementalMPC": "mpc", "MPCSettings": "mpc_settings",
}

__all__ = ["ControlResult", "ExtendedKalmanFilter", "KalmanObserver", "KalmanSettings", "LQIntegral",
           "LQSettings", "step_metrics", "IncrementalMPC", "MPCSettings"]


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
