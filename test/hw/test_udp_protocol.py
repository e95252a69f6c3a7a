"""Protocol v3: the codec, the key file, and the UDP driver's checks over real loopback sockets.

The "device" here is a bare socket in the test that answers the driver's hello and sends
packets the test builds, so the handshake, every drop reason, the strictly-forward windows and
the restart detection are driven one datagram at a time and the driver's answer is read back
from what it returns and what it sends.
"""
import hashlib
import hmac
import os
import socket
import struct

import pytest

from flexlink_hw import udp_protocol as proto
from flexlink_plant.driver import DriverError
from flexlink_hw.key_file import KeyFileError, load_key, write_key_file
from flexlink_hw.udp_driver import UdpConfig, UdpDriver

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
SK = bytes(range(100, 132))      # a session key for the codec tests
SESSION = 3


def sample(seq, session=SESSION, count=7, volts=0.25, t_us=None, ack=1):
    return proto.SamplePacket(seq=seq, device_time_us=1000 * seq if t_us is None else t_us,
                              encoder_count=count, strain_volts=volts,
                              status=proto.STATUS_DRIVE_ENABLED, last_command_seq=ack,
                              applied_torque=0.5, session=session)


def test_packet_round_trips_and_sizes():
    data = proto.encode_sample(sample(42, count=-3), SK)
    assert len(data) == proto.SAMPLE_SIZE == 56
    back = proto.decode_sample(data, SK)
    assert back.seq == 42 and back.encoder_count == 2**32 - 3   # raw u32 counter register
    assert back.session == SESSION
    assert back.strain_volts == pytest.approx(0.25) and back.applied_torque == pytest.approx(0.5)
    cmd = proto.decode_command(proto.encode_command(
        proto.CommandPacket(9, 123, -1.5, 0, SESSION), SK), SK)
    assert (cmd.seq, cmd.host_time_us, cmd.torque, cmd.enabled, cmd.session) == (9, 123, -1.5, False, SESSION)
    hello = proto.Hello(bytes(range(16)))
    assert proto.decode_hello(proto.encode_hello(hello, KEY), KEY) == hello
    ch = proto.Challenge(bytes(16), 5, bytes(range(16)), 7.5, 100000)
    assert proto.decode_challenge(proto.encode_challenge(ch, KEY), KEY) == ch
    assert (proto.COMMAND_SIZE, proto.HELLO_SIZE, proto.CHALLENGE_SIZE) == (44, 40, 64)


def test_the_mac_is_truncated_hmac_sha256_of_everything_before_it():
    data = proto.encode_command(proto.CommandPacket(1, 2, 0.25, proto.COMMAND_ENABLE, 3), SK)
    assert data[-16:] == hmac.new(SK, data[:-16], hashlib.sha256).digest()[:16]


def test_the_session_key_binds_both_nonces_and_the_session_number():
    boot, host = bytes(range(16)), bytes(range(16, 32))
    ref = hmac.new(KEY, b"flexlink v3 session key" + boot + struct.pack("<I", 2) + host,
                   hashlib.sha256).digest()
    assert proto.session_key(KEY, boot, 2, host) == ref
    others = {proto.session_key(KEY, bytes(16), 2, host), proto.session_key(KEY, boot, 3, host),
              proto.session_key(KEY, boot, 2, bytes(16)), proto.session_key(OTHER_KEY, boot, 2, host)}
    assert ref not in others and len(others) == 4


def _resigned(data: bytes) -> bytes:
    return data[:-16] + hmac.new(SK, data[:-16], hashlib.sha256).digest()[:16]


@pytest.mark.parametrize("mutate, error, message", [
    (lambda d: d[:-1], proto.ProtocolError, "bytes, expected"),
    (lambda d: _resigned(b"XX" + d[2:]), proto.ProtocolError, "bad magic"),
    (lambda d: _resigned(d[:2] + b"\x02" + d[3:]), proto.ProtocolError, "protocol version 2"),
    (lambda d: _resigned(d[:3] + b"\x02" + d[4:]), proto.ProtocolError, "packet kind 2"),
    (lambda d: d[:20] + bytes([d[20] ^ 1]) + d[21:], proto.AuthenticationError, "MAC mismatch"),
    (lambda d: d[:-1] + bytes([d[-1] ^ 0x80]), proto.AuthenticationError, "MAC mismatch"),
])
def test_malformed_and_forged_samples_are_rejected_with_a_reason(mutate, error, message):
    with pytest.raises(error, match=message):
        proto.decode_sample(mutate(proto.encode_sample(sample(1), SK)), SK)


