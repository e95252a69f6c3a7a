"""Property-based tests (hypothesis) of message decoding: the estimated-state layout
(``flexlink_ros.state_msg``), the incoming-message checks (``flexlink_common.validation``) and the
UDP device protocol (``flexlink_hw.udp_protocol``).

The property: any content decodes to plain finite values or is refused with the module's own
error (``MessageRejected`` with a counter ``reason`` / ``ProtocolError``); nothing else escapes,
so a node can count the rejection and keep running. Messages are real ROS message objects
(``sensor_msgs/JointState``...), built without a ROS context.
"""
from __future__ import annotations

import math
import struct
import hashlib
import hmac

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from flexlink_hw import udp_protocol as proto

KEY = bytes(range(32))   # any 32 bytes: the properties hold for every key
from flexlink_ros import state_msg
from flexlink_common import validation
from flexlink_common.stamps import stamp_seconds

PROPERTY = settings(max_examples=150, deadline=None)

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
float_lists = st.lists(any_float, max_size=4)
names = st.lists(st.sampled_from(["hub", "other", "", "HUB", "hub "]), max_size=3)

REASONS = {"missing_joint", "wrong_size", "non_finite", "bad_layout", "wrong_layout",
           "out_of_order"}


# ----------------------------------------------------------------------------- validation
@PROPERTY
@given(names, float_lists, float_lists, float_lists, st.integers(0, 2**31 - 1),
       st.integers(0, 999_999_999))
def test_hub_joint_state_any_message(joint_names, pos, vel, eff, sec, nsec):
    msg = JointState(name=joint_names, position=pos, velocity=vel, effort=eff)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    try:
        s = validation.hub_joint_state(msg)
    except validation.MessageRejected as exc:
        assert exc.reason in REASONS and exc.detail
        return
    i = joint_names.index("hub")
    assert (s.position, s.effort) == (pos[i], eff[i])
    assert math.isfinite(s.position) and math.isfinite(s.effort)
    assert math.isnan(s.velocity) if not vel else s.velocity == vel[i]
    assert s.stamp == sec + 1e-9 * nsec


@PROPERTY
@given(any_float)
def test_finite_float(value):
    try:
        assert validation.finite_float(Float64(data=value)) == value
    except validation.MessageRejected as exc:
        assert exc.reason == "non_finite" and not math.isfinite(value)


@PROPERTY
@given(st.lists(any_float, max_size=6), st.integers(0, 6))
def test_float_array(data, n):
    try:
        out = validation.float_array(Float64MultiArray(data=data), n)
    except validation.MessageRejected as exc:
        assert exc.reason in ("wrong_size", "non_finite")
        assert len(data) != n or not all(map(math.isfinite, data))
        return
    assert out.shape == (n,) and np.all(np.isfinite(out))


@PROPERTY
@given(st.lists(st.sampled_from(["a", "b"]), max_size=3))
def test_rejection_counter_counts_every_rejection(kinds):
    counter = validation.RejectionCounter()        # no logger: counting only
    good = 0
    for kind in kinds:
        value = counter.accept(validation.finite_float,
                               Float64(data=1.0 if kind == "a" else math.nan))
        good += value is not None
    assert counter.total == kinds.count("b") and good == kinds.count("a")
    assert counter.as_key_values()["rejected"] == str(kinds.count("b"))


# ----------------------------------------------------------------------------- state_msg
N_ELASTIC = 12
NAMES = state_msg.state_names(N_ELASTIC, ("torque_offset",))


#: Header stamps as every subscriber reads them (stamp_seconds of an int32 sec, a nanosec).
header_stamps = st.builds(stamp_seconds, st.integers(0, 2**31 - 1), st.integers(0, 10**9 - 1))


@PROPERTY
@given(header_stamps, st.lists(any_float, min_size=len(NAMES), max_size=len(NAMES)),
       any_float, any_float)
def test_state_roundtrip(stamp, values, applied, strain):
    """The sample's stamp comes back as the same float, bit for bit (an estimate then pairs
    with its sample exactly, in lock-step at 1 ns or at epoch times alike)."""
    msg = state_msg.encode_state(stamp, values, NAMES, applied, strain)
    sec, nanosec = msg.header.stamp.sec, msg.header.stamp.nanosec
    assert stamp_seconds(sec, nanosec) == stamp and 0 <= nanosec < 10**9
    try:
        decoded = state_msg.decode_state(msg, NAMES)
    except state_msg.StateLayoutError as exc:
        assert exc.reason == "non_finite" and not np.all(np.isfinite(values))
        return
    assert decoded.stamp == stamp and decoded.names == tuple(NAMES)
    np.testing.assert_array_equal(decoded.values, values)
    np.testing.assert_array_equal(decoded.state(2 * N_ELASTIC + 2), values[:2 * N_ELASTIC + 2])
    assert decoded.applied_torque == (applied if math.isfinite(applied) else None)
    assert decoded.strain == (strain if math.isfinite(strain) else None)


@PROPERTY
@given(st.lists(st.sampled_from(["q", "dq", "u1", "torque_offset", ""]), max_size=5),
       st.lists(any_float, max_size=6), any_float, any_float, any_float, st.booleans())
def test_decode_state_any_message(names, data, hub_angle, hub_velocity, applied, expect_names):
    msg = state_msg.LinkState(state_names=names, state=data, hub_angle=hub_angle,
                              hub_velocity=hub_velocity, applied_torque=applied)
    try:
        decoded = state_msg.decode_state(msg, NAMES if expect_names else None)
    except validation.MessageRejected as exc:     # StateLayoutError is one
        assert exc.reason in REASONS and exc.detail
        return
    assert np.all(np.isfinite(decoded.values)) and math.isfinite(decoded.stamp)
    assert len(decoded.names) == len(decoded.values) == len(data)
    assert decoded.values[list(names).index("q")] == hub_angle


