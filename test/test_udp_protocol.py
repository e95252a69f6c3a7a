"""Protocol v2: the codec, the key file, and the UDP driver's checks over real loopback sockets.

The "device" here is a bare socket in the test that sends packets the test builds, so every
drop reason, the session rule and the sequence resynchronisation are driven one datagram at a
time and the driver's answer is read back from what it returns and what it sends.
"""
import hashlib
import hmac
import os
import socket
import struct
import time

import pytest

from flexlink_hw import udp_protocol as proto
from flexlink_plant.driver import DriverError
from flexlink_hw.key_file import KeyFileError, load_key, write_key_file
from flexlink_hw.udp_driver import RESYNC_AFTER, SEQ_WINDOW, UdpConfig, UdpDriver

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
SESSION = 0x0005_F000_0000_0001


def sample(seq, session=SESSION, count=7, volts=0.25, t_us=None):
    return proto.SamplePacket(seq=seq, device_time_us=1000 * seq if t_us is None else t_us,
                              encoder_count=count, strain_volts=volts,
                              status=proto.STATUS_DRIVE_ENABLED, last_command_seq=3,
                              applied_torque=0.5, session=session)


def test_sample_and_command_round_trip():
    data = proto.encode_sample(sample(42, count=-3), KEY)
    assert len(data) == proto.SAMPLE_SIZE == 76
    back = proto.decode_sample(data, KEY)
    assert back.seq == 42 and back.encoder_count == 2**32 - 3   # raw u32 counter register
    assert back.session == SESSION
    assert back.strain_volts == pytest.approx(0.25) and back.applied_torque == pytest.approx(0.5)
    cmd = proto.decode_command(proto.encode_command(
        proto.CommandPacket(9, 123, -1.5, 0, SESSION), KEY), KEY)
    assert (cmd.seq, cmd.host_time_us, cmd.torque, cmd.enabled, cmd.session) == (9, 123, -1.5, False, SESSION)
    assert proto.COMMAND_SIZE == 64


def test_the_mac_is_hmac_sha256_of_everything_before_it():
    data = proto.encode_command(proto.CommandPacket(1, 2, 0.25, proto.COMMAND_ENABLE, 3), KEY)
    assert data[-32:] == hmac.new(KEY, data[:-32], hashlib.sha256).digest()


def _resigned(data: bytes) -> bytes:
    return data[:-32] + hmac.new(KEY, data[:-32], hashlib.sha256).digest()


@pytest.mark.parametrize("mutate, error, message", [
    (lambda d: d[:-1], proto.ProtocolError, "bytes, expected"),
    (lambda d: _resigned(b"XX" + d[2:]), proto.ProtocolError, "bad magic"),
    (lambda d: _resigned(d[:2] + b"\x01" + d[3:]), proto.ProtocolError, "protocol version 1"),
    (lambda d: _resigned(d[:3] + b"\x02" + d[4:]), proto.ProtocolError, "packet kind 2"),
    (lambda d: d[:20] + bytes([d[20] ^ 1]) + d[21:], proto.AuthenticationError, "MAC mismatch"),
    (lambda d: d[:-1] + bytes([d[-1] ^ 0x80]), proto.AuthenticationError, "MAC mismatch"),
])
def test_malformed_and_forged_samples_are_rejected_with_a_reason(mutate, error, message):
    with pytest.raises(error, match=message):
        proto.decode_sample(mutate(proto.encode_sample(sample(1), KEY)), KEY)


def test_another_key_does_not_authenticate():
    with pytest.raises(proto.AuthenticationError):
        proto.decode_sample(proto.encode_sample(sample(1), OTHER_KEY), KEY)


def test_a_nan_with_a_valid_mac_is_still_refused():
    body = struct.pack("<2sBBQIQfHH", proto.MAGIC, proto.VERSION, proto.KIND_COMMAND, 1, 1, 0,
                       float("nan"), proto.COMMAND_ENABLE, 0)
    with pytest.raises(proto.ProtocolError, match="non-finite"):
        proto.decode_command(body + hmac.new(KEY, body, hashlib.sha256).digest(), KEY)


def test_command_must_be_finite():
    with pytest.raises(proto.ProtocolError, match="finite"):
        proto.encode_command(proto.CommandPacket(1, 0, float("nan")), KEY)


