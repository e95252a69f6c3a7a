"""Sensor and actuator models of the rig (paper section III), shared with the hardware bridge.

- Encoder: 4000 cycles per revolution read in x4 quadrature = 16 000 counts/rev
  (0.0225 deg per count); the angle is the count times the resolution (truncation, as a counter
  does).
- Velocity: not measured; the filtered difference of the encoder angle that the hardware bridge
  publishes too (:class:`flexlink_plant.velocity_filter.VelocityFilter`, re-exported here).
- Strain gauge: the amplifier gives gain * strain volts plus white noise and, every 1.2 s, a
  decaying burst from the motor's power electronics (paper section VII: "a periodic disturbance
  which occurs every 1.2 seconds"). The bias is removed at start-up with the link at rest, so the
  published strain is relative to the start-up configuration.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flexlink_plant.velocity_filter import VelocityFilter

__all__ = ["COUNTS_PER_REV", "EncoderModel", "VelocityFilter", "StrainNoise", "StrainGaugeModel"]

#: 4000 cpr quadrature encoder decoded x4.
COUNTS_PER_REV = 16000


class EncoderModel:
    """Angle [rad] to counts and back, with the truncation of a real counter."""

    def __init__(self, counts_per_rev: int = COUNTS_PER_REV):
        if int(counts_per_rev) != counts_per_rev or counts_per_rev < 1:
            raise ValueError(f"counts_per_rev must be a positive integer, got {counts_per_rev!r}")
        self.counts_per_rev = int(counts_per_rev)
        self.resolution = 2.0 * math.pi / self.counts_per_rev

    def counts(self, angle: float) -> int:
        return math.floor(angle / self.resolution)

    def angle(self, counts: int) -> float:
        return counts * self.resolution


#: White-noise values a strain gauge model draws at once (see StrainGaugeModel).
NOISE_BLOCK = 1024


@dataclass(frozen=True)
class StrainNoise:
    """Strain-channel disturbances, all in amplifier volts.

    The paper gives no amplitudes. It calls the signal "very noisy" and still reads vibration
    against a +-70 mV "minimum detectable amplitude" band, so the band sits above the noise
    floor: white noise of 12 mV rms (a 5.8-sigma margin) and a burst of 30 mV keep the
    disturbances inside it, together below 70 mV but for rare noise peaks.
    """

    white_std_v: float = 0.012
    burst_amplitude_v: float = 0.03
    burst_period_s: float = 1.2
    burst_frequency_hz: float = 50.0
    burst_decay_s: float = 0.05


class StrainGaugeModel:
    """Amplifier voltage for a true strain, with noise and the periodic burst (seeded)."""

    def __init__(self, gain_v_per_strain: float, noise: StrainNoise | None, rng: np.random.Generator):
        self.gain = float(gain_v_per_strain)
        self.noise = noise
        self.rng = rng
        # White noise drawn NOISE_BLOCK values at a time: the same sequence as one draw per
        # sample (a Generator fills an array with the draws one call each would give), without
        # a Generator call per sample (volts runs every sample). ``rng`` is this model's alone.
        self._white: list[float] = []
        if noise is not None:
            self._burst_omega = 2.0 * math.pi * noise.burst_frequency_hz   # as in volts' product

    def volts(self, strain: float, t: float) -> float:
        v = self.gain * strain
        if self.noise is None:
            return v
        n = self.noise
        white = self._white
        if not white:
            white.extend(reversed(self.rng.standard_normal(NOISE_BLOCK).tolist()))
        v += n.white_std_v * white.pop()
        phase = t % n.burst_period_s
        v += (n.burst_amplitude_v * math.exp(-phase / n.burst_decay_s)
              * math.sin(self._burst_omega * phase))
        return v
