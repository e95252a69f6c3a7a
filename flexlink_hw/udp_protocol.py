"""The flexlink UDP device protocol, version 2: authenticated both ways with HMAC-SHA256.

The device samples at its own fixed rate and sends one **sample packet** per period to its
configured host; the host answers with **command packets** carrying the hub torque. All fields
are little-endian. Every packet ends with a 32-byte HMAC-SHA256, under a pre-shared 32-byte key
(:mod:`flexlink_hw.key_file`), of all bytes before it. The firmware contract (layout, session and
sequence rules, timeouts, test vectors) is docs/hardware.md, "The device protocol"; this module is
the host's implementation of it, and the emulator's.

Sample packet (device -> host), 76 bytes::

    offset size type  field
     0     2    2s    magic              b"FX"
     2     1    u8    version            2
     3     1    u8    kind               1 = sample
     4     8    u64   session            the host session the device serves (0: none yet)
    12     4    u32   seq                sample sequence number, +1 per sample, wraps at 2**32
    16     8    u64   device_time_us     device clock at the sample instant [us]
    24     4    u32   encoder_count      raw quadrature counter (x4 decoded), wraps at 2**bits
    28     4    f32   strain_volts       strain gauge amplifier output [V]
    32     2    u16   status             bit field, see STATUS_*
    34     2    u16   reserved           0
    36     4    u32   last_command_seq   seq of the last command the device accepted
    40     4    f32   applied_torque     torque the device is applying [N m]
    44    32    32s   mac                HMAC-SHA256(key, bytes 0..43)

Command packet (host -> device), 64 bytes::

     0     2    2s    magic              b"FX"
     2     1    u8    version            2
     3     1    u8    kind               2 = command
     4     8    u64   session            chosen by the host at start, > every earlier session
    12     4    u32   seq                command sequence number, 1 at session start, +1 per command
    16     8    u64   host_time_us       host steady clock when sent [us]
    24     4    f32   torque             requested hub torque [N m]
    28     2    u16   flags              bit 0 COMMAND_ENABLE: drive enabled (else no torque)
    30     2    u16   reserved           0
    32    32    32s   mac                HMAC-SHA256(key, bytes 0..31)

Decoding checks, in this order: size, magic, version and kind (:class:`ProtocolError`), then
the MAC (:class:`AuthenticationError`, compared in constant time), then finite values
(:class:`ProtocolError`). Nothing in a packet is looked at before its MAC has been checked except
those four header fields.
"""
from __future__ import annotations

import functools
import hashlib
import hmac
import math
import struct
from dataclasses import dataclass

__all__ = [
    "MAGIC", "VERSION", "KIND_SAMPLE", "KIND_COMMAND", "SAMPLE_SIZE", "COMMAND_SIZE", "MAC_SIZE",
    "KEY_SIZE", "DEVICE_TIMEOUT_S", "DEVICE_POSITION_LIMIT_RAD",
    "STATUS_DRIVE_ENABLED", "STATUS_DRIVE_FAULT", "STATUS_ENCODER_ERROR", "STATUS_ADC_OVERRANGE",
    "STATUS_COMMAND_TIMEOUT", "STATUS_TORQUE_SATURATED", "STATUS_POSITION_LIMIT", "COMMAND_ENABLE",
    "SamplePacket", "CommandPacket", "ProtocolError", "AuthenticationError",
    "encode_sample", "decode_sample", "encode_command", "decode_command", "seq_delta", "mac",
]

MAGIC = b"FX"
VERSION = 2
KIND_SAMPLE = 1
KIND_COMMAND = 2
KEY_SIZE = 32
MAC_SIZE = 32

