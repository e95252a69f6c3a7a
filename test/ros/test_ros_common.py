"""flexlink_ros helpers that need no node process: validation, state layout, loop statistics,
parameter specs. (Parameter handling inside real node processes: test_ros_common_params.py.)"""
import math

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from flexlink_ros import state_msg
from flexlink_common import validation
from flexlink_plant.loop_statistics import LoopStatistics, percentiles
from flexlink_ros.params import ParameterConfigError, ParameterSpec, check_value


def _js(name=("hub",), position=(0.1,), velocity=(0.0,), effort=(1.5,)):
    return JointState(name=list(name), position=list(position), velocity=list(velocity),
                      effort=list(effort))


def test_hub_joint_state_accepts_good_and_rejects_each_bad_kind():
    s = validation.hub_joint_state(_js())
    assert (s.position, s.effort) == (0.1, 1.5)
    cases = {
        "missing_joint": _js(name=("elbow",)),
        "wrong_size": _js(effort=()),
        "non_finite": _js(position=(math.nan,)),
    }
    counter = validation.RejectionCounter()
    for reason, msg in cases.items():
        assert counter.accept(validation.hub_joint_state, msg) is None
        assert counter.counts[reason] == 1, reason
    assert counter.total == 3
    assert counter.accept(validation.finite_float, Float64(data=math.inf)) is None
    assert counter.counts["non_finite"] == 2
    assert counter.accept(validation.finite_float, Float64(data=2.0)) == 2.0


def test_float_array_size_and_finiteness():
    msg = Float64MultiArray(data=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(validation.float_array(msg, 3), [1.0, 2.0, 3.0])
    with pytest.raises(validation.MessageRejected, match="expected 4"):
        validation.float_array(msg, 4)
    with pytest.raises(validation.MessageRejected) as err:
        validation.float_array(Float64MultiArray(data=[1.0, math.nan]), 2)
    assert err.value.reason == "non_finite"


def test_state_message_round_trip_and_layout_errors():
    names = state_msg.state_names(12, ("torque_offset",))
    assert names[:2] == ["u1", "u2"] and names[12] == "q" and names[25] == "dq" and len(names) == 27
    x = np.arange(27.0)
    msg = state_msg.encode_state(1.234, x, names, applied_torque=0.5, strain=2e-5)
    assert type(msg).__name__ == "LinkState"
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 234_000_000)
    # The named fields are the state's own entries (q = x[12], dq = x[25]).
    assert (msg.hub_angle, msg.hub_velocity, msg.applied_torque, msg.strain) == (12.0, 25.0, 0.5, 2e-5)
    est = state_msg.decode_state(msg, names)
    assert est.stamp == 1.234 and est.applied_torque == 0.5 and est.strain == 2e-5
    np.testing.assert_array_equal(est.state(26), x[:26])
    unknown = state_msg.decode_state(state_msg.encode_state(0.0, x, names))
    assert unknown.applied_torque is None and unknown.strain is None     # NaN on the wire
    bad = state_msg.encode_state(0.0, x, names)
    bad.state = bad.state[:-1]
    with pytest.raises(state_msg.StateLayoutError, match="26 state values for 27"):
        state_msg.decode_state(bad)
    with pytest.raises(state_msg.StateLayoutError, match="differ"):
        state_msg.decode_state(msg, state_msg.state_names(8))
    moved = state_msg.encode_state(0.0, x, names)
    moved.hub_angle = 0.0                        # disagrees with the state's q
    with pytest.raises(state_msg.StateLayoutError, match="'q'"):
        state_msg.decode_state(moved)
    nan = state_msg.encode_state(0.0, np.full(27, np.nan), names)
    with pytest.raises(state_msg.StateLayoutError, match="non-finite") as err:
        state_msg.decode_state(nan)
    assert err.value.reason == "non_finite"     # counted like any other rejection


def test_loop_statistics_window_and_overruns():
    stats = LoopStatistics(target_period=1e-3, window=4)
    for t in (0.0, 0.001, 0.002, 0.0045, 0.0055, 0.0065, 0.0075):
        stats.tick(t)
    s = stats.summary()
    assert s["count"] == 6 and s["overruns"] == 1          # one 2.5 ms period
    # window of 4: periods 2.5, 1, 1, 1 ms
    assert s["max"] == pytest.approx(2.5e-3)
    assert s["p50"] == pytest.approx(1e-3)
    assert s["mean"] == pytest.approx((2.5e-3 + 3e-3) / 4)
    with pytest.raises(ValueError, match="target_period"):
        LoopStatistics(0.0)
    assert math.isnan(LoopStatistics(1.0).summary()["p99"])


@pytest.mark.parametrize("size", [1, 2, 3, 10, 999, 1000])
def test_percentiles_by_partition_equal_numpys_linear_percentiles(size):
    # Same definition as np.percentile's default; the only difference allowed is the rounding
    # of the interpolation (a few ulps of values ~1e-3 s).
    rng = np.random.default_rng(size)
    values = rng.exponential(1e-3, size)
    values[: size // 3] = values[0]          # ties, as in quantised clock readings
    q = [0.0, 1.0, 50.0, 90.0, 99.0, 99.9, 100.0]
    np.testing.assert_allclose(percentiles(values, q), np.percentile(values, q),
                               rtol=1e-12, atol=0.0)


def test_percentiles_refuse_empty_input_and_out_of_range_percentiles():
    with pytest.raises(ValueError, match=r"non-empty 1-D array, got shape \(0,\)"):
        percentiles(np.array([]), [50.0])
    with pytest.raises(ValueError, match=r"in \[0, 100\], got \[50.0, 101.0\]"):
        percentiles(np.ones(3), [50.0, 101.0])


def test_parameter_spec_messages_name_parameter_value_and_range():
    spec = ParameterSpec("gain", 1.0, "loop gain [-]", min_value=0.0, max_value=10.0)
    with pytest.raises(ParameterConfigError) as err:
        check_value(spec, 11.0)
    assert "'gain' = 11.0" in str(err.value) and "[0.0, 10.0]" in str(err.value)
    with pytest.raises(ParameterConfigError, match="not finite"):
        check_value(spec, math.nan)
    choice = ParameterSpec("mode", "a", "mode", choices=["a", "b"])
    with pytest.raises(ParameterConfigError, match="one of 'a', 'b'"):
        check_value(choice, "c")
    with pytest.raises(ValueError, match="default"):
        ParameterSpec("bad", 20.0, "x", max_value=10.0)
    d = spec.descriptor()
    assert d.floating_point_range[0].to_value == 10.0 and d.description == "loop gain [-]"