def test_seq_delta_wraps():
    assert proto.seq_delta(0, 2**32 - 1) == 1
    assert proto.seq_delta(5, 5) == 0
    assert proto.seq_delta(3, 5) == -2
    assert proto.seq_delta(5 + 2**31, 5) == -2**31


# ----------------------------------------------------------------------------- key file
def test_key_file_round_trip_and_private_mode(tmp_path):
    path = write_key_file(tmp_path / "k", KEY)
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert load_key(path) == KEY


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o644, 0o620])
def test_a_key_file_others_can_access_is_refused(tmp_path, mode):
    path = write_key_file(tmp_path / "k", KEY)
    os.chmod(path, mode)
    with pytest.raises(KeyFileError, match=f"group or others \\(mode {mode:04o}\\).*chmod 600") as info:
        load_key(path)
    assert KEY.hex() not in str(info.value)


@pytest.mark.parametrize("text, message", [
    ("abc\n", "64 hexadecimal"), (KEY.hex()[:-1] + "g\n", "non-hex"),
    (KEY.hex() + "\n" + KEY.hex() + "\n", "2 line"), ("", "0 line"),
])
def test_a_key_file_with_bad_content_is_refused(tmp_path, text, message):
    path = tmp_path / "k"
    path.write_text(text)
    path.chmod(0o600)
    with pytest.raises(KeyFileError, match=message):
        load_key(path)


def test_missing_key_file_and_no_key(tmp_path):
    with pytest.raises(KeyFileError, match="cannot read"):
        load_key(tmp_path / "absent")
    with pytest.raises(ValueError, match="32-byte pre-shared key"):
        UdpConfig()


def test_the_key_is_not_in_the_config_repr():
    assert KEY.hex() not in repr(UdpConfig(key=KEY)) and repr(KEY) not in repr(UdpConfig(key=KEY))


