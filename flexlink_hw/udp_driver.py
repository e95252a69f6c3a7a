"""UDP driver: the host side of the flexlink UDP device protocol v3 (:mod:`flexlink_hw.udp_protocol`).

**Handshake.** The driver sends a *hello* with a fresh random host nonce (at :meth:`UdpDriver.open`,
again every ``timeout_s`` while it has no session, and once its session has been silent for
``rehandshake_after_s``); the
device answers with a *challenge* carrying its per-boot random nonce and a session number. Both
sides derive the session key (:func:`~flexlink_hw.udp_protocol.session_key`), and the driver sends
the session's first command (seq 1, drive disabled, zero torque). Commands and samples are MAC'd
with the session key, so nothing recorded in another session or boot is accepted. The pre-shared
key (``UdpConfig.key``, from the key file) only signs hellos and challenges; it is never printed.

**Restart detection.** A challenge with another boot nonce than the session's means the device
restarted: its encoder counter, clock and sequence started again. The driver then sets
:attr:`UdpDriver.restart_reason` (kept until :meth:`UdpDriver.acknowledge_restart`) and counts it
in ``restarts``; the bridge latches a stop on it until the operator re-homes the link.

**Windows: strictly forward within a session.** A sample is accepted only if its seq is ahead of
the last accepted one (``(seq - last) mod 2**32`` in [1, 2**31 - 1]; exactly 2**31 is behind), its
``device_time_us`` is later, and its ``last_command_seq`` is neither behind the last accepted
sample's nor ahead of the last command sent. A forward jump of any size is followed at once: it
is authenticated under this session's key, so only the device can have sent it. There is no
resynchronisation backwards.

Packet checks, each counted in :meth:`UdpDriver.statistics` (``driver.*`` on the bridge's
diagnostics) and never fatal:

- ``foreign``: a datagram from any address other than the configured device address and port;
- ``malformed``: wrong size, magic, version or kind, or a non-finite value;
- ``unauthenticated``: the MAC does not match (forged, corrupted, another key);
- ``wrong_session``: a sample of another session than the driver's (a replay from an earlier
  session, or samples still in flight from before a new handshake);
- ``stale_challenge``: an authenticated challenge that does not answer the latest hello;
- ``duplicated``: the seq of the last accepted sample; ``behind``: an older one (late, reordered
  or replayed); ``time_behind``: device time not later; ``ack_invalid``: ``last_command_seq``
  behind or ahead: all dropped;
- ``lost``: gaps in the sequence numbers of accepted samples;
- ``skipped_backlog``: valid samples passed over because a newer one was already queued (the
  host fell behind): the bridge always acts on the newest sample;
- ``hellos``, ``handshakes``, ``restarts``; ``commands_unsent``: torques written while there was
  no session (nothing can reach the device; it holds its drive disabled).

:meth:`UdpDriver.read_sample` blocks until the next accepted sample, at most ``timeout_s``; the
device's sampling is what paces the bridge loop (``self_paced = True``). No sample within the
timeout raises :class:`~flexlink_plant.driver.DriverError` saying the device is not answering.
Each sample reports ``silence_s``: the device-clock time since the previous accepted sample (the
bridge latches a silence longer than ``device_silence_latch`` on it, however short its own
ticks), and ``applied_torque``, the torque the device reports applying.
"""
from __future__ import annotations

import ipaddress
import math
import secrets
import select
import socket
import threading
import time
from dataclasses import dataclass, field

from flexlink_plant.driver import Driver, DriverError, RawSample
from . import udp_protocol as proto

__all__ = ["UdpConfig", "UdpDriver"]

#: Hellos whose challenge is still taken (the newest ones).
_OUTSTANDING_HELLOS = 8


