"""The device side of protocol v3 without I/O: handshakes, command acceptance, the drive rules.

:class:`DeviceProtocol` is the state machine of docs/hardware.md, "The device's state and rules":
it is fed the datagrams the device receives and the sample instants, and answers what to send and
what torque the drive is told. ``udp_emulator`` runs it over a socket and the simulated rig.
Deliberate defects (``defects``, names in :data:`DEFECTS`) break one rule each, only to show that
``flexlink-device-check`` catches it.
"""
from __future__ import annotations

import json
import math
import os
import secrets
from dataclasses import dataclass, field

from . import udp_protocol as proto

__all__ = ["DEFECTS", "DeviceProtocol", "DriveOutput", "Received"]

#: ``--defect`` names: the rule each one breaks.
DEFECTS = {
    "accept-bad-mac": "commands are applied whatever their MAC",
    "accept-replay": "the command sequence is not checked (a replayed command is applied)",
    "stream-to-sender": "samples go to the sender of the latest datagram, even a refused one",
    "no-timeout": "no device-side command timeout",
    "no-clamp": "the torque is not clamped to the device's limit",
    "any-address": "commands and hellos from any address are accepted",
    "replay-after-restart": "the session survives a restart (kept in 'non-volatile' memory), so "
                            "its recorded commands are applied after the restart",
    "no-restart-detection": "the same boot nonce at every boot: the host cannot see a restart, "
                            "and a recording of an earlier boot opens the same session key",
}


@dataclass
class _Session:
    number: int
    key: bytes
    last_command_seq: int = 0
    next_sample_seq: int = 1
    port: int | None = None

    def to_json(self) -> dict:
        return dict(number=self.number, key=self.key.hex(), port=self.port)


@dataclass(frozen=True)
class Received:
    """What one datagram did: ``why`` is empty when it was accepted."""

    why: str = ""                         # "" or malformed / unauthenticated / replayed / ...
    reason: str = ""                      # the decoder's message for a malformed one
    reply: tuple[bytes, tuple] | None = None   # a challenge to send, and where
    command: proto.CommandPacket | None = None
    new_session: bool = False


@dataclass(frozen=True)
class DriveOutput:
    applied: float
    status: int