def test_another_key_does_not_authenticate():
    with pytest.raises(proto.AuthenticationError):
        proto.decode_sample(proto.encode_sample(sample(1), OTHER_KEY), SK)
    with pytest.raises(proto.AuthenticationError):
        proto.decode_hello(proto.encode_hello(proto.Hello(bytes(16)), OTHER_KEY), KEY)


def test_a_nan_with_a_valid_mac_is_still_refused():
    body = struct.pack("<2sBBIIQfHH", proto.MAGIC, proto.VERSION, proto.KIND_COMMAND, 1, 1, 0,
                       float("nan"), proto.COMMAND_ENABLE, 0)
    with pytest.raises(proto.ProtocolError, match="non-finite"):
        proto.decode_command(body + hmac.new(SK, body, hashlib.sha256).digest()[:16], SK)


def test_command_must_be_finite():
    with pytest.raises(proto.ProtocolError, match="finite"):
        proto.encode_command(proto.CommandPacket(1, 0, float("nan")), SK)


def test_seq_delta_wraps_and_2_31_is_not_forward():
    assert proto.seq_delta(0, 2**32 - 1) == 1
    assert proto.seq_delta(5, 5) == 0
    assert proto.seq_delta(3, 5) == -2
    assert proto.seq_delta(5 + 2**31, 5) == -2**31
    assert proto.is_forward(5 + 2**31 - 1, 5) and not proto.is_forward(5 + 2**31, 5)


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
class BareDevice:
    """The device end of the link, packet by packet: a socket, a boot nonce and session keys."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.port = self.sock.getsockname()[1]
        self.boot_nonce = os.urandom(16)
        self.host = None
        self.number, self.key = 0, None

    def answer_hello(self, number=None):
        """Read the driver's hello, answer it with a challenge opening session ``number``."""
        data, self.host = self.sock.recvfrom(200)
        while len(data) != proto.HELLO_SIZE:          # commands of the session before it
            data, self.host = self.sock.recvfrom(200)
        hello = proto.decode_hello(data, KEY)
        self.number = SESSION if number is None else number
        self.key = proto.session_key(KEY, self.boot_nonce, self.number, hello.host_nonce)
        self.sock.sendto(proto.encode_challenge(proto.Challenge(
            self.boot_nonce, self.number, hello.host_nonce), KEY), self.host)
        return hello

    def send(self, packet, key=None):
        self.sock.sendto(proto.encode_sample(packet, key or self.key), self.host)

    def command(self):
        return proto.decode_command(self.sock.recvfrom(200)[0], self.key)

    def close(self):
        self.sock.close()


@pytest.fixture
def device():
    d = BareDevice()
    yield d
    d.close()


@pytest.fixture
def link(device):
    """An open driver whose hello the device answered (session SESSION): (driver, send)."""
    drv = UdpDriver(UdpConfig(device_port=device.port, timeout_s=1.0, rehandshake_after_s=1.0,
                              key=KEY))
    drv.open()
    device.answer_hello()
    yield drv, device.send
    drv.close()


def _stream(drv, send, seqs, t_us=None):
    """Send each sample and read what the driver returns for it (one datagram in flight)."""
    return [(send(sample(s, t_us=t_us)), drv.read_sample().seq)[1] for s in seqs]


def test_the_handshake_opens_the_session_with_the_drive_disabled(link, device):
    drv, send = link
    send(sample(1))
    assert drv.read_sample().seq == 1          # the challenge was taken on the way
    first = device.command()                   # MAC'd with the session key (else it raises)
    assert (first.session, first.seq, first.enabled, first.torque) == (SESSION, 1, False, 0.0)
    assert drv.session.number == SESSION and drv.device_torque_limit == proto.DEVICE_TORQUE_LIMIT_NM
    drv.write_torque(0.5)
    assert (device.command().seq, drv.statistics()["handshakes"]) == (2, 1)


def test_driver_counts_every_drop_reason(link, device):
    drv, send = link
    host = drv.local_address
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    try:
        send(sample(1))
        assert drv.read_sample().seq == 1
        stranger.sendto(proto.encode_sample(sample(2), device.key), host)  # right key, wrong sender
        device.sock.sendto(b"garbage", host)                        # malformed
        send(sample(2), OTHER_KEY)                                  # unauthenticated
        send(sample(2, session=SESSION + 1))                        # another session
        send(sample(2)); send(sample(2))                            # duplicate (or replay)
        send(sample(5))                                             # 3 and 4 lost
        send(sample(4))                                             # behind
        send(sample(6, t_us=5000))                                  # device time not later
        send(sample(6, ack=0))                                      # acknowledgement went back
        send(sample(6, ack=99))                                     # a command never sent
        send(sample(6))
        # The driver skips to the newest valid sample: every datagram above is queued by the
        # time it reads (all sent before this read), so it sees a backlog.
        assert drv.read_sample().seq == 6
    finally:
        stranger.close()
    st = drv.statistics()
    assert {k: st[k] for k in ("lost", "behind", "duplicated", "malformed", "foreign",
                               "unauthenticated", "wrong_session", "time_behind",
                               "ack_invalid")} == dict(
        lost=2, behind=1, duplicated=1, malformed=1, foreign=1, unauthenticated=1,
        wrong_session=1, time_behind=1, ack_invalid=2)
    assert st["skipped_backlog"] == 2  # samples 2 and 5 were valid but superseded
    assert "bytes" in drv.last_malformed_reason