@dataclass(frozen=True)
class UdpConfig:
    """Addresses and timeouts of the UDP link.

    Parameters
    ----------
    device_host, device_port : str, int
        The device's address; only packets from exactly this address and port are accepted, and
        commands and hellos go there.
    local_host, local_port : str, int
        Where the host socket binds (port 0: any free port; the device answers to the sender).
    timeout_s : float
        How long :meth:`UdpDriver.read_sample` waits for a sample before reporting the device as
        not answering; also the hello interval while there is no session.
    key : bytes
        The 32-byte pre-shared key (:func:`flexlink_hw.key_file.load_key`); not shown in repr.
    rehandshake_after_s : float
        With a session, how long without an accepted sample before the driver asks the device
        for a new one (a restarted device has none; its challenge then shows the restart).
        Shorter silences keep the session: a stall of either process on a loaded machine
        (100-500 ms seen at load 18) must not cost a handshake. The bridge's stop latches after
        ``device_silence_latch`` (0.5 s) of silence anyway.
    """

    device_host: str = "127.0.0.1"
    device_port: int = 47000
    local_host: str = "127.0.0.1"
    local_port: int = 0
    timeout_s: float = 0.1
    key: bytes = field(default=b"", repr=False)
    rehandshake_after_s: float = 0.5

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
        if not (math.isfinite(self.rehandshake_after_s) and self.rehandshake_after_s >= self.timeout_s):
            raise ValueError(f"rehandshake_after_s must be >= timeout_s ({self.timeout_s} s), got "
                             f"{self.rehandshake_after_s!r}")
        if not isinstance(self.key, bytes) or len(self.key) != proto.KEY_SIZE:
            raise ValueError(f"key must be the {proto.KEY_SIZE}-byte pre-shared key from the key "
                             f"file (protocol v3 authenticates every packet)")