@dataclass
class DeviceProtocol:
    """Protocol v3, device side (see the module docstring).

    Parameters
    ----------
    key : bytes
        The 32-byte pre-shared key.
    allow_host : str
        The configured host's IPv4 address.
    torque_limit : float
        The device's clamp L [N m], reported in challenges.
    timeout_s : float
        The command timeout [s]; 0 disables it (a defect).
    position_limit : float
        The device's hub angle limit [rad]; 0 disables it.
    defects : set of str
        Names from :data:`DEFECTS`.
    nvram : str or None
        File the ``replay-after-restart`` defect keeps its session in across restarts.
    """

    key: bytes
    allow_host: str = "127.0.0.1"
    torque_limit: float = proto.DEVICE_TORQUE_LIMIT_NM
    timeout_s: float = proto.DEVICE_TIMEOUT_S
    position_limit: float = proto.DEVICE_POSITION_LIMIT_RAD
    defects: frozenset = frozenset()
    nvram: str | None = None
    boot_nonce: bytes = b""
    handshakes: int = 0
    pending: _Session | None = None
    active: _Session | None = None
    peer: tuple | None = None
    enabled: bool = False
    requested: float = 0.0
    last_accept_s: float | None = None
    timed_out: bool = False
    boots: int = field(default=0)

    def __post_init__(self):
        unknown = set(self.defects) - set(DEFECTS)
        if unknown:
            raise ValueError(f"unknown defects {sorted(unknown)}; allowed: {sorted(DEFECTS)}")
        self.defects = frozenset(self.defects)
        self.boot()

    # -- boot ---------------------------------------------------------------------------------
    def boot(self) -> None:
        """Power-up: a fresh boot nonce, no session, drive disabled (the contract's Boot)."""
        self.boots += 1
        if "no-restart-detection" in self.defects:
            self.boot_nonce = proto.mac(self.key, b"constant boot nonce")   # the same every boot
        else:
            self.boot_nonce = secrets.token_bytes(proto.NONCE_SIZE)
        self.handshakes, self.pending, self.active, self.peer = 0, None, None, None
        self.enabled, self.requested, self.last_accept_s, self.timed_out = False, 0.0, None, False
        if "replay-after-restart" in self.defects and self.nvram and os.path.exists(self.nvram):
            with open(self.nvram) as f:
                saved = json.load(f)
            # The key and number were kept, the sequence state was not (it lived in RAM): the
            # restarted device takes the session's recorded commands again from seq 1.
            self.active = _Session(saved["number"], bytes.fromhex(saved["key"]), port=saved["port"])
            if self.active.port is not None:
                self.peer = (self.allow_host, self.active.port)

    def _save(self) -> None:
        if "replay-after-restart" in self.defects and self.nvram and self.active is not None:
            tmp = f"{self.nvram}.tmp"
            with open(tmp, "w") as f:
                json.dump(self.active.to_json(), f)
            os.replace(tmp, self.nvram)

    # -- datagrams ----------------------------------------------------------------------------
    def receive(self, data: bytes, addr: tuple, now_s: float) -> Received:
        """One datagram from ``addr`` at device time ``now_s``: the contract's acceptance rule."""
        if "stream-to-sender" in self.defects:
            self.peer = addr
        if addr[0] != self.allow_host and "any-address" not in self.defects:
            return Received("foreign")
        kind = data[3] if len(data) >= 4 else -1
        if kind == proto.KIND_HELLO:
            return self._hello(data, addr)
        try:
            number = proto.packet_session(data, proto.KIND_COMMAND)
        except proto.ProtocolError as exc:
            return Received("malformed", str(exc))
        session = next((s for s in (self.active, self.pending) if s and s.number == number), None)
        if session is None:
            if "accept-bad-mac" not in self.defects or self.active is None:
                return Received("wrong_session")
            session = self.active
        try:
            cmd = proto.decode_command(data, session.key)
        except proto.AuthenticationError:
            if "accept-bad-mac" not in self.defects:
                return Received("unauthenticated")
            body = data[:-proto.MAC_SIZE]
            try:
                cmd = proto.decode_command(body + proto.mac(session.key, body), session.key)
            except proto.ProtocolError as exc:
                return Received("malformed", str(exc))
        except proto.ProtocolError as exc:
            return Received("malformed", str(exc))
        if not proto.is_forward(cmd.seq, session.last_command_seq) and "accept-replay" not in self.defects:
            return Received("replayed")
        new = session is self.pending
        if new:
            self.active, self.pending = session, None
        session.last_command_seq = cmd.seq
        session.port = addr[1]
        if "stream-to-sender" not in self.defects:
            self.peer = (addr[0], addr[1])
        self.enabled = cmd.enabled
        self.requested = cmd.torque if cmd.enabled else 0.0
        self.last_accept_s = now_s
        if cmd.enabled:
            self.timed_out = False
        self._save()
        return Received(command=cmd, new_session=new)

    def _hello(self, data: bytes, addr: tuple) -> Received:
        try:
            hello = proto.decode_hello(data, self.key)
        except proto.AuthenticationError:
            return Received("unauthenticated")
        except proto.ProtocolError as exc:
            return Received("malformed", str(exc))
        if self.handshakes >= (1 << 32) - 1:
            return Received("exhausted")
        self.handshakes += 1
        self.pending = _Session(self.handshakes, proto.session_key(
            self.key, self.boot_nonce, self.handshakes, hello.host_nonce))
        reply = proto.encode_challenge(proto.Challenge(
            self.boot_nonce, self.handshakes, hello.host_nonce, self.torque_limit,
            round(self.timeout_s * 1e6)), self.key)
        return Received(reply=(reply, addr))

    # -- each period --------------------------------------------------------------------------
    def drive(self, now_s: float, position: float, fault: bool = False) -> DriveOutput:
        """The torque the drive is told at device time ``now_s`` with the hub at ``position``
        [rad]: timeout, enable, fault, clamp, position limit, in the contract's order."""
        status = 0
        timeout = 0.0 if "no-timeout" in self.defects else self.timeout_s
        if (self.active is not None and timeout > 0 and self.last_accept_s is not None
                and now_s - self.last_accept_s > timeout):
            self.timed_out = True
            self.enabled, self.requested = False, 0.0
        if self.active is None:
            self.enabled, self.requested = False, 0.0
        if self.timed_out:
            status |= proto.STATUS_COMMAND_TIMEOUT
        if fault:
            self.enabled = False
            status |= proto.STATUS_DRIVE_FAULT
        if not self.enabled:
            return DriveOutput(0.0, status)
        status |= proto.STATUS_DRIVE_ENABLED
        applied = self.requested
        if abs(applied) > self.torque_limit and "no-clamp" not in self.defects:
            applied = math.copysign(self.torque_limit, applied)
            status |= proto.STATUS_TORQUE_SATURATED
        if self.position_limit > 0 and abs(position) > self.position_limit and applied * position > 0:
            applied = 0.0
            status |= proto.STATUS_POSITION_LIMIT
        return DriveOutput(applied, status)

    def skip_samples(self, periods: int) -> None:
        """Periods that passed without a sample (the device was late): the seq counts them."""
        if self.active is not None and periods > 0:
            self.active.next_sample_seq = (self.active.next_sample_seq + periods) % (1 << 32)

    def sample(self, device_time_us: int, encoder_count: int, strain_volts: float,
               out: DriveOutput) -> bytes | None:
        """The sample packet of this period (None without a session); advances the sample seq."""
        s = self.active
        if s is None:
            return None
        seq = s.next_sample_seq
        s.next_sample_seq = (seq + 1) % (1 << 32)
        return proto.encode_sample(proto.SamplePacket(
            seq=seq, device_time_us=device_time_us, encoder_count=encoder_count,
            strain_volts=strain_volts, status=out.status, last_command_seq=s.last_command_seq,
            applied_torque=out.applied, session=s.number), s.key)
