"""UDP driver: the host side of the flexlink UDP device protocol (:mod:`flexlink_hw.udp_protocol`).

The device streams one sample packet per period to the address that sent it the latest command,
so the driver sends a zero-torque command as soon as it opens (that tells the device where to
stream, and keeps the device's own command watchdog fed with a harmless value).

Packet checks, each counted in :meth:`UdpDriver.statistics` and never fatal:

- ``foreign``: a datagram from any address other than the configured device address and port
  (dropped: only the configured device may move the link);
- ``malformed``: wrong size, magic, version, kind, CRC or a non-finite value (dropped);
- ``duplicated``: the same sequence number as the last accepted sample (dropped);
- ``late``: older than the last accepted sample, i.e. it arrived out of order (dropped, because
  the newer sample has already been used);
- ``lost``: gaps in the sequence numbers of accepted samples (a reordered packet therefore counts
  once as lost when it is skipped and once as late when it arrives);
- ``skipped_backlog``: valid samples passed over because a newer one was already queued (the
  host fell behind): the bridge always acts on the newest sample.

:meth:`UdpDriver.read_sample` blocks until the next accepted sample, at most ``timeout_s``; the
device's sampling is what paces the bridge loop (``self_paced = True``). No sample within the
timeout raises :class:`~flexlink_ros.driver.DriverError` saying the device is not answering.
"""
from __future__ import annotations

import ipaddress
import math
import select
import socket
import threading
import time
from dataclasses import dataclass

from flexlink_ros.driver import Driver, DriverError, RawSample
from . import udp_protocol as proto

__all__ = ["UdpConfig", "UdpDriver"]


@dataclass(frozen=True)
class UdpConfig:
    """Addresses and timeouts of the UDP link.

    Parameters
    ----------
    device_host, device_port : str, int
        The device's address; only packets from exactly this address and port are accepted, and
        commands go there.
    local_host, local_port : str, int
        Where the host socket binds (port 0: any free port; the device answers to the sender).
    timeout_s : float
        How long :meth:`UdpDriver.read_sample` waits for a sample before reporting the device as
        not answering.
    """

    device_host: str = "127.0.0.1"
    device_port: int = 47000
    local_host: str = "127.0.0.1"
    local_port: int = 0
    timeout_s: float = 0.1

    def __post_init__(self):
        for name in ("device_host", "local_host"):
            try:
                ipaddress.IPv4Address(getattr(self, name))
            except ValueError:
                raise ValueError(f"{name} must be a numeric IPv4 address such as 127.0.0.1, "
                                 f"got {getattr(self, name)!r}") from None
        if not 1 <= int(self.device_port) <= 65535:
            raise ValueError(f"device_port must be in [1, 65535], got {self.device_port!r}")
        if not 0 <= int(self.local_port) <= 65535:
            raise ValueError(f"local_port must be in [0, 65535] (0 = any free port), got {self.local_port!r}")
        if not (math.isfinite(self.timeout_s) and 0.0 < self.timeout_s <= 10.0):
            raise ValueError(f"timeout_s must be in (0, 10] s, got {self.timeout_s!r}")


