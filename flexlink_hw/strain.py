"""Strain gauge amplifier volts to strain: bias removal at start-up and a calibration gain.

The amplifier (HBM KWS 3073 on the paper's rig) outputs ``V = gain * strain + bias + noise``. The
bias drifts with temperature and bridge balance, so it is measured at every start-up while the
link hangs at rest, as the mean of the amplifier output over a window during which the encoder
did not move by more than a tolerance. The gain (V per unit strain) comes from a calibration
(shunt resistor or known load) and is a parameter.

With the link at rest under gravity the beam is already deflected, so the strain at rest is not
zero; like on the rig, the published strain is the change from the rest value ("bias removed", as
docs/design.md defines the ``strain`` topic).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["StrainBiasEstimator", "strain_from_volts"]


def strain_from_volts(volts: float, bias_volts: float, gain_volts_per_strain: float) -> float:
    """``(volts - bias) / gain``: dimensionless strain with the start-up bias removed."""
    return (float(volts) - bias_volts) / gain_volts_per_strain


class StrainBiasEstimator:
    """Mean amplifier output over ``n_samples`` consecutive samples with the link at rest.

    Parameters
    ----------
    n_samples : int
        Window length (e.g. 0.5 s worth of samples); >= 1.
    rest_tolerance_counts : int
        The window restarts whenever the encoder count leaves ``first +- tolerance``.

    Examples
    --------
    >>> est = StrainBiasEstimator(n_samples=3, rest_tolerance_counts=2)
    >>> [est.add(v, c) for v, c in ((0.1, 0), (0.2, 1), (0.3, 0))][-1]
    True
    >>> round(est.bias_volts, 6)
    0.2
    """

    def __init__(self, n_samples: int, rest_tolerance_counts: int = 4):
        if int(n_samples) < 1:
            raise ValueError(f"n_samples must be >= 1, got {n_samples!r}")
        if int(rest_tolerance_counts) < 0:
            raise ValueError(f"rest_tolerance_counts must be >= 0, got {rest_tolerance_counts!r}")
        self.n_samples = int(n_samples)
        self.rest_tolerance_counts = int(rest_tolerance_counts)
        self.restarts = 0
        self._volts: list[float] = []
        self._first_count: int | None = None
        self.bias_volts = math.nan

    @property
    def done(self) -> bool:
        return math.isfinite(self.bias_volts)

    def add(self, volts: float, unwrapped_count: int) -> bool:
        """Add one sample; returns True once the bias is known."""
        if self.done:
            return True
        if self._first_count is None or abs(int(unwrapped_count) - self._first_count) > self.rest_tolerance_counts:
            if self._first_count is not None:
                self.restarts += 1   # the link moved: it is not at rest, start over
            self._first_count = int(unwrapped_count)
            self._volts = []
        if math.isfinite(volts):
            self._volts.append(float(volts))
        if len(self._volts) >= self.n_samples:
            self.bias_volts = float(np.mean(self._volts))
        return self.done