def test_replayed_samples_of_the_session_are_never_accepted(link):
    """Issue 32, attack 1 in lock-step: three captured samples sent back to back, then more at
    the device's rate. v2 resynchronised on them; v3 drops every one, and the live samples after
    them are still accepted."""
    drv, send = link
    assert _stream(drv, send, range(1, 301)) == list(range(1, 301))
    for s in (10, 11, 12, *range(13, 60)):
        send(sample(s))
    assert _stream(drv, send, range(301, 311)) == list(range(301, 311))
    assert drv.statistics()["behind"] == 50 and drv.statistics()["samples"] == 310


@pytest.mark.parametrize("jump", [1000, 2**31 - 1])
def test_a_forward_jump_is_followed_at_once(link, jump):
    """Authenticated under the session key, only the device can have sent it: no periods lost."""
    drv, send = link
    _stream(drv, send, range(1, 11))
    after = [(10 + jump + i) % 2**32 for i in range(5)]
    assert _stream(drv, send, after, t_us=None) == after
    assert drv.statistics()["lost"] == jump - 1


@pytest.mark.parametrize("jump", [2**31, 2**31 + 1, 2**32 - 1000])
def test_a_jump_of_2_31_or_more_is_behind_and_dropped(link, jump):
    drv, send = link
    _stream(drv, send, range(1, 11))
    send(sample((10 + jump) % 2**32, t_us=10_000_000))
    assert _stream(drv, send, range(11, 21)) == list(range(11, 21))
    assert drv.statistics()["behind"] == 1


def test_a_device_restart_is_detected_by_its_new_boot_nonce(link, device):
    drv, send = link
    _stream(drv, send, range(1, 5))
    # The device restarts: it forgets the session and answers the driver's next hello, sent
    # once nothing was heard for the driver's timeout, with a new boot nonce.
    device.boot_nonce = os.urandom(16)
    with pytest.raises(DriverError, match="not answering"):
        drv.read_sample()
    assert not drv.restart_reason
    device.answer_hello(number=1)
    device.send(sample(1, session=1, t_us=1000))
    assert drv.read_sample().seq == 1
    assert "device restarted" in drv.restart_reason and drv.statistics()["restarts"] == 1
    assert drv.acknowledge_restart().startswith("device restarted") and not drv.restart_reason


def test_a_new_session_of_the_same_boot_is_not_a_restart(link, device):
    drv, send = link
    _stream(drv, send, range(1, 5))
    with pytest.raises(DriverError, match="not answering"):
        drv.read_sample()
    device.answer_hello(number=SESSION + 1)
    send(sample(1, session=SESSION + 1, t_us=9_000_000))
    assert drv.read_sample().seq == 1 and not drv.restart_reason
    assert drv.statistics()["handshakes"] == 2


def test_a_replayed_challenge_is_ignored(link, device):
    drv, send = link
    old = proto.encode_challenge(proto.Challenge(os.urandom(16), 9, os.urandom(16)), KEY)
    device.sock.sendto(old, device.host)
    send(sample(1))
    assert drv.read_sample().seq == 1
    assert drv.statistics()["stale_challenge"] == 1 and drv.session.number == SESSION


def test_the_silence_is_measured_on_the_device_clock(link):
    drv, send = link
    send(sample(1, t_us=1_000_000))
    drv.read_sample()
    send(sample(2, t_us=1_650_000))      # 0.65 s of device time without a sample
    assert drv.read_sample().silence_s == pytest.approx(0.65)


def test_driver_reports_a_device_that_does_not_answer(device):
    drv = UdpDriver(UdpConfig(device_port=device.port, timeout_s=0.05, key=KEY))
    drv.open()
    try:
        with pytest.raises(DriverError, match="not answering.*no handshake yet"):
            drv.read_sample()
        drv.write_torque(1.0)            # no session: nothing can be sent, nothing fails
        assert drv.statistics()["commands_unsent"] == 1
    finally:
        drv.close()


def test_udp_config_errors():
    with pytest.raises(ValueError, match="device_host"):
        UdpConfig(device_host="localhost", key=KEY)
    with pytest.raises(ValueError, match="device_port"):
        UdpConfig(device_port=0, key=KEY)
