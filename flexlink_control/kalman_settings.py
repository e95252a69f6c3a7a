"""Noise model of the state observers (`KalmanObserver`, `ExtendedKalmanFilter`)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .settings_io import require, settings_from_mapping, settings_from_yaml, settings_to_dict

__all__ = ["KalmanSettings", "ENCODER_QUANTISATION_STD"]

# One count of a 4000 cpr encoder with x4 decoding is 2 pi / 16000 rad; uniform quantisation
# error has standard deviation count / sqrt(12).
ENCODER_QUANTISATION_STD = 2.0 * math.pi / 16000.0 / math.sqrt(12.0)


@dataclass(frozen=True)
class KalmanSettings:
    """Covariances of the observer's noise model (eq. 17), in physical units.

    Parameters
    ----------
    position_noise_std : float
        Hub-angle measurement noise v [rad]; default the encoder quantisation (4000 cpr, x4).
    torque_noise_std : float
        Process noise entering with the torque (unmodelled torque, friction) [N m per sample].
    state_noise_std : float
        Small white noise on every state so the Riccati problem is well posed for all modes
        [state units per sample].
    disturbance : bool
        Add an input-disturbance state d (a torque offset, random walk) so that a constant model
        error (gravity torque, friction) does not bias the estimate: offset-free estimation.
    disturbance_noise_std : float
        Random-walk step of d [N m per sample]; sets how fast the offset is tracked.
    measurement_noise_pole : float
        Pole a of the measurement-noise model x_m(k+1) = a x_m(k) + w_m, y_m = q + x_m + v
        (the x_m of eq. 17). 0 means white measurement noise: no x_m state.
    measurement_noise_colour_std : float
        Standard deviation of w_m [rad] (used only when measurement_noise_pole > 0).
    """

    position_noise_std: float = ENCODER_QUANTISATION_STD
    torque_noise_std: float = 0.05
    state_noise_std: float = 1.0e-7
    disturbance: bool = True
    disturbance_noise_std: float = 2.0e-3
    measurement_noise_pole: float = 0.0
    measurement_noise_colour_std: float = 0.0

    def __post_init__(self) -> None:
        require("position_noise_std", self.position_noise_std, low=0.0, low_open=True, high=1.0)
        require("torque_noise_std", self.torque_noise_std, low=0.0, high=1e3)
        require("state_noise_std", self.state_noise_std, low=0.0, high=1.0)
        if not isinstance(self.disturbance, bool):
            raise ValueError(f"disturbance: expected true or false, got {self.disturbance!r}")
        require("disturbance_noise_std", self.disturbance_noise_std, low=0.0, high=1e3)
        if self.disturbance and self.disturbance_noise_std <= 0:
            raise ValueError("disturbance_noise_std: must be > 0 when disturbance is true")
        require("measurement_noise_pole", self.measurement_noise_pole, low=0.0, high=1.0)
        if self.measurement_noise_pole >= 1.0:
            raise ValueError("measurement_noise_pole: must be in [0, 1) (a stable noise model), "
                             f"got {self.measurement_noise_pole}")
        require("measurement_noise_colour_std", self.measurement_noise_colour_std, low=0.0, high=1.0)
        if self.torque_noise_std == 0 and self.state_noise_std == 0:
            raise ValueError("torque_noise_std/state_noise_std: at least one must be > 0")

    @property
    def n_disturbance(self) -> int:
        return 1 if self.disturbance else 0

    @property
    def n_noise_states(self) -> int:
        return 1 if self.measurement_noise_pole > 0 else 0

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "KalmanSettings":
        return settings_from_mapping(cls, data, "Kalman settings")

    @classmethod
    def from_yaml(cls, path: str | Path) -> "KalmanSettings":
        return settings_from_yaml(cls, path, "Kalman settings")

    def to_dict(self) -> dict[str, Any]:
        return settings_to_dict(self)
