"""flexlink_control: estimation and control algorithms, ROS-free (their nodes are in flexlink_ros)."""
from .control_result import ControlResult
from .ekf import ExtendedKalmanFilter
from .kalman import KalmanObserver
from .kalman_settings import KalmanSettings
from .lq import LQIntegral, LQSettings
from .metrics import step_metrics
from .mpc import IncrementalMPC
from .mpc_settings import MPCSettings

__all__ = ["ControlResult", "ExtendedKalmanFilter", "KalmanObserver", "KalmanSettings", "LQIntegral",
           "LQSettings", "step_metrics", "IncrementalMPC", "MPCSettings"]