#: The contract's device-side command timeout [s]: no accepted command for longer than this ->
#: zero torque, drive disabled, STATUS_COMMAND_TIMEOUT, until a new accepted command enables it.
#: Twice the bridge's default watchdog (50 ms) plus margin: the host acts first, the device is
#: the second line when the host is gone (SIGKILL, crash, cable).
DEVICE_TIMEOUT_S = 0.1
#: The contract's device-side hub angle limit [rad] (30 deg, 5 deg outside the host's default
#: soft limits of 25 deg, so the host acts first): beyond it the device applies no torque that
#: pushes further out.
DEVICE_POSITION_LIMIT_RAD = math.radians(30.0)

STATUS_DRIVE_ENABLED = 1 << 0
STATUS_DRIVE_FAULT = 1 << 1
STATUS_ENCODER_ERROR = 1 << 2
STATUS_ADC_OVERRANGE = 1 << 3
STATUS_COMMAND_TIMEOUT = 1 << 4
STATUS_TORQUE_SATURATED = 1 << 5
STATUS_POSITION_LIMIT = 1 << 6
COMMAND_ENABLE = 1 << 0
#: Status bits that mean the sample cannot be trusted / the drive cannot apply torque.
STATUS_FAULT_MASK = STATUS_DRIVE_FAULT | STATUS_ENCODER_ERROR

_SAMPLE_BODY = struct.Struct("<2sBBQIQIfHHIf")
_COMMAND_BODY = struct.Struct("<2sBBQIQfHH")
SAMPLE_SIZE = _SAMPLE_BODY.size + MAC_SIZE
COMMAND_SIZE = _COMMAND_BODY.size + MAC_SIZE
_U32 = 1 << 32
_U64 = 1 << 64
#: Largest finite IEEE-754 single-precision value (the torque field's type).
_F32_MAX = 3.4028234663852886e38


class ProtocolError(ValueError):
    """A packet that is not a valid protocol-v2 packet (the message says what is wrong)."""


class AuthenticationError(ProtocolError):
    """A well-formed packet whose MAC does not match the key: forged, corrupted or another key."""


@dataclass(frozen=True)
class SamplePacket:
    seq: int
    device_time_us: int
    encoder_count: int
    strain_volts: float
    status: int = STATUS_DRIVE_ENABLED
    last_command_seq: int = 0
    applied_torque: float = 0.0
    session: int = 0


@dataclass(frozen=True)
class CommandPacket:
    seq: int
    host_time_us: int
    torque: float
    flags: int = COMMAND_ENABLE
    session: int = 0

    @property
    def enabled(self) -> bool:
        return bool(self.flags & COMMAND_ENABLE)


def _check_key(key: bytes) -> bytes:
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_SIZE:
        raise ValueError(f"the key must be {KEY_SIZE} bytes (64 hex characters in the key file), "
                         f"got {len(key) if isinstance(key, (bytes, bytearray)) else type(key).__name__}")
    return bytes(key)


@functools.lru_cache(maxsize=8)
def _pads(key: bytes):
    """SHA-256 states after the HMAC inner and outer key blocks (RFC 2104; the key is shorter
    than the 64-byte block, so it is zero-padded). Copying them per packet costs a fifth of
    ``hmac.digest`` on this machine (2 against 14 us per 44-byte message), which re-derives them."""
    block = _check_key(key).ljust(64, b"\0")
    return (hashlib.sha256(bytes(b ^ 0x36 for b in block)),
            hashlib.sha256(bytes(b ^ 0x5C for b in block)))


def mac(key: bytes, body: bytes) -> bytes:
    """HMAC-SHA256 of ``body`` under ``key`` (32 bytes): the last field of every packet."""
    inner, outer = _pads(bytes(key))
    inner, outer = inner.copy(), outer.copy()
    inner.update(body)
    outer.update(inner.digest())
    return outer.digest()


def _check_frame(data: bytes, size: int, kind: int, key: bytes) -> None:
    if len(data) != size:
        raise ProtocolError(f"packet has {len(data)} bytes, expected {size}")
    magic, version, got_kind = data[0:2], data[2], data[3]
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this host speaks version {VERSION}")
    if got_kind != kind:
        raise ProtocolError(f"packet kind {got_kind}, expected {kind}")
    if not hmac.compare_digest(mac(key, data[:-MAC_SIZE]), data[-MAC_SIZE:]):
        raise AuthenticationError("MAC mismatch: the packet was not made with this key "
                                  "(forged, corrupted, or the two sides hold different keys)")