class UdpDriver(Driver):
    """Host side of the UDP device protocol. Thread-safe for one reader plus writers."""

    self_paced = True

    def __init__(self, config: UdpConfig = UdpConfig()):
        self.config = config
        self.name = f"udp {config.device_host}:{config.device_port}"
        self._device = (config.device_host, int(config.device_port))
        self._sock: socket.socket | None = None
        self._send_lock = threading.Lock()
        self._cmd_seq = 0
        self._last_seq: int | None = None
        self._stats = dict(samples=0, lost=0, late=0, duplicated=0, malformed=0, foreign=0,
                           commands_sent=0, send_errors=0, timeouts=0, skipped_backlog=0)
        self.last_malformed_reason = ""
        self.last_sample: proto.SamplePacket | None = None

    # -- Driver interface ---------------------------------------------------------------------
    def open(self) -> None:
        if self._sock is not None:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.config.local_host, int(self.config.local_port)))
        except OSError as exc:
            sock.close()
            raise DriverError(f"cannot bind UDP socket to {self.config.local_host}:"
                              f"{self.config.local_port}: {exc}") from exc
        self._sock = sock
        # Tell the device where to stream, drive disabled: a command nobody can object to.
        self.write_torque(0.0, enable=False)

    @property
    def local_address(self) -> tuple[str, int]:
        if self._sock is None:
            raise DriverError("UDP driver is not open")
        return self._sock.getsockname()

    def read_sample(self) -> RawSample:
        sock = self._require_open()
        deadline = time.monotonic() + self.config.timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                self._stats["timeouts"] += 1
                raise DriverError(
                    f"device {self._device[0]}:{self._device[1]} not answering: no valid sample "
                    f"for {self.config.timeout_s * 1e3:.0f} ms ({self._stats['samples']} samples so "
                    f"far, {self._stats['malformed']} malformed, {self._stats['foreign']} from other "
                    f"addresses). Check that the device (or `udp_emulator`) runs and streams to this host.")
            ready, _, _ = select.select([sock], [], [], remaining)
            if not ready:
                continue
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                continue
            except ConnectionRefusedError:
                # ICMP port unreachable from an earlier send: the device port is closed.
                continue
            except OSError as exc:
                raise DriverError(f"UDP receive failed: {exc}") from exc
            if (addr[0], addr[1]) != self._device:
                self._stats["foreign"] += 1
                continue
            try:
                packet = proto.decode_sample(data)
            except proto.ProtocolError as exc:
                self._stats["malformed"] += 1
                self.last_malformed_reason = str(exc)
                continue
            if self._last_seq is not None:
                delta = proto.seq_delta(packet.seq, self._last_seq)
                if delta == 0:
                    self._stats["duplicated"] += 1
                    continue
                if delta < 0:
                    self._stats["late"] += 1
                    continue
                self._stats["lost"] += delta - 1
            self._last_seq = packet.seq
            self._stats["samples"] += 1
            self.last_sample = packet
            if select.select([sock], [], [], 0.0)[0]:
                # More datagrams queued: the host fell behind (a starved process). Acting on old
                # samples would delay every safety decision by the backlog, so skip to the
                # newest one; the skipped samples are counted, not silently lost.
                self._stats["skipped_backlog"] += 1
                deadline = time.monotonic() + self.config.timeout_s
                continue
            return RawSample(time_s=packet.device_time_us * 1e-6,
                             encoder_count=packet.encoder_count,
                             strain_volts=packet.strain_volts,
                             status=packet.status,
                             fault=_status_fault(packet.status),
                             seq=packet.seq)

    def write_torque(self, torque_nm: float, enable: bool = True) -> None:
        """Send a torque [N m]; ``enable=False`` keeps the drive disabled (no torque at all)."""
        sock = self._require_open()
        with self._send_lock:
            self._cmd_seq = (self._cmd_seq + 1) % (1 << 32)
            try:
                data = proto.encode_command(proto.CommandPacket(
                    self._cmd_seq, time.monotonic_ns() // 1000, float(torque_nm),
                    proto.COMMAND_ENABLE if enable else 0))
            except proto.ProtocolError as exc:
                raise DriverError(f"refusing to send torque {torque_nm!r}: {exc}") from exc
            try:
                sock.sendto(data, self._device)
            except OSError as exc:
                # ECONNREFUSED after an ICMP error, or no route: count, report to the caller.
                self._stats["send_errors"] += 1
                raise DriverError(f"UDP send to {self._device[0]}:{self._device[1]} failed: {exc}") from exc
            self._stats["commands_sent"] += 1

    def close(self) -> None:
        if self._sock is None:
            return
        try:
            self.write_torque(0.0, enable=False)
        except DriverError:
            pass
        self._sock.close()
        self._sock = None

    def statistics(self) -> dict:
        return dict(self._stats)

    # -- helpers ------------------------------------------------------------------------------
    def _require_open(self) -> socket.socket:
        if self._sock is None:
            raise DriverError("UDP driver is not open (call open() first)")
        return self._sock


def _status_fault(status: int) -> str:
    problems = []
    if status & proto.STATUS_DRIVE_FAULT:
        problems.append("drive fault")
    if status & proto.STATUS_ENCODER_ERROR:
        problems.append("encoder error")
    return ", ".join(problems)