# ----------------------------------------------------------------------------- the driver
@pytest.fixture
def device():
    """A bare 'device' socket on loopback that the driver talks to."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    yield s
    s.close()


@pytest.fixture
def link(device):
    """An open driver with session SESSION, its hello read by the device: (driver, send, host)."""
    drv = UdpDriver(UdpConfig(device_port=device.getsockname()[1], timeout_s=1.0, key=KEY,
                              session=SESSION))
    drv.open()
    hello, host = device.recvfrom(200)
    yield drv, (lambda packet, key=KEY: device.sendto(proto.encode_sample(packet, key), host)), hello
    drv.close()


def test_the_driver_starts_its_session_with_the_drive_disabled(link):
    drv, _, hello = link
    cmd = proto.decode_command(hello, KEY)
    assert (cmd.session, cmd.seq, cmd.enabled, cmd.torque) == (SESSION, 1, False, 0.0)


def test_driver_counts_every_drop_reason(link, device):
    drv, send, _ = link
    host = drv.local_address
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    try:
        send(sample(1))
        stranger.sendto(proto.encode_sample(sample(2), KEY), host)  # right key, wrong sender
        device.sendto(b"garbage", host)                             # malformed
        send(sample(2), OTHER_KEY)                                  # unauthenticated
        send(sample(2, session=SESSION - 1))                        # an earlier host's session
        send(sample(2)); send(sample(2))                            # duplicate (or replay)
        send(sample(5))                                             # 3 and 4 lost
        send(sample(4))                                             # late
        send(sample(5 + SEQ_WINDOW + 1))                            # out of window
        send(sample(6))
        time.sleep(0.05)                 # let all datagrams arrive: the driver sees a backlog
        assert drv.read_sample().seq == 6  # it skips to the newest valid sample
    finally:
        stranger.close()
    st = drv.statistics()
    assert {k: st[k] for k in ("lost", "late", "duplicated", "malformed", "foreign",
                               "unauthenticated", "wrong_session", "out_of_window", "resyncs")} == dict(
        lost=2, late=1, duplicated=1, malformed=1, foreign=1, unauthenticated=1, wrong_session=1,
        out_of_window=1, resyncs=0)
    assert st["skipped_backlog"] == 3  # samples 1, 2 and 5 were valid but superseded
    assert "bytes" in drv.last_malformed_reason


def _stream(drv, send, seqs):
    """Send each sample and read what the driver returns for it (one datagram in flight)."""
    return [(send(sample(s)), drv.read_sample().seq)[1] for s in seqs]


@pytest.mark.parametrize("jump", [1000, 2**31, 2**31 + 1, 2**32 - 1000])
def test_one_stray_sample_far_ahead_or_behind_disturbs_nothing(link, jump):
    """The v1 failure: one sample +1000 ahead made the next 999 look late. Now the stray one is
    dropped and every real sample after it is accepted: the loop loses no period at all."""
    drv, send, _ = link
    assert _stream(drv, send, range(1, 11)) == list(range(1, 11))
    send(sample((10 + jump) % 2**32))
    assert _stream(drv, send, range(11, 31)) == list(range(11, 31))
    st = drv.statistics()
    assert (st["out_of_window"], st["resyncs"], st["late"], st["lost"]) == (1, 0, 0, 0)


@pytest.mark.parametrize("jump", [1000, 2**31, -5000])
def test_a_genuine_jump_is_followed_within_the_resync_bound(link, jump):
    """A device that really jumped (rebooted, or caught up on a long stall): after RESYNC_AFTER
    consecutive samples the driver follows it, so at most RESYNC_AFTER periods are lost."""
    drv, send, _ = link
    _stream(drv, send, range(1, 11))
    base = (10 + jump) % 2**32
    for i in range(RESYNC_AFTER - 1):
        send(sample((base + i) % 2**32))
    got = _stream(drv, send, [(base + RESYNC_AFTER - 1 + i) % 2**32 for i in range(5)])
    assert got == [(base + RESYNC_AFTER - 1 + i) % 2**32 for i in range(5)]
    assert drv.statistics()["resyncs"] == 1
    assert RESYNC_AFTER <= 5           # the bound docs/hardware.md promises


def test_a_jump_with_gaps_is_followed_too(link):
    """A device that is behind sends only its newest sample (gaps in its sequence): a jump seen
    through such a stream is followed after RESYNC_AFTER samples all the same."""
    drv, send, _ = link
    _stream(drv, send, range(1, 11))
    seqs = [5000, 5003, 5004, 5010, 5011, 5012]
    for s in seqs[:RESYNC_AFTER - 1]:
        send(sample(s))
    assert _stream(drv, send, seqs[RESYNC_AFTER - 1:]) == seqs[RESYNC_AFTER - 1:]
    assert drv.statistics()["resyncs"] == 1


def test_interleaved_strays_never_force_a_resync(link):
    """Strays that would form a run never add up to a resynchronisation while real samples are
    accepted between them."""
    drv, send, _ = link
    _stream(drv, send, range(1, 3))
    for s in range(3, 40):
        send(sample(100000 + 3 * s))            # strays that would form a run, each one
        send(sample(s))                         # followed by a real sample
        assert drv.read_sample().seq == s
    assert drv.statistics()["resyncs"] == 0


def test_a_restarted_host_picks_a_later_session(device):
    first = UdpDriver(UdpConfig(device_port=device.getsockname()[1], key=KEY))
    first.open()
    first.close()
    second = UdpDriver(UdpConfig(device_port=device.getsockname()[1], key=KEY))
    second.open()
    second.close()
    assert 0 < first.session < second.session < 2**64
    hellos = [proto.decode_command(device.recvfrom(200)[0], KEY) for _ in range(4)]
    assert [(c.session, c.seq) for c in hellos] == [(first.session, 1), (first.session, 2),
                                                    (second.session, 1), (second.session, 2)]


def test_driver_reports_a_device_that_does_not_answer(device):
    drv = UdpDriver(UdpConfig(device_port=device.getsockname()[1], timeout_s=0.05, key=KEY))
    drv.open()
    try:
        with pytest.raises(DriverError, match="not answering"):
            drv.read_sample()
    finally:
        drv.close()


def test_udp_config_errors():
    with pytest.raises(ValueError, match="device_host"):
        UdpConfig(device_host="localhost", key=KEY)
    with pytest.raises(ValueError, match="device_port"):
        UdpConfig(device_port=0, key=KEY)
    with pytest.raises(ValueError, match="session"):
        UdpConfig(key=KEY, session=0)
