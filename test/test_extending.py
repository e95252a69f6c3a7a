"""``docs/extending.md`` as written: its examples run (doctest), and a toy controller defined
here only runs offline through ``flexlink.simulate``, the loop the nodes run."""
from __future__ import annotations

import doctest
import math
from pathlib import Path

import numpy as np
import pytest

import flexlink

PAGE = Path(__file__).resolve().parent.parent / "docs" / "extending.md"


class BangBangHold(flexlink.ControllerBase):
    """Toy: the rest torque of the set-point plus a saturated push towards it, proportional
    inside a band of half-width ``band`` [rad], damped by the hub velocity."""

    def __init__(self, model, push=3.0, band=0.02, damping=4.0):
        self.model, self.push, self.band, self.damping = model, push, band, damping
        self.q, self.dq = model.q_index, model.n_state - 1
        self.resets: list[float] = []

    def reset(self, z_prev, **carried):
        self.resets.append(z_prev)

    def step(self, x_hat, q_ref):
        error = q_ref - x_hat[self.q]
        torque = (self.model.equilibrium(q_ref).torque
                  + self.push * float(np.clip(error / self.band, -1.0, 1.0))
                  - self.damping * x_hat[self.dq])
        return flexlink.ControlResult(torque, "solved", 0.0)


def test_the_extending_page_runs_as_written():
    result = doctest.testfile(str(PAGE), module_relative=False,
                              optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 10 and result.failed == 0, result


def test_a_toy_controller_runs_offline_through_the_nodes_loop():
    model = flexlink.FlexibleLinkModel(flexlink.LinkParameters())
    toy = BangBangHold(model)
    run = flexlink.simulate("test1", controller=toy, duration_s=6.0)
    assert isinstance(toy, flexlink.Controller)
    n = 6000                                            # 6 s at the 1 ms period
    assert len(run.t) == n and run.status_counts == {"solved": n}
    # Reset once, from the torque the plant applied at the first sample: the rig starts at rest
    # at +15 deg, so that is the torque holding the link there.
    assert toy.resets == [run.effort[0]]
    assert run.effort[0] == pytest.approx(model.equilibrium(math.radians(15.0)).torque, rel=1e-9)
    # Every command went to the plant unchanged (inside the 10 N m actuator limit by design:
    # rest torque below 3 N m + 3 N m push + damping): the effort of sample k+1 is command k.
    assert np.abs(run.torque).max() < model.params.torque_limit
    np.testing.assert_array_equal(run.effort[1:], run.torque[:-1])
    assert run.metrics["torque_limit_exceeded"] is False
    # The loop it closes converges to the set-point (the exact rest torque as feed-forward, no
    # hub friction: the set-point is its only rest point): the largest error of each second
    # after the step shrinks, and ends inside the band where the push is proportional.
    error = np.abs(run.position - run.q_ref)
    envelope = [error[(run.t >= s) & (run.t < s + 1.0)].max() for s in (1.0, 2.0, 3.0, 4.0, 5.0)]
    assert all(b < a for a, b in zip(envelope, envelope[1:])), envelope
    assert envelope[-1] < toy.band, envelope
