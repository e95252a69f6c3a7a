"""The integrator's period steps into its own spare arrays: what the caller keeps stays put.

``FixedStepIntegrator.hold`` writes a period's accelerations into a spare pair and swaps it in
only after a finite period; each period's state is a new array. The references below are a
second integrator run without the event under test, so every comparison is exact (the same
float operations in the same order).
"""
from __future__ import annotations

import numpy as np
import pytest

from flexlink_model import FixedStepIntegrator, FlexibleLinkModel, LinkParameters


@pytest.fixture(scope="module")
def model():
    return FlexibleLinkModel(LinkParameters())


def test_a_diverged_period_leaves_the_history_as_it_was(model):
    """A period that diverges raises and changes nothing: the next period from the same state
    is, to the last bit, what an integrator that never took the diverging one computes."""
    x0 = model.equilibrium(0.0).x
    a = FixedStepIntegrator(model, 5e-4)
    b = FixedStepIntegrator(model, 5e-4)
    x_a, _ = a.hold(x0, 0.3, 2)
    x_b, _ = b.hold(x0, 0.3, 2)
    before = a.accelerations.copy()
    with pytest.raises(FloatingPointError, match="diverged"):
        a.hold(x_a, 1e305, 2)      # finite, but the accelerations overflow to inf
    np.testing.assert_array_equal(a.accelerations, before)
    np.testing.assert_array_equal(a.hold(x_a, -0.2, 3)[0], b.hold(x_b, -0.2, 3)[0])
    np.testing.assert_array_equal(a.accelerations, b.accelerations)


def test_each_period_gives_a_new_state_that_later_periods_do_not_touch(model):
    """The simulated rig keeps every period's state (the offline run records them): later
    periods, whose accelerations reuse the spare arrays, must leave it as returned."""
    integrator = FixedStepIntegrator(model, 5e-4)
    x = model.equilibrium(0.0).x
    kept = []
    for torque in (0.3, -0.1, 0.2, 0.0):
        x, _ = integrator.hold(x, torque, 2)
        kept.append((x, x.copy()))
    assert len({id(state) for state, _ in kept}) == len(kept)
    for state, copy in kept:
        np.testing.assert_array_equal(state, copy)


def test_a_period_read_with_a_strain_row_is_the_same_period_and_its_reading(model):
    """``hold(..., strain_row)`` (the simulated rig's period) takes the same steps as ``hold``
    and reads the new state's hub angle and ``strain_row @ u`` in the same compiled call: the
    reference is a second integrator without the row and the numpy product of the state it
    returned, so the comparison is exact (the same BLAS dot)."""
    row = model.matrices.strain_row
    a = FixedStepIntegrator(model, 5e-4)
    b = FixedStepIntegrator(model, 5e-4)
    x_a = x_b = model.equilibrium(0.0).x
    for torque in (0.3, -0.1, 0.2):
        x_a, largest_a, angle, strain = a.hold(x_a, torque, 2, row)
        x_b, largest_b = b.hold(x_b, torque, 2)
        np.testing.assert_array_equal(x_a, x_b)
        assert largest_a == largest_b
        assert angle == x_b[model.q_index]
        assert strain == row.dot(x_b[:model.n_elastic])
    with pytest.raises(ValueError, match="strain_row must have shape"):
        a.hold(x_a, 0.0, 2, row[:-1])


def test_periods_from_the_state_hold_returned_skip_the_dispatcher_and_equal_its_periods(
        model, monkeypatch):
    """After its first period, ``hold`` calls the kernel's compiled function directly (no
    per-call type resolution) while it is given the state it returned last and the same strain
    row; any other state goes through the kernel itself. Both take the same steps: the
    reference integrator is given a copy of each state, so every one of its periods goes
    through the dispatcher, and the states must be equal to the last bit."""
    from flexlink_model import _kernels
    dispatcher = _kernels.hold_torque_read
    calls = []

    class Counted:
        """The kernel, counting the calls that go through it (its compiled functions, ahead of
        time or numba's, are the kernel's)."""
        get_overload = dispatcher.get_overload
        ahead_of_time = dispatcher.ahead_of_time

        def __call__(self, *args):
            calls.append(args[0])
            return dispatcher(*args)
    monkeypatch.setattr(_kernels, "hold_torque_read", Counted())
    row = model.matrices.strain_row
    a = FixedStepIntegrator(model, 5e-4)
    b = FixedStepIntegrator(model, 5e-4)
    x_a = x_b = model.equilibrium(0.0).x
    torques = (0.3, -0.1, 0.2, 0.05, -0.25)
    for torque in torques:
        x_a, _, q_a, strain_a = a.hold(x_a, torque, 2, row)
    through_dispatcher = len(calls)
    for torque in torques:
        x_b, _, q_b, strain_b = b.hold(x_b.copy(), torque, 2, row)
    assert through_dispatcher == 1      # the first period only
    assert len(calls) == through_dispatcher + len(torques)
    np.testing.assert_array_equal(x_a, x_b)
    assert (q_a, strain_a) == (q_b, strain_b)
    # another row object (even with the same values) goes through the dispatcher again
    a.hold(x_a, 0.0, 2, row.copy())
    assert len(calls) == through_dispatcher + len(torques) + 1


def test_compiled_for_falls_back_to_the_dispatcher_when_it_has_no_function_for_the_types():
    """`compiled_for` returns the compiled function only for types the kernel was compiled
    for; for others (here: int arrays, never compiled) and for an object without numba's
    ``get_overload`` it returns what it was given, so a call still works through it."""
    from flexlink_common.compiled_calls import compiled_for
    from flexlink_model import _kernels
    model = FlexibleLinkModel(LinkParameters())
    integrator = FixedStepIntegrator(model, 5e-4)
    x = model.equilibrium(0.0).x
    integrator.hold(x, 0.1, 2, model.matrices.strain_row)   # compiles (or loads) the kernel
    entry = integrator._compiled_hold
    assert entry is not _kernels.hold_torque_read and callable(entry)
    ints = np.zeros(3, dtype=np.int64)
    assert compiled_for(_kernels.hold_torque_read, (ints,) * 18) is _kernels.hold_torque_read
    plain = object()
    assert compiled_for(plain, (x,)) is plain
