"""The estimated state as a labelled ``std_msgs/Float64MultiArray``.

Layout: one dimension; ``layout.dim[0].label`` is the comma-separated list of entry names and
``layout.dim[0].size`` their number, e.g. ``"stamp,u1,...,u12,q,du1,...,du12,dq"``. The first
entry is always ``stamp``: the sample time [s] of the measurement that produced this estimate,
so latency through the loop can be traced from the bag. Extra observer states (disturbance
estimates) may follow the physical state with their own names.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from flexlink_common.validation import MessageRejected

__all__ = ["StateLayoutError", "EstimatedState", "APPLIED_TORQUE", "state_names", "encode_state",
           "decode_state"]

STAMP = "stamp"


class StateLayoutError(MessageRejected):
    """An estimated-state message does not have the expected labels or size.

    A :class:`~flexlink_common.validation.MessageRejected`, so ``RejectionCounter.accept`` counts it.
    """

    def __init__(self, detail: str, reason: str = "bad_layout"):
        super().__init__(reason, detail)


class EstimatedState(NamedTuple):
    stamp: float            # sample time [s] of the measurement behind the estimate
    values: np.ndarray      # (len(names),) everything after the stamp
    names: tuple            # entry names after the stamp

    def state(self, n_state: int) -> np.ndarray:
        """The first ``n_state`` entries (the physical state x), with a size check."""
        if self.values.shape[0] < n_state:
            raise StateLayoutError(f"estimate has {self.values.shape[0]} entries, need {n_state}")
        return self.values[:n_state]


#: Name of the trailing entry the estimator adds: the torque the plant applied at that sample.
APPLIED_TORQUE = "applied_torque"


def state_names(n_elastic: int, extra: Sequence[str] = ()) -> list[str]:
    """Entry names of x = [u1..un, q, du1..dun, dq] followed by ``extra`` (without the stamp)."""
    if n_elastic < 1:
        raise ValueError(f"n_elastic must be >= 1, got {n_elastic}")
    u = [f"u{i}" for i in range(1, n_elastic + 1)]
    return u + ["q"] + [f"d{n}" for n in u] + ["dq"] + list(extra)


def encode_state(stamp: float, values, names: Sequence[str]) -> Float64MultiArray:
    """Build the message; ``values`` has shape ``(len(names),)``."""
    values = np.asarray(values, dtype=float).reshape(-1)
    names = list(names)
    if values.shape != (len(names),):
        raise StateLayoutError(f"{values.shape[0]} values for {len(names)} names")
    if any("," in n for n in names):
        raise StateLayoutError("entry names must not contain commas")
    msg = Float64MultiArray()
    label = ",".join([STAMP] + names)
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(names) + 1, stride=len(names) + 1)]
    msg.data = [float(stamp)] + values.tolist()
    return msg


def decode_state(msg, expected_names: Sequence[str] | None = None) -> EstimatedState:
    """Check the layout and return :class:`EstimatedState`.

    Raises
    ------
    StateLayoutError
        No/invalid label, first entry not ``stamp``, size not matching the labels, names not
        equal to ``expected_names`` (if given), or non-finite values.
    """
    if len(msg.layout.dim) != 1:
        raise StateLayoutError(f"expected 1 layout dimension, got {len(msg.layout.dim)}")
    labels = msg.layout.dim[0].label.split(",")
    if labels[0] != STAMP:
        raise StateLayoutError(f"first label must be {STAMP!r}, got {labels[0]!r}")
    data = np.asarray(msg.data, dtype=float)
    if data.shape != (len(labels),) or msg.layout.dim[0].size != len(labels):
        raise StateLayoutError(f"{data.shape[0]} values and size {msg.layout.dim[0].size} "
                               f"for {len(labels)} labels")
    names = tuple(labels[1:])
    if expected_names is not None and tuple(expected_names) != names:
        raise StateLayoutError(f"labels {','.join(names)!r} differ from the expected "
                               f"{','.join(expected_names)!r}")
    if not np.all(np.isfinite(data)):
        bad = [labels[i] for i in np.flatnonzero(~np.isfinite(data))[:5]]
        raise StateLayoutError(f"non-finite entries: {bad}", reason="non_finite")
    return EstimatedState(float(data[0]), data[1:], names)
