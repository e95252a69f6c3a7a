"""SimDriver under PlantLoop, ROS-free: lock-step equals stepping the rig directly, bit for bit.

The reference is a second rig with the same seed stepped by hand with the same commands,
saturated by the rule the rig documents (clamp to +-torque_limit): no plant-loop code in it.
"""
import math

import numpy as np
import pytest

from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_plant.plant_safety import PlantSafety
from flexlink_plant.plant_loop import PlantLoop
from flexlink_plant.safety import SafetyLimits
from flexlink_sim import RigConfig, SimulatedRig
from flexlink_sim.sim_driver import SimDriver

T = 1e-3
Q0 = math.radians(5.0)


@pytest.fixture(scope="module")
def model():
    return FlexibleLinkModel(LinkParameters())


def _loop(model, lockstep, ready=lambda: True):
    rig = SimulatedRig(model, RigConfig(dt=T, seed=3))
    driver = SimDriver(rig, Q0, lockstep=lockstep)
    driver.open()
    limits = SafetyLimits(torque_limit=rig.torque_limit,
                          torque_rate_limit=math.inf if lockstep else 1000.0,
                          command_reject_limit=100.0, position_min=-math.inf,
                          position_max=math.inf, watchdog_timeout=0.05, period=T)
    published = []
    loop = PlantLoop(driver, PlantSafety(limits), T, convert=driver.measure,
                     publish=published.append, ready=ready, lockstep=lockstep)
    return loop, driver, published


def test_lockstep_samples_equal_the_rig_stepped_directly(model):
    loop, driver, published = _loop(model, lockstep=True)
    reference = SimulatedRig(model, RigConfig(dt=T, seed=3))
    expected = [reference.reset(Q0)]
    limit = reference.torque_limit
    # Inside, beyond the actuator limit (clamped), a rejected value (no step), negative.
    commands = [0.5, 2.0 * limit, 1e6, -0.7, 0.1]
    loop.poll_lockstep()
    for c in commands:
        verdict = loop.take_command(c, None)
        if verdict.accepted:
            expected.append(reference.step(min(max(c, -limit), limit)))
    assert len(published) == len(expected) == len(commands)    # 1e6 rejected: no step
    for got, want in zip(published, expected):
        assert got.stamp_ns == int(round(want.t * 1e9))
        # Bit for bit: the same arithmetic on the same inputs.
        assert (got.position, got.velocity, got.strain, got.effort) == (
            want.position, want.velocity, want.strain, want.effort)
    np.testing.assert_array_equal(driver.sample.true_state, expected[-1].true_state)


def test_the_simulated_time_does_not_run_before_the_loop_is_connected(model):
    gate = [False]
    loop, driver, published = _loop(model, lockstep=False, ready=lambda: gate[0])
    for _ in range(5):
        loop.run_period()
    assert driver.sample.t == 0.0 and published == []
    gate[0] = True
    loop.run_period()                                  # sample 0: the initial state
    loop.run_period()
    assert len(published) == 2 and published[1].stamp_ns > published[0].stamp_ns
    assert driver.sample.t == pytest.approx(T)        # one step after sample 0
    # No command yet: the watchdog holds zero torque over the first period (sample 0 reports
    # the torque that held the link at rest).
    assert published[1].effort == 0.0