@dataclass(frozen=True)
class HostSession:
    """What the driver holds of one session: its number, key, and the device's boot nonce and
    limits from the challenge."""

    number: int
    key: bytes = field(repr=False)
    boot_nonce: bytes
    device_torque_limit: float
    device_timeout_us: int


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
        self.session: HostSession | None = None
        self._nonces: list[bytes] = []            # hellos not answered yet, newest last
        self._hello_interval = config.timeout_s
        self._hello_at = -math.inf
        self._boot_nonce: bytes | None = None      # of the device boot the driver has known
        self.restart_reason = ""
        self._last_seq: int | None = None          # window state of the current session
        self._last_time_us = 0
        self._last_ack = 0
        self._silence_ref_us: int | None = None    # device time of the last accepted sample (this boot)
        self._silence_s = 0.0                      # largest device-clock gap since the last return
        self._last_accepted_at = -math.inf         # host steady time of the last accepted sample
        self._stats = dict(samples=0, lost=0, duplicated=0, behind=0, time_behind=0,
                           ack_invalid=0, malformed=0, foreign=0, unauthenticated=0,
                           wrong_session=0, stale_challenge=0, hellos=0, handshakes=0,
                           restarts=0, commands_sent=0, commands_unsent=0, send_errors=0,
                           timeouts=0, skipped_backlog=0)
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
        self._send_hello(time.monotonic())

    @property
    def local_address(self) -> tuple[str, int]:
        if self._sock is None:
            raise DriverError("UDP driver is not open")
        return self._sock.getsockname()

    @property
    def device_torque_limit(self) -> float | None:
        """The device's torque limit [N m] from its challenge (None before the first session)."""
        return None if self.session is None else self.session.device_torque_limit

    def acknowledge_restart(self) -> str:
        """The operator re-homed the link after a device restart: forget the restart. Returns the
        reason that was pending ("" if none)."""
        reason, self.restart_reason = self.restart_reason, ""
        return reason

    def read_sample(self) -> RawSample:
        sock = self._require_open()
        deadline = time.monotonic() + self.config.timeout_s
        while True:
            now = time.monotonic()
            if (now - self._hello_at >= self._hello_interval
                    and (self.session is None
                         or now - self._last_accepted_at >= self.config.rehandshake_after_s)
                    and not select.select([sock], [], [], 0.0)[0]):
                # Nothing heard for a timeout and nothing queued (after a stall of this process
                # the queue holds the answer): ask the device for a (new) session.
                self._send_hello(now)
            remaining = deadline - now
            if remaining <= 0.0:
                self._stats["timeouts"] += 1
                raise DriverError(
                    f"device {self._device[0]}:{self._device[1]} not answering: no valid sample "
                    f"for {self.config.timeout_s * 1e3:.0f} ms ("
                    + ("no handshake yet" if self.session is None else
                       f"session {self.session.number}") +
                    f", {self._stats['samples']} samples so far, {self._stats['malformed']} "
                    f"malformed, {self._stats['unauthenticated']} unauthenticated, "
                    f"{self._stats['foreign']} from other addresses). Check that the device (or "
                    f"`udp_emulator`) runs, holds the same key, and streams to this host.")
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
            if len(data) >= 4 and data[3] == proto.KIND_CHALLENGE:
                self._take_challenge(data)
                continue
            packet = self._authenticate(data)
            if packet is None or not self._in_window(packet):
                continue
            self._accept(packet)
            if select.select([sock], [], [], 0.0)[0]:
                # More datagrams queued: the host fell behind (a starved process). Acting on old
                # samples would delay every safety decision by the backlog, so skip to the
                # newest one; the skipped samples are counted, not silently lost.
                self._stats["skipped_backlog"] += 1
                deadline = time.monotonic() + self.config.timeout_s
                continue
            silence, self._silence_s = self._silence_s, 0.0
            return RawSample(time_s=packet.device_time_us * 1e-6,
                             encoder_count=packet.encoder_count,
                             strain_volts=packet.strain_volts,
                             status=packet.status,
                             fault=_status_fault(packet.status),
                             seq=packet.seq,
                             applied_torque=packet.applied_torque,
                             silence_s=silence)

    # -- the protocol's steps -----------------------------------------------------------------
    def _send_hello(self, now: float) -> None:
        nonce = secrets.token_bytes(proto.NONCE_SIZE)
        # A slow device may answer an earlier hello after the next was sent: any of the last
        # few is taken.
        self._nonces = self._nonces[-(_OUTSTANDING_HELLOS - 1):] + [nonce]
        # Unanswered hellos back off (timeout_s, doubling, up to rehandshake_after_s): a device
        # stalled for seconds finds a few queued, not dozens, each replacing its pending one.
        self._hello_interval = (self.config.timeout_s if self._hello_at == -math.inf
                                else min(2.0 * self._hello_interval, self.config.rehandshake_after_s))
        self._hello_at = now
        try:
            self._sock.sendto(proto.encode_hello(proto.Hello(nonce), self._key), self._device)
            self._stats["hellos"] += 1
        except OSError:
            self._stats["send_errors"] += 1    # no route yet: the next hello tries again

    def _take_challenge(self, data: bytes) -> None:
        try:
            ch = proto.decode_challenge(data, self._key)
        except proto.AuthenticationError:
            self._stats["unauthenticated"] += 1
            return
        except proto.ProtocolError as exc:
            self._stats["malformed"] += 1
            self.last_malformed_reason = str(exc)
            return
        current = self.session
        if ch.host_nonce not in self._nonces or (
                current is not None and ch.boot_nonce == current.boot_nonce
                and proto.seq_delta(ch.session, current.number) <= 0):
            # A replayed one, one we no longer wait for, or an answer older than the session
            # taken. The hellos stay outstanding until samples of a session arrive: a device
            # that read several at once answers each, and only its last answer is pending there,
            # so a later challenge of the same boot replaces the one taken.
            self._stats["stale_challenge"] += 1
            return
        if self._boot_nonce is not None and ch.boot_nonce != self._boot_nonce:
            self._stats["restarts"] += 1
            self.restart_reason = (
                f"device restarted (boot nonce {self._boot_nonce[:4].hex()}... -> "
                f"{ch.boot_nonce[:4].hex()}...): its encoder count, clock and sequence started "
                f"again, the hub angle is not known; move the link to initial_angle, call "
                f"acknowledge_rehome, then reset_estop")
            self._silence_ref_us = None
        self._boot_nonce = ch.boot_nonce
        session = HostSession(ch.session, proto.session_key(self._key, ch.boot_nonce, ch.session,
                                                            ch.host_nonce),
                              ch.boot_nonce, ch.torque_limit, ch.timeout_us)
        with self._send_lock:
            self.session, self._cmd_seq = session, 0
            self._last_seq, self._last_time_us, self._last_ack = None, 0, 0
            self._stats["handshakes"] += 1
        # No further hello while this handshake completes (another one would replace the
        # device's pending session before the first command lands); the backoff starts over.
        self._last_accepted_at = time.monotonic()
        self._hello_at, self._hello_interval = -math.inf, self.config.timeout_s
        # Open it with a command nobody can object to: drive disabled, zero torque.
        self.write_torque(0.0, enable=False)

    def _authenticate(self, data: bytes) -> proto.SamplePacket | None:
        try:
            number = proto.packet_session(data, proto.KIND_SAMPLE)
            session = self.session
            if session is None or number != session.number:
                self._stats["wrong_session"] += 1
                return None
            return proto.decode_sample(data, session.key)
        except proto.AuthenticationError:
            self._stats["unauthenticated"] += 1
        except proto.ProtocolError as exc:
            self._stats["malformed"] += 1
            self.last_malformed_reason = str(exc)
        return None

    def _in_window(self, p: proto.SamplePacket) -> bool:
        """The contract's windows, strictly forward; count what is dropped."""
        if proto.seq_delta(self._cmd_seq, p.last_command_seq) < 0:
            self._stats["ack_invalid"] += 1     # acknowledges a command never sent
            return False
        if self._last_seq is None:
            return True
        delta = proto.seq_delta(p.seq, self._last_seq)
        if delta == 0:
            self._stats["duplicated"] += 1
            return False
        if delta < 0:
            self._stats["behind"] += 1
            return False
        if p.device_time_us <= self._last_time_us:
            self._stats["time_behind"] += 1
            return False
        if proto.seq_delta(p.last_command_seq, self._last_ack) < 0:
            self._stats["ack_invalid"] += 1
            return False
        self._stats["lost"] += delta - 1
        return True

    def _accept(self, p: proto.SamplePacket) -> None:
        if self._silence_ref_us is not None:
            self._silence_s = max(self._silence_s, (p.device_time_us - self._silence_ref_us) * 1e-6)
        self._silence_ref_us = p.device_time_us
        self._last_seq, self._last_time_us, self._last_ack = p.seq, p.device_time_us, p.last_command_seq
        self._last_accepted_at = time.monotonic()
        self._nonces = []     # the session answers again: a late challenge opens nothing
        self._stats["samples"] += 1
        self.last_sample = p

    def write_torque(self, torque_nm: float, enable: bool = True) -> None:
        """Send a torque [N m]; ``enable=False`` keeps the drive disabled (no torque at all).

        Without a session (before the handshake) nothing can reach the device, which then holds
        its drive disabled: counted in ``commands_unsent``, not an error."""
        sock = self._require_open()
        with self._send_lock:
            session = self.session
            if session is None:
                self._stats["commands_unsent"] += 1
                return
            seq = (self._cmd_seq + 1) % (1 << 32)
            try:
                data = proto.encode_command(proto.CommandPacket(
                    seq, time.monotonic_ns() // 1000, float(torque_nm),
                    proto.COMMAND_ENABLE if enable else 0, session.number), session.key)
            except proto.ProtocolError as exc:
                raise DriverError(f"refusing to send torque {torque_nm!r}: {exc}") from exc
            self._cmd_seq = seq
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
