"""The UDP protocol codec and the UDP driver's packet checks, over real loopback sockets."""
import socket
import time
import struct
import zlib

import pytest

from flexlink_hw import udp_protocol as proto
from flexlink_ros.driver import DriverError
from flexlink_hw.udp_driver import UdpConfig, UdpDriver


def sample(seq, count=7, volts=0.25):
    return proto.SamplePacket(seq=seq, device_time_us=1000 * seq, encoder_count=count,
                              strain_volts=volts, status=proto.STATUS_DRIVE_ENABLED,
                              last_command_seq=3, applied_torque=0.5)


def test_sample_and_command_round_trip():
    data = proto.encode_sample(sample(42, count=-3))
    assert len(data) == proto.SAMPLE_SIZE == 40
    back = proto.decode_sample(data)
    assert back.seq == 42 and back.encoder_count == 2**32 - 3   # raw u32 counter register
    assert back.strain_volts == pytest.approx(0.25) and back.applied_torque == pytest.approx(0.5)
    cmd = proto.decode_command(proto.encode_command(proto.CommandPacket(9, 123, -1.5, 0)))
    assert (cmd.seq, cmd.host_time_us, cmd.torque, cmd.enabled) == (9, 123, -1.5, False)
    assert proto.COMMAND_SIZE == 28


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d[:-1], "bytes, expected"),
    (lambda d: d[:10] + bytes([d[10] ^ 1]) + d[11:], "CRC mismatch"),
    (lambda d: b"XX" + d[2:-4] + struct.pack("<I", zlib.crc32(b"XX" + d[2:-4])), "bad magic"),
    (lambda d: d[:2] + b"\x07" + d[3:-4] + struct.pack("<I", zlib.crc32(d[:2] + b"\x07" + d[3:-4])),
     "protocol version 7"),
])
def test_malformed_samples_are_rejected_with_a_reason(mutate, message):
    with pytest.raises(proto.ProtocolError, match=message):
        proto.decode_sample(mutate(proto.encode_sample(sample(1))))


def test_command_must_be_finite():
    with pytest.raises(proto.ProtocolError, match="finite"):
        proto.encode_command(proto.CommandPacket(1, 0, float("nan")))


def test_seq_delta_wraps():
    assert proto.seq_delta(0, 2**32 - 1) == 1
    assert proto.seq_delta(5, 5) == 0
    assert proto.seq_delta(3, 5) == -2


@pytest.fixture
def device():
    """A bare 'device' socket on loopback that the driver talks to."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    yield s
    s.close()


def test_driver_counts_lost_late_duplicated_malformed_and_foreign(device):
    drv = UdpDriver(UdpConfig(device_port=device.getsockname()[1], timeout_s=0.5))
    drv.open()
    try:
        hello, host = device.recvfrom(100)      # the driver announces itself, drive disabled
        assert not proto.decode_command(hello).enabled
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind(("127.0.0.1", 0))
        send = lambda seq: device.sendto(proto.encode_sample(sample(seq)), host)
        send(1)
        stranger.sendto(proto.encode_sample(sample(2)), host)    # right format, wrong sender
        device.sendto(b"garbage", host)                           # malformed
        send(2); send(2)                                          # duplicate
        send(5)                                                   # 3 and 4 lost
        send(4)                                                   # late (out of order)
        send(6)
        time.sleep(0.05)                 # let all datagrams arrive: the driver sees a backlog
        assert drv.read_sample().seq == 6  # it skips to the newest valid sample
        st = drv.statistics()
        assert (st["lost"], st["late"], st["duplicated"], st["malformed"], st["foreign"]) == (2, 1, 1, 1, 1)
        assert st["skipped_backlog"] == 3  # samples 1, 2 and 5 were valid but superseded
        assert "bytes" in drv.last_malformed_reason
        stranger.close()
    finally:
        drv.close()
    last = proto.decode_command(device.recvfrom(100)[0])
    assert last.torque == 0.0 and not last.enabled            # close() disables the drive


def test_driver_reports_a_device_that_does_not_answer(device):
    drv = UdpDriver(UdpConfig(device_port=device.getsockname()[1], timeout_s=0.05))
    drv.open()
    try:
        with pytest.raises(DriverError, match="not answering"):
            drv.read_sample()
    finally:
        drv.close()


def test_udp_config_errors():
    with pytest.raises(ValueError, match="device_host"):
        UdpConfig(device_host="localhost")
    with pytest.raises(ValueError, match="device_port"):
        UdpConfig(device_port=0)
