"""The hub velocity estimate both plants publish: a low-passed backward difference of the angle.

The rig measures no velocity. A raw difference of the encoder angle at 1 kHz is quantised in steps
of one count per period (0.0225 deg / 1 ms = 0.39 rad/s), coarser than most of the motion, so both
the simulator and the hardware bridge publish the same filtered difference::

    v[k] = a v[k-1] + (1 - a) (q[k] - q[k-1]) / dt[k],    a = exp(-2 pi f_c dt[k])

the first-order low-pass with corner ``f_c`` discretised exactly (its pole mapped by ``exp``).
``dt`` defaults to the nominal period; a driver that knows the sample times passes them, so a lost
sample (dt = 2 T) does not double the apparent velocity. One class, so ``joint_states`` velocity
means the same thing from the simulator and from the rig.

ROS-free: a test or a notebook imports it in milliseconds.
"""
from __future__ import annotations

import math

__all__ = ["VelocityFilter"]


class VelocityFilter:
    """First-order low-pass on the backward difference of a sampled angle.

    Parameters
    ----------
    dt : float
        Nominal sample period [s], > 0.
    cutoff_hz : float
        -3 dB frequency of the low-pass [Hz], 0 < cutoff < 1 / (2 dt) (below Nyquist).
    """

    def __init__(self, dt: float, cutoff_hz: float = 50.0):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if not (isinstance(cutoff_hz, (int, float)) and 0 < cutoff_hz < 0.5 / dt):
            raise ValueError(f"cutoff_hz must be in (0, {0.5 / dt:g}) Hz for dt = {dt} s, "
                             f"got {cutoff_hz!r}")
        self.dt = float(dt)
        self.cutoff_hz = float(cutoff_hz)
        self._omega = 2.0 * math.pi * self.cutoff_hz
        self._keep = math.exp(-self._omega * self.dt)   # the pole at the nominal period
        self._last: float | None = None
        self.value = 0.0

    def reset(self, angle: float | None = None, velocity: float = 0.0) -> None:
        """Start again from ``angle`` [rad] (None: from the next sample) at ``velocity`` [rad/s]."""
        self._last = None if angle is None else float(angle)
        self.value = float(velocity)

    def update(self, angle: float, dt: float | None = None) -> float:
        """Take the next angle [rad], ``dt`` [s] after the previous one; return the velocity [rad/s].

        The first sample after :meth:`reset` without an angle only sets the starting point.
        """
        if self._last is None:
            self._last = float(angle)
            return self.value
        if dt is None or dt == self.dt:
            keep, step = self._keep, self.dt
        else:
            if not (math.isfinite(dt) and dt > 0.0):
                raise ValueError(f"dt must be a finite positive number of seconds, got {dt!r}")
            keep, step = math.exp(-self._omega * dt), float(dt)
        raw = (angle - self._last) / step
        self._last = float(angle)
        self.value = keep * self.value + (1.0 - keep) * raw
        return self.value
