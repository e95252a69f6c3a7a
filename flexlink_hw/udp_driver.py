"""UDP driver: the host side of the flexlink UDP device protocol v2 (:mod:`flexlink_hw.udp_protocol`).

At :meth:`UdpDriver.open` the host picks its **session** (the wall clock in microseconds, so a
restarted host has a larger one than any before it) and sends a zero-torque command with the
drive disabled: the device switches to the new session, restarts its command sequence, and
streams samples that echo the session to its configured host. Every packet is authenticated with
HMAC-SHA256 under the pre-shared key (``UdpConfig.key``, read from the key file; it is never
printed).

Packet checks, each counted in :meth:`UdpDriver.statistics` (``driver.*`` on the bridge's
diagnostics) and never fatal:

- ``foreign``: a datagram from any address other than the configured device address and port;
- ``malformed``: wrong size, magic, version or kind, or a non-finite value;
- ``unauthenticated``: the MAC does not match the key (forged, corrupted, another key);
- ``wrong_session``: authenticated, but for another host session (a sample sent before the device
  saw this host's first command, or a replay from an earlier run);
- ``duplicated``: the sequence number of the last accepted sample (a network duplicate or a
  replay);
- ``late``: up to ``SEQ_WINDOW`` behind the last accepted sample (reordered or replayed): dropped,
  the newer sample has been used;
- ``out_of_window``: more than ``SEQ_WINDOW`` ahead of or behind the last accepted sample: dropped,
  so one stray sample far ahead cannot make the real ones look late;
- ``resyncs``: ``RESYNC_AFTER`` consecutive out-of-window samples, each 1..``SEQ_WINDOW`` ahead
  of the one before, and nothing accepted in between (the device rebooted, or caught up on a long stall of
  its own): the driver follows them. The loop then misses at most ``RESYNC_AFTER`` periods;
- ``lost``: gaps in the sequence numbers of accepted samples;
- ``skipped_backlog``: valid samples passed over because a newer one was already queued (the
  host fell behind): the bridge always acts on the newest sample.

:meth:`UdpDriver.read_sample` blocks until the next accepted sample, at most ``timeout_s``; the
device's sampling is what paces the bridge loop (``self_paced = True``). No sample within the
timeout raises :class:`~flexlink_plant.driver.DriverError` saying the device is not answering.
"""
from __future__ import annotations

import ipaddress
import math
import select
import socket
import threading
import time
from dataclasses import dataclass, field

from flexlink_plant.driver import Driver, DriverError, RawSample
from . import udp_protocol as proto

__all__ = ["UdpConfig", "UdpDriver", "SEQ_WINDOW", "RESYNC_AFTER"]

#: Largest sequence distance [samples] from the last accepted sample that is judged normally
#: (accepted ahead, ``late`` behind); beyond it a sample is ``out_of_window``.
SEQ_WINDOW = 256
#: Consecutive out-of-window samples, each 1..SEQ_WINDOW ahead of the one before, that make the
#: driver resynchronise on them (the bound on how many periods one jump of the device can cost).
#: Not "+1 each": a device that falls behind (the emulator on a loaded host) sends only its
#: newest sample, so its own sequence has gaps.
RESYNC_AFTER = 3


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
    key : bytes
        The 32-byte pre-shared key (:func:`flexlink_hw.key_file.load_key`); not shown in repr.
    session : int or None
        The host session (u64, > 0); None: the wall clock in microseconds at :meth:`UdpDriver.open`.
    """

    device_host: str = "127.0.0.1"
    device_port: int = 47000
    local_host: str = "127.0.0.1"
    local_port: int = 0
    timeout_s: float = 0.1
    key: bytes = field(default=b"", repr=False)
    session: int | None = None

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
        if not isinstance(self.key, bytes) or len(self.key) != proto.KEY_SIZE:
            raise ValueError(f"key must be the {proto.KEY_SIZE}-byte pre-shared key from the key "
                             f"file (protocol v2 authenticates every packet)")
        if self.session is not None and not 0 < int(self.session) < 1 << 64:
            raise ValueError(f"session must be in [1, 2**64), got {self.session!r}")


class UdpDriver(Driver):
    """Host side of the UDP device protocol. Thread-safe for one reader plus writers."""

    self_paced = True

    def __init__(self, config: UdpConfig):
        self.config = config
        self.name = f"udp {config.device_host}:{config.device_port}"
        self._device = (config.device_host, int(config.device_port))
        self._sock: socket.socket | None = None
        self._send_lock = threading.Lock()
        self._key = config.key
        self._cmd_seq = 0
        self.session = 0
        self._last_seq: int | None = None
        self._candidate: tuple[int, int] | None = None   # (seq, run length) of out-of-window samples
        self._stats = dict(samples=0, lost=0, late=0, duplicated=0, malformed=0, foreign=0,
                           unauthenticated=0, wrong_session=0, out_of_window=0, resyncs=0,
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
        self.session = (int(self.config.session) if self.config.session is not None
                        else time.time_ns() // 1000)
        self._cmd_seq, self._last_seq, self._candidate = 0, None, None
        # Start the session, drive disabled: a command nobody can object to.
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
                packet = proto.decode_sample(data, self._key)
            except proto.AuthenticationError:
                self._stats["unauthenticated"] += 1
                continue
            except proto.ProtocolError as exc:
                self._stats["malformed"] += 1
                self.last_malformed_reason = str(exc)
                continue
            if packet.session != self.session:
                self._stats["wrong_session"] += 1
                continue
            if not self._in_sequence(packet.seq):
                continue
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

    def _in_sequence(self, seq: int) -> bool:
        """Apply the sequence window and the resynchronisation rule; count what is dropped."""
        if self._last_seq is None:
            return True
        delta = proto.seq_delta(seq, self._last_seq)
        if 0 < delta <= SEQ_WINDOW:
            self._stats["lost"] += delta - 1
            self._candidate = None
            return True
        if delta == 0:
            self._stats["duplicated"] += 1
            return False
        if -SEQ_WINDOW <= delta < 0:
            self._stats["late"] += 1
            return False
        self._stats["out_of_window"] += 1
        run = 1
        if (self._candidate is not None
                and 0 < proto.seq_delta(seq, self._candidate[0]) <= SEQ_WINDOW):
            run = self._candidate[1] + 1
        if run < RESYNC_AFTER:
            self._candidate = (seq, run)
            return False
        self._candidate = None
        self._stats["resyncs"] += 1
        return True

    def write_torque(self, torque_nm: float, enable: bool = True) -> None:
        """Send a torque [N m]; ``enable=False`` keeps the drive disabled (no torque at all)."""
        sock = self._require_open()
        with self._send_lock:
            self._cmd_seq = (self._cmd_seq + 1) % (1 << 32)
            try:
                data = proto.encode_command(proto.CommandPacket(
                    self._cmd_seq, time.monotonic_ns() // 1000, float(torque_nm),
                    proto.COMMAND_ENABLE if enable else 0, self.session), self._key)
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
