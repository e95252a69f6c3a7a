"""Quadrature encoder counts to hub angle and velocity.

The rig's hub encoder has 4000 lines per revolution; with x4 (quadrature) decoding the counter
advances 16000 counts per revolution, i.e. 0.0225 deg per count. Counters on the DAQ board (NI
PCI-6602: 32 bit) and on microcontrollers (often 16 bit) wrap around; :class:`EncoderDecoder`
unwraps them by assuming the hub moves less than half a counter range between two samples (a
32-bit counter would need 2^31 counts = 134 000 revolutions in one period; a 16-bit one 2 rev).

Velocity is a filtered difference: the backward difference of the unwrapped angle, smoothed by a
first-order low-pass filter ``v[k] = a v[k-1] + (1 - a) (q[k] - q[k-1]) / dt`` with the exactly
discretised pole ``a = exp(-2 pi f_c T)``. A raw difference at 1 kHz is quantised in steps of
``0.0225 deg / 1 ms = 0.39 rad/s``, larger than most of the motion; the low-pass (default corner
50 Hz) trades that noise for a small lag. This is the one filter both plants use
(:class:`flexlink_plant.velocity_filter.VelocityFilter`), so ``joint_states`` means the same thing from the
simulator and from the rig; in addition ``dt`` follows the device's time stamps, so a lost packet
(dt = 2 T) does not double the apparent velocity.

The incremental encoder knows no absolute angle: with ``zero_at_start`` (the default) the first
sample is taken as ``offset_rad`` (the link hangs at rest at a known angle at start-up, like the
strain bias measurement assumes).

ROS-free: a test or a notebook can import it in milliseconds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from flexlink_plant.velocity_filter import VelocityFilter

__all__ = ["EncoderConfig", "EncoderDecoder", "EncoderReading"]


@dataclass(frozen=True)
class EncoderConfig:
    """Encoder geometry and processing settings.

    Parameters
    ----------
    lines_per_rev : int
        Encoder lines (cycles) per revolution; 4000 on the paper's rig.
    decoding : int
        Quadrature decoding factor: 1, 2 or 4 (the rig uses x4).
    counter_bits : int
        Width of the hardware counter that wraps around (8..64).
    sign : int
        +1 or -1: direction so that counter-clockwise hub motion is positive.
    zero_count : int
        Unwrapped count at which the hub angle is ``offset_rad``; ignored with ``zero_at_start``.
    zero_at_start : bool
        Take the first sample's count as ``zero_count``.
    offset_rad : float
        Hub angle [rad] at ``zero_count``.
    velocity_cutoff_hz : float
        Corner frequency of the velocity low-pass filter; must be below the Nyquist frequency.
    period_s : float
        Sample period [s] used for the difference and the filter design.
    """

    lines_per_rev: int = 4000
    decoding: int = 4
    counter_bits: int = 32
    sign: int = 1
    zero_count: int = 0
    zero_at_start: bool = True
    offset_rad: float = 0.0
    velocity_cutoff_hz: float = 50.0
    period_s: float = 1e-3

    def __post_init__(self):
        if int(self.lines_per_rev) != self.lines_per_rev or self.lines_per_rev < 1:
            raise ValueError(f"lines_per_rev must be a positive integer, got {self.lines_per_rev!r}")
        if self.decoding not in (1, 2, 4):
            raise ValueError(f"decoding must be 1, 2 or 4 (quadrature x1/x2/x4), got {self.decoding!r}")
        if int(self.counter_bits) != self.counter_bits or not 8 <= self.counter_bits <= 64:
            raise ValueError(f"counter_bits must be an integer in [8, 64], got {self.counter_bits!r}")
        if self.sign not in (1, -1):
            raise ValueError(f"sign must be +1 or -1, got {self.sign!r}")
        if not (math.isfinite(self.period_s) and self.period_s > 0.0):
            raise ValueError(f"period_s must be a finite positive number of seconds, got {self.period_s!r}")
        nyquist = 0.5 / self.period_s
        if not (math.isfinite(self.velocity_cutoff_hz) and 0.0 < self.velocity_cutoff_hz < nyquist):
            raise ValueError(
                f"velocity_cutoff_hz must be in (0, {nyquist:g}) Hz (below Nyquist for period_s="
                f"{self.period_s:g} s), got {self.velocity_cutoff_hz!r}")
        if not math.isfinite(self.offset_rad):
            raise ValueError(f"offset_rad must be finite, got {self.offset_rad!r}")

    @property
    def counts_per_rev(self) -> int:
        """Counts per revolution after decoding (16000 for 4000 lines, x4)."""
        return int(self.lines_per_rev * self.decoding)

    @property
    def rad_per_count(self) -> float:
        """Angle resolution [rad/count]."""
        return 2.0 * math.pi / self.counts_per_rev


@dataclass(frozen=True)
class EncoderReading:
    """One decoded encoder sample: unwrapped count, angle [rad], filtered velocity [rad/s]."""

    count: int
    position: float
    velocity: float


class EncoderDecoder:
    """Turn raw (wrapping) counter values into hub angle and filtered velocity.

    Examples
    --------
    >>> dec = EncoderDecoder(EncoderConfig(counter_bits=16, zero_at_start=False))
    >>> dec.update(65535).count      # first sample: -1 in 16-bit two's complement
    -1
    >>> dec.update(2).count          # wrapped forward by 3 counts
    2
    """

    def __init__(self, config: EncoderConfig = EncoderConfig()):
        self.config = config
        self._modulus = 1 << int(config.counter_bits)
        self._half = self._modulus >> 1
        self._velocity = VelocityFilter(config.period_s, config.velocity_cutoff_hz)
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next raw value starts a new unwrapped track at rest."""
        self._last_raw: int | None = None
        self._count = 0
        self._velocity.reset()
        self._zero = int(self.config.zero_count)

    def _signed(self, raw: int) -> int:
        """Interpret a raw counter value as two's complement of the counter width."""
        raw %= self._modulus
        return raw - self._modulus if raw >= self._half else raw

    def update(self, raw_count: int, dt: float | None = None) -> EncoderReading:
        """Decode one raw counter value.

        Parameters
        ----------
        raw_count : int
            Counter register value (any integer; taken modulo 2**counter_bits).
        dt : float, optional
            Time since the previous sample [s]; defaults to ``period_s``. Used for the difference
            so that a missed sample does not double the apparent velocity.

        Returns
        -------
        EncoderReading
        """
        raw = int(raw_count)
        if self._last_raw is None:
            self._count = self._signed(raw)
            if self.config.zero_at_start:
                self._zero = self._count
        else:
            delta = (raw - self._last_raw) % self._modulus
            if delta >= self._half:
                delta -= self._modulus
            self._count += delta
        self._last_raw = raw % self._modulus
        cfg = self.config
        position = cfg.offset_rad + cfg.sign * (self._count - self._zero) * cfg.rad_per_count
        velocity = self._velocity.update(position, dt)
        return EncoderReading(count=self._count, position=position, velocity=velocity)