def _uint(name: str, value: int, bound: int) -> int:
    value = int(value)
    if not 0 <= value < bound:
        raise ProtocolError(f"{name} must be in [0, 2**{bound.bit_length() - 1}), got {value}")
    return value


def encode_sample(p: SamplePacket, key: bytes) -> bytes:
    """Serialise and sign a sample packet (the device side; used by the emulator)."""
    if not 0 <= int(p.status) <= 0xFFFF:
        raise ProtocolError(f"status must be a 16-bit field, got {p.status}")
    body = _SAMPLE_BODY.pack(MAGIC, VERSION, KIND_SAMPLE, _uint("session", p.session, _U64),
                             _uint("seq", p.seq, _U32), _uint("device_time_us", p.device_time_us, _U64),
                             int(p.encoder_count) % _U32, float(p.strain_volts), int(p.status), 0,
                             _uint("last_command_seq", p.last_command_seq, _U32),
                             float(p.applied_torque))
    return body + mac(key, body)


def decode_sample(data: bytes, key: bytes) -> SamplePacket:
    """Parse and authenticate a sample packet.

    Raises
    ------
    AuthenticationError
        The MAC does not match.
    ProtocolError
        Any other defect (size, magic, version, kind, a non-finite value).
    """
    _check_frame(data, SAMPLE_SIZE, KIND_SAMPLE, key)
    (_, _, _, session, seq, t_us, count, volts, status, _reserved,
     last_cmd, applied) = _SAMPLE_BODY.unpack_from(data)
    if not (math.isfinite(volts) and math.isfinite(applied)):
        raise ProtocolError(f"non-finite value in sample: strain_volts={volts}, applied_torque={applied}")
    return SamplePacket(seq, t_us, count, volts, status, last_cmd, applied, session)


def encode_command(p: CommandPacket, key: bytes) -> bytes:
    """Serialise and sign a command packet (the host side). The torque must be finite."""
    torque = float(p.torque)
    if not math.isfinite(torque):
        raise ProtocolError(f"torque must be finite, got {torque}")
    if abs(torque) > _F32_MAX:
        raise ProtocolError(f"torque {torque} N m does not fit the packet's 32-bit float "
                            f"(|torque| <= {_F32_MAX:.3e})")
    if not 0 <= int(p.flags) <= 0xFFFF:
        raise ProtocolError(f"flags must be a 16-bit field, got {p.flags}")
    body = _COMMAND_BODY.pack(MAGIC, VERSION, KIND_COMMAND, _uint("session", p.session, _U64),
                              _uint("seq", p.seq, _U32), _uint("host_time_us", p.host_time_us, _U64),
                              torque, int(p.flags), 0)
    return body + mac(key, body)


def decode_command(data: bytes, key: bytes) -> CommandPacket:
    """Parse and authenticate a command packet (raises as :func:`decode_sample`)."""
    _check_frame(data, COMMAND_SIZE, KIND_COMMAND, key)
    _, _, _, session, seq, t_us, torque, flags, _reserved = _COMMAND_BODY.unpack_from(data)
    if not math.isfinite(torque):
        raise ProtocolError(f"non-finite torque {torque}")
    return CommandPacket(seq, t_us, torque, flags, session)


def seq_delta(new: int, old: int) -> int:
    """Signed distance ``new - old`` of two u32 sequence numbers, modulo 2**32.

    Positive: ``new`` is later (1 = the next one, >1 = packets missing in between); 0: duplicate;
    negative: ``new`` is older than ``old`` (late / reordered / replayed). ``new = old + 2**31``
    counts as older (-2**31).
    """
    d = (int(new) - int(old)) % _U32
    return d - _U32 if d >= _U32 // 2 else d