# ----------------------------------------------------------------------------- UDP protocol
@PROPERTY
@given(st.binary(max_size=96))
def test_decode_random_bytes(data):
    for decode in (proto.decode_sample, proto.decode_command, proto.decode_hello,
                   proto.decode_challenge):
        try:
            packet = decode(data, KEY)
        except proto.ProtocolError as exc:
            assert str(exc)
            continue
        # A random packet that passes the MAC and header checks is still internally valid.
        assert len(data) in (proto.SAMPLE_SIZE, proto.COMMAND_SIZE, proto.HELLO_SIZE,
                             proto.CHALLENGE_SIZE) and packet is not None


u32 = st.integers(0, 2**32 - 1)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
samples = st.builds(proto.SamplePacket, u32, st.integers(0, 2**64 - 1), u32, f32,
                    st.integers(0, 0xFFFF), u32, f32, u32)


@PROPERTY
@given(samples, st.integers(0, proto.SAMPLE_SIZE * 8 - 1))
def test_sample_roundtrip_and_any_bit_flip_is_rejected(packet, bit):
    data = proto.encode_sample(packet, KEY)
    assert proto.decode_sample(data, KEY) == packet
    corrupted = bytearray(data)
    corrupted[bit // 8] ^= 1 << (bit % 8)
    try:
        proto.decode_sample(bytes(corrupted), KEY)
    except proto.ProtocolError:
        return
    raise AssertionError("HMAC-SHA256 (16 bytes kept) over every byte detects every single-bit "
                         "error; this one passed")


F32_MAX = 3.4028234663852886e38
wire_torques = st.one_of(st.floats(-F32_MAX, F32_MAX), st.sampled_from([math.nan, math.inf,
                                                                        -math.inf]))


@PROPERTY
@given(u32, st.integers(0, 2**64 - 1), wire_torques, st.integers(0, 0xFFFF))
def test_command_encode_refuses_non_finite(seq, t_us, torque, flags):
    try:
        data = proto.encode_command(proto.CommandPacket(seq, t_us, torque, flags), KEY)
    except proto.ProtocolError:
        assert not math.isfinite(torque)
        return
    back = proto.decode_command(data, KEY)
    # f32 on the wire: the torque comes back rounded to single precision (or overflowed to inf,
    # which decode refuses; so the encoder must not accept values beyond the f32 range either).
    assert math.isfinite(back.torque)
    assert back.torque == struct.unpack("<f", struct.pack("<f", torque))[0]


@PROPERTY
@given(st.integers(0, 2**32 - 1), st.integers(-2**31 + 1, 2**31 - 1))
def test_seq_delta_is_the_signed_modular_distance(old, delta):
    assert proto.seq_delta((old + delta) % 2**32, old) == delta


def test_valid_mac_with_nan_payload_is_rejected():
    """A packet with a *correct* MAC but a NaN torque (a buggy host) is still refused."""
    body = struct.pack("<2sBBIIQfHH", proto.MAGIC, proto.VERSION, proto.KIND_COMMAND, 1, 1, 0,
                       math.nan, proto.COMMAND_ENABLE, 0)
    data = body + hmac.new(KEY, body, hashlib.sha256).digest()[:16]
    try:
        proto.decode_command(data, KEY)
    except proto.ProtocolError as exc:
        assert "non-finite" in str(exc)
    else:
        raise AssertionError("NaN torque accepted")


# A finite torque beyond the f32 range must be a ProtocolError, not struct's OverflowError.
def test_command_encode_refuses_torque_beyond_f32_range():
    with pytest.raises(proto.ProtocolError):
        proto.encode_command(proto.CommandPacket(1, 0, 1e39, proto.COMMAND_ENABLE), KEY)
    # the largest f32 itself still fits
    proto.encode_command(proto.CommandPacket(1, 0, 3.4028234663852886e38, proto.COMMAND_ENABLE), KEY)


def test_wall_clock_stamps_read_back_as_the_same_float():
    """A real-time run's stamps are wall-clock times, ~1.8e9 s, where a float's spacing is
    238 ns: every (sec, nanosec) a header can carry there must come back from
    split_stamp_seconds as a pair that stamp_seconds reads as the same float (the estimate,
    re-stamped from its sample's float stamp, then pairs with it exactly). Deterministic: a
    stride of 9 973 ns over one second at each of three wall-clock seconds (100 000 stamps in
    all), the last microsecond a header can carry (its top ~240 ns read as 2**31 itself, the
    float's spacing there being 477 ns: found by a property run) and one other a property run
    found. Before the fix 6.1 % of random wall-clock stamps came back as a neighbouring float
    (stamp * 1e9 has a spacing of 256 ns there). The pair must also fit the header (``int32 sec``)."""
    from flexlink_common.stamps import split_stamp_seconds
    secs = (1_798_000_000, 1_798_086_399, 2**31 - 1)
    stamps = [stamp_seconds(sec, ns) for sec in secs for ns in range(0, 10**9, 9_973)]
    stamps += [stamp_seconds(2**31 - 1, ns) for ns in range(10**9 - 1000, 10**9)]
    assert 2.0**31 in stamps
    stamps.append(stamp_seconds(288230376, 532080352))
    pairs = [split_stamp_seconds(s) for s in stamps]
    missed = [s for s, pair in zip(stamps, pairs) if stamp_seconds(*pair) != s]
    assert not missed, (len(missed), missed[:3])
    assert all(0 <= sec < 2**31 and 0 <= ns < 10**9 for sec, ns in pairs)
