"""``flexlink-report BAG --animate``: the animation of a recorded run (ROS-free: rosbags).

The states drawn are the recorded ``estimated_state`` and, if the simulator's ``true_state``
was recorded (``flexlink-bringup --visualize``), the true link beside it; the renderer is
:mod:`flexlink_sim.link_animation`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from flexlink_model.parameters import LinkParameters
from flexlink_sim.link_animation import AnimationInput, write_animation

__all__ = ["animation_from_bag", "animation_input"]


def _states_from_bag(bag: Path, topic_name: str, namespace: str | None, n_state: int):
    from rosbags.rosbag2 import Reader

    from flexlink_common.stamps import stamp_seconds

    from .bag_series import _find
    from .bag_types import typestore

    ts = typestore()
    with Reader(bag) as reader:
        topic = _find({c.topic: c.msgtype for c in reader.connections}, topic_name, namespace)
        if topic is None:
            return np.empty(0), np.empty((0, n_state))
        conns = [c for c in reader.connections if c.topic == topic]
        msgs = [ts.deserialize_cdr(raw, c.msgtype) for c, _t, raw in reader.messages(connections=conns)]
    rows = [np.concatenate(([stamp_seconds(m.header.stamp.sec, m.header.stamp.nanosec)],
                            m.state[:n_state])) for m in msgs if m.state.shape[0] >= n_state]
    if not rows:
        return np.empty(0), np.empty((0, n_state))
    arr = np.array(rows, dtype=float)
    order = np.argsort(arr[:, 0], kind="stable")
    return arr[order, 0], arr[order, 1:]


def animation_from_bag(bag: str | Path, path: str | Path, params: LinkParameters,
                       namespace: str | None = None) -> dict:
    """Animate a recorded run into ``path`` (:func:`animation_input`); what
    :func:`flexlink_sim.link_animation.write_animation` returns."""
    return write_animation(path, params, animation_input(bag, params, namespace))


def animation_input(bag: str | Path, params: LinkParameters,
                    namespace: str | None = None) -> AnimationInput:
    """What the animation of a recorded run shows: its ``estimated_state`` (and ``true_state``
    if recorded), titled like the report's figures (scenario, controller, estimator, plant;
    how a run that did not finish ended)."""
    from .bag_series import controller_diagnostics, read_bag
    from .run_status import read_bag_status, report_title

    bag = Path(bag)
    series = read_bag(bag, namespace)
    n_state = 2 * (3 * params.n_elements + 1)
    t, states = _states_from_bag(bag, "estimated_state", namespace, n_state)
    if t.size == 0:
        raise ValueError(f"{bag}: no estimated_state with {n_state} state entries to animate "
                         f"(link file with {params.n_elements} elements)")
    true_t, true_states = _states_from_bag(bag, "true_state", namespace, n_state)
    true_on_t = None
    if true_t.size:
        # The true state is published at a display rate: hold the latest one at each estimate.
        k = np.clip(np.searchsorted(true_t, t, side="right") - 1, 0, true_t.size - 1)
        true_on_t = true_states[k]
    title, warning = report_title(read_bag_status(bag), controller_diagnostics(series)[0])
    return AnimationInput(t, states, series.t, series.position, series.reference_t,
                          series.reference, true_on_t, title=title, warning=warning)
