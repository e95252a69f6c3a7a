"""The link's state as ``flexlink_msgs/msg/LinkState`` (``estimated_state``, ``true_state``).

The message (``interfaces/flexlink_msgs/msg/LinkState.msg``, built into the venv by
``make venv``): ``header.stamp`` = the sample time of the measurement behind the state (so an
estimate pairs with its sample exactly, :func:`flexlink_common.stamps.split_stamp_seconds`),
``hub_angle`` / ``hub_velocity`` (the entries ``q`` / ``dq``), ``applied_torque`` (the plant's
torque at that sample, NaN when not known), ``strain`` (at the gauge, NaN when not computed),
and the full state as ``state`` with one name per entry in ``state_names``
(``u1,...,u12,q,du1,...,du12,dq``, then extra observer states such as ``torque_offset``).
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from flexlink_msgs.msg import LinkState

from flexlink_common.stamps import split_stamp_seconds, stamp_seconds
from flexlink_common.validation import MessageRejected

__all__ = ["StateLayoutError", "EstimatedState", "LinkState", "state_names", "encode_state",
           "decode_state"]

HUB_ANGLE, HUB_VELOCITY = "q", "dq"


class StateLayoutError(MessageRejected):
    """A state message does not have the expected names or size, or non-finite entries.

    A :class:`~flexlink_common.validation.MessageRejected`, so ``RejectionCounter.accept`` counts it.
    """

    def __init__(self, detail: str, reason: str = "bad_layout"):
        super().__init__(reason, detail)


class EstimatedState(NamedTuple):
    stamp: float            # sample time [s] of the measurement behind the estimate
    values: np.ndarray      # (len(names),) the state entries
    names: tuple            # one name per entry
    applied_torque: float | None = None   # [N m] at that sample; None: not known
    strain: float | None = None           # at the gauge; None: not computed

    def state(self, n_state: int) -> np.ndarray:
        """The first ``n_state`` entries (the physical state x), with a size check."""
        if self.values.shape[0] < n_state:
            raise StateLayoutError(f"estimate has {self.values.shape[0]} entries, need {n_state}")
        return self.values[:n_state]


def state_names(n_elastic: int, extra: Sequence[str] = ()) -> list[str]:
    """Entry names of x = [u1..un, q, du1..dun, dq] followed by ``extra``."""
    if n_elastic < 1:
        raise ValueError(f"n_elastic must be >= 1, got {n_elastic}")
    u = [f"u{i}" for i in range(1, n_elastic + 1)]
    return u + [HUB_ANGLE] + [f"d{n}" for n in u] + [HUB_VELOCITY] + list(extra)


def _optional(value) -> float:
    return math.nan if value is None else float(value)


def encode_state(stamp: float, values, names: Sequence[str], applied_torque: float | None = None,
                 strain: float | None = None) -> LinkState:
    """Build the message; ``values`` has shape ``(len(names),)`` and names ``q`` and ``dq``."""
    values = np.asarray(values, dtype=float).reshape(-1)
    names = list(names)
    if values.shape != (len(names),):
        raise StateLayoutError(f"{values.shape[0]} values for {len(names)} names")
    if HUB_ANGLE not in names or HUB_VELOCITY not in names:
        raise StateLayoutError(f"names must include {HUB_ANGLE!r} and {HUB_VELOCITY!r}")
    msg = LinkState()
    sec, nanosec = split_stamp_seconds(float(stamp))
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.hub_angle = float(values[names.index(HUB_ANGLE)])
    msg.hub_velocity = float(values[names.index(HUB_VELOCITY)])
    msg.applied_torque = _optional(applied_torque)
    msg.strain = _optional(strain)
    msg.state_names = names
    msg.state = values.tolist()
    return msg


def decode_state(msg, expected_names: Sequence[str] | None = None) -> EstimatedState:
    """Check the message and return :class:`EstimatedState` (``msg``: a ``LinkState`` from rclpy
    or from rosbags; the fields are the same).

    Raises
    ------
    StateLayoutError
        ``state`` and ``state_names`` of different sizes, no ``q``/``dq`` entry, ``hub_angle`` /
        ``hub_velocity`` not equal to them, names not equal to ``expected_names`` (if given),
        or non-finite state entries.
    """
    names = tuple(msg.state_names)
    data = np.asarray(msg.state, dtype=float)
    if data.shape != (len(names),):
        raise StateLayoutError(f"{data.shape[0]} state values for {len(names)} state names")
    if expected_names is not None and tuple(expected_names) != names:
        raise StateLayoutError(f"names {','.join(names)!r} differ from the expected "
                               f"{','.join(expected_names)!r}")
    if not np.all(np.isfinite(data)):
        bad = [names[i] for i in np.flatnonzero(~np.isfinite(data))[:5]]
        raise StateLayoutError(f"non-finite entries: {bad}", reason="non_finite")
    for name, field in ((HUB_ANGLE, msg.hub_angle), (HUB_VELOCITY, msg.hub_velocity)):
        if name not in names:
            raise StateLayoutError(f"no {name!r} entry in state_names")
        if data[names.index(name)] != field:
            raise StateLayoutError(f"hub field {field!r} differs from the state's {name!r} "
                                   f"entry {data[names.index(name)]!r}")
    applied, strain = float(msg.applied_torque), float(msg.strain)
    stamp = stamp_seconds(msg.header.stamp.sec, msg.header.stamp.nanosec)
    return EstimatedState(stamp, data, names, applied if math.isfinite(applied) else None,
                          strain if math.isfinite(strain) else None)
