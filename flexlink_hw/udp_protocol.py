"""The flexlink UDP device protocol, version 3: session keys bound to each boot and each host run.

The host opens a session with a **hello** (its random nonce); the device answers with a
**challenge** (its per-boot random nonce, the session number and the echoed host nonce); both
derive the session key :func:`session_key` from the pre-shared key and the two nonces. Then the
device sends one **sample** per period and the host answers with **commands**, both MAC'd with
the session key, so a packet recorded in another session or boot fails the MAC. All fields are
little-endian; every packet ends with a 16-byte MAC, the first 16 bytes of HMAC-SHA256 of all
bytes before it. The firmware contract (layouts, the state machine, the window rules, the
device's limits, test vectors) is docs/hardware.md, "The device protocol (version 3)"; this
module is the codec of both sides.

Hello (host -> device), 40 bytes, MAC'd with the pre-shared key::

     0  2  2s   magic         b"FX"
     2  1  u8   version       3
     3  1  u8   kind          3 = hello
     4 16  16s  host_nonce    random, fresh for each handshake
    20  4  u32  reserved      0
    24 16  16s  mac           HMAC-SHA256(K, bytes 0..23)[:16]

Challenge (device -> host), 64 bytes, MAC'd with the pre-shared key::

     4 16  16s  boot_nonce    random, drawn once per boot
    20  4  u32  session       1 for the first hello answered after boot, +1 per hello
    24 16  16s  host_nonce    echoed from the hello
    40  4  f32  torque_limit  the device's torque limit [N m]
    44  4  u32  timeout_us    the device's command timeout [us]
    48 16  16s  mac           HMAC-SHA256(K, bytes 0..47)[:16]

Command (host -> device), 44 bytes, MAC'd with the session key::

     4  4  u32  session       from the challenge
     8  4  u32  seq           1 at session start, +1 per command
    12  8  u64  host_time_us  host steady clock when sent [us] (information only)
    20  4  f32  torque        requested hub torque [N m]
    24  2  u16  flags         bit 0 COMMAND_ENABLE
    26  2  u16  reserved      0
    28 16  16s  mac           HMAC-SHA256(SK, bytes 0..27)[:16]

Sample (device -> host), 56 bytes, MAC'd with the session key::

     4  4  u32  session           the device's active session
     8  4  u32  seq               1 at session start, +1 per period
    12  8  u64  device_time_us    device clock since boot [us], strictly increasing
    20  4  u32  encoder_count     raw quadrature counter, 0 at boot
    24  4  f32  strain_volts      strain amplifier output [V]
    28  2  u16  status            STATUS_* bits
    30  2  u16  reserved          0
    32  4  u32  last_command_seq  the last command the device accepted in this session
    36  4  f32  applied_torque    torque in force at the sample instant [N m]
    40 16  16s  mac               HMAC-SHA256(SK, bytes 0..39)[:16]

Decoding checks, in this order: size, magic, version and kind (:class:`ProtocolError`), then
the MAC (:class:`AuthenticationError`, compared in constant time), then finite values
(:class:`ProtocolError`). A receiver picks the key by the session field
(:func:`packet_session`) before it checks the MAC; nothing else is looked at before.
"""
from __future__ import annotations

import functools
import hashlib
import hmac
import math
import struct
from dataclasses import dataclass

__all__ = [
    "MAGIC", "VERSION", "KIND_SAMPLE", "KIND_COMMAND", "KIND_HELLO", "KIND_CHALLENGE",
    "SAMPLE_SIZE", "COMMAND_SIZE", "HELLO_SIZE", "CHALLENGE_SIZE", "MAC_SIZE", "NONCE_SIZE",
    "KEY_SIZE", "SESSION_KEY_LABEL", "DEVICE_TIMEOUT_S", "DEVICE_TORQUE_LIMIT_NM",
    "DEVICE_POSITION_LIMIT_RAD",
    "STATUS_DRIVE_ENABLED", "STATUS_DRIVE_FAULT", "STATUS_ENCODER_ERROR", "STATUS_ADC_OVERRANGE",
    "STATUS_COMMAND_TIMEOUT", "STATUS_TORQUE_SATURATED", "STATUS_POSITION_LIMIT", "COMMAND_ENABLE",
    "SamplePacket", "CommandPacket", "Hello", "Challenge", "ProtocolError", "AuthenticationError",
    "encode_sample", "decode_sample", "encode_command", "decode_command", "encode_hello",
    "decode_hello", "encode_challenge", "decode_challenge", "packet_session", "session_key",
    "seq_delta", "is_forward", "mac",
]

MAGIC = b"FX"
VERSION = 3
KIND_SAMPLE = 1
KIND_COMMAND = 2
KIND_HELLO = 3
KIND_CHALLENGE = 4
KEY_SIZE = 32
#: HMAC-SHA256 truncated to 128 bits (NIST SP 800-107): a forger's chance per packet is 2**-128.
MAC_SIZE = 16
NONCE_SIZE = 16
SESSION_KEY_LABEL = b"flexlink v3 session key"

#: The contract's device-side command timeout [s]: no accepted command for longer than this ->
#: zero torque, drive disabled, STATUS_COMMAND_TIMEOUT, until a new accepted command enables it.
#: Twice the bridge's default watchdog (50 ms) plus margin: the host acts first, the device is
#: the second line when the host is gone (SIGKILL, crash, cable).
DEVICE_TIMEOUT_S = 0.1
#: The contract's device torque limit [N m] (the model's torque_limit; a lab sets its drive's
#: rating and the device reports it in the challenge): beyond it the device clamps.
DEVICE_TORQUE_LIMIT_NM = 10.0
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

_HEADER = struct.Struct("<2sBB")
_HELLO_BODY = struct.Struct("<2sBB16sI")
_CHALLENGE_BODY = struct.Struct("<2sBB16sI16sfI")
_SAMPLE_BODY = struct.Struct("<2sBBIIQIfHHIf")
_COMMAND_BODY = struct.Struct("<2sBBIIQfHH")
_SESSION = struct.Struct("<I")
HELLO_SIZE = _HELLO_BODY.size + MAC_SIZE
CHALLENGE_SIZE = _CHALLENGE_BODY.size + MAC_SIZE
SAMPLE_SIZE = _SAMPLE_BODY.size + MAC_SIZE
COMMAND_SIZE = _COMMAND_BODY.size + MAC_SIZE
_SIZES = {KIND_SAMPLE: SAMPLE_SIZE, KIND_COMMAND: COMMAND_SIZE, KIND_HELLO: HELLO_SIZE,
          KIND_CHALLENGE: CHALLENGE_SIZE}
_U32 = 1 << 32
_U64 = 1 << 64
#: Largest finite IEEE-754 single-precision value (the torque field's type).
_F32_MAX = 3.4028234663852886e38


class ProtocolError(ValueError):
    """A packet that is not a valid protocol-v3 packet (the message says what is wrong)."""


class AuthenticationError(ProtocolError):
    """A well-formed packet whose MAC does not match the key: forged, corrupted, another key,
    or a packet of another session or boot."""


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


@dataclass(frozen=True)
class Hello:
    host_nonce: bytes


@dataclass(frozen=True)
class Challenge:
    boot_nonce: bytes
    session: int
    host_nonce: bytes
    torque_limit: float = DEVICE_TORQUE_LIMIT_NM
    timeout_us: int = round(DEVICE_TIMEOUT_S * 1e6)


def _check_key(key: bytes) -> bytes:
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_SIZE:
        raise ValueError(f"the key must be {KEY_SIZE} bytes (64 hex characters in the key file), "
                         f"got {len(key) if isinstance(key, (bytes, bytearray)) else type(key).__name__}")
    return bytes(key)


@functools.lru_cache(maxsize=16)
def _pads(key: bytes):
    """SHA-256 states after the HMAC inner and outer key blocks (RFC 2104; the key is shorter
    than the 64-byte block, so it is zero-padded). Copying them per packet costs a fifth of
    ``hmac.digest`` on this machine (2 against 14 us per 44-byte message), which re-derives them."""
    block = _check_key(key).ljust(64, b"\0")
    return (hashlib.sha256(bytes(b ^ 0x36 for b in block)),
            hashlib.sha256(bytes(b ^ 0x5C for b in block)))


def mac(key: bytes, body: bytes) -> bytes:
    """The packet MAC of ``body`` under ``key`` (32 bytes): HMAC-SHA256 truncated to 16 bytes."""
    inner, outer = _pads(bytes(key))
    inner, outer = inner.copy(), outer.copy()
    inner.update(body)
    outer.update(inner.digest())
    return outer.digest()[:MAC_SIZE]


def session_key(key: bytes, boot_nonce: bytes, session: int, host_nonce: bytes) -> bytes:
    """``HMAC-SHA256(K, label || boot_nonce || session (u32 LE) || host_nonce)``, 32 bytes."""
    if len(boot_nonce) != NONCE_SIZE or len(host_nonce) != NONCE_SIZE:
        raise ValueError(f"nonces are {NONCE_SIZE} bytes")
    return hmac.new(_check_key(key), SESSION_KEY_LABEL + bytes(boot_nonce)
                    + _SESSION.pack(_uint("session", session, _U32)) + bytes(host_nonce),
                    hashlib.sha256).digest()


def _check_header(data: bytes, kind: int) -> None:
    size = _SIZES[kind]
    if len(data) != size:
        raise ProtocolError(f"packet has {len(data)} bytes, expected {size}")
    magic, version, got_kind = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this side speaks version {VERSION}")
    if got_kind != kind:
        raise ProtocolError(f"packet kind {got_kind}, expected {kind}")


def packet_session(data: bytes, kind: int) -> int:
    """The session field of a command or sample, after the size/magic/version/kind checks
    (raises :class:`ProtocolError`): which session key to check the MAC with."""
    _check_header(data, kind)
    return _SESSION.unpack_from(data, 4)[0]


def _check_frame(data: bytes, kind: int, key: bytes) -> None:
    _check_header(data, kind)
    if not hmac.compare_digest(mac(key, data[:-MAC_SIZE]), data[-MAC_SIZE:]):
        raise AuthenticationError("MAC mismatch: the packet was not made with this key "
                                  "(forged, corrupted, another session or boot, or the two sides "
                                  "hold different keys)")


def _uint(name: str, value: int, bound: int) -> int:
    value = int(value)
    if not 0 <= value < bound:
        raise ProtocolError(f"{name} must be in [0, 2**{bound.bit_length() - 1}), got {value}")
    return value


def _nonce(name: str, value: bytes) -> bytes:
    if not isinstance(value, (bytes, bytearray)) or len(value) != NONCE_SIZE:
        raise ProtocolError(f"{name} must be {NONCE_SIZE} bytes")
    return bytes(value)


def encode_hello(p: Hello, key: bytes) -> bytes:
    """Serialise and sign a hello (the host side) with the pre-shared key."""
    body = _HELLO_BODY.pack(MAGIC, VERSION, KIND_HELLO, _nonce("host_nonce", p.host_nonce), 0)
    return body + mac(key, body)


def decode_hello(data: bytes, key: bytes) -> Hello:
    """Parse and authenticate a hello (raises as :func:`decode_sample`)."""
    _check_frame(data, KIND_HELLO, key)
    return Hello(_HELLO_BODY.unpack_from(data)[3])


def encode_challenge(p: Challenge, key: bytes) -> bytes:
    """Serialise and sign a challenge (the device side) with the pre-shared key."""
    body = _CHALLENGE_BODY.pack(MAGIC, VERSION, KIND_CHALLENGE, _nonce("boot_nonce", p.boot_nonce),
                                _uint("session", p.session, _U32), _nonce("host_nonce", p.host_nonce),
                                float(p.torque_limit), _uint("timeout_us", p.timeout_us, _U32))
    return body + mac(key, body)


def decode_challenge(data: bytes, key: bytes) -> Challenge:
    """Parse and authenticate a challenge (raises as :func:`decode_sample`)."""
    _check_frame(data, KIND_CHALLENGE, key)
    _, _, _, boot, session, host, limit, timeout_us = _CHALLENGE_BODY.unpack_from(data)
    if not (math.isfinite(limit) and limit > 0):
        raise ProtocolError(f"challenge torque_limit {limit} is not a positive finite value")
    return Challenge(boot, session, host, limit, timeout_us)


def encode_sample(p: SamplePacket, key: bytes) -> bytes:
    """Serialise and sign a sample packet with the session key (the device side)."""
    if not 0 <= int(p.status) <= 0xFFFF:
        raise ProtocolError(f"status must be a 16-bit field, got {p.status}")
    body = _SAMPLE_BODY.pack(MAGIC, VERSION, KIND_SAMPLE, _uint("session", p.session, _U32),
                             _uint("seq", p.seq, _U32), _uint("device_time_us", p.device_time_us, _U64),
                             int(p.encoder_count) % _U32, float(p.strain_volts), int(p.status), 0,
                             _uint("last_command_seq", p.last_command_seq, _U32),
                             float(p.applied_torque))
    return body + mac(key, body)


def decode_sample(data: bytes, key: bytes) -> SamplePacket:
    """Parse and authenticate a sample packet under the session key ``key``.

    Raises
    ------
    AuthenticationError
        The MAC does not match.
    ProtocolError
        Any other defect (size, magic, version, kind, a non-finite value).
    """
    _check_frame(data, KIND_SAMPLE, key)
    (_, _, _, session, seq, t_us, count, volts, status, _reserved,
     last_cmd, applied) = _SAMPLE_BODY.unpack_from(data)
    if not (math.isfinite(volts) and math.isfinite(applied)):
        raise ProtocolError(f"non-finite value in sample: strain_volts={volts}, applied_torque={applied}")
    return SamplePacket(seq, t_us, count, volts, status, last_cmd, applied, session)


def encode_command(p: CommandPacket, key: bytes) -> bytes:
    """Serialise and sign a command packet with the session key (the host side). The torque
    must be finite."""
    torque = float(p.torque)
    if not math.isfinite(torque):
        raise ProtocolError(f"torque must be finite, got {torque}")
    if abs(torque) > _F32_MAX:
        raise ProtocolError(f"torque {torque} N m does not fit the packet's 32-bit float "
                            f"(|torque| <= {_F32_MAX:.3e})")
    if not 0 <= int(p.flags) <= 0xFFFF:
        raise ProtocolError(f"flags must be a 16-bit field, got {p.flags}")
    body = _COMMAND_BODY.pack(MAGIC, VERSION, KIND_COMMAND, _uint("session", p.session, _U32),
                              _uint("seq", p.seq, _U32), _uint("host_time_us", p.host_time_us, _U64),
                              torque, int(p.flags), 0)
    return body + mac(key, body)


def decode_command(data: bytes, key: bytes) -> CommandPacket:
    """Parse and authenticate a command packet (raises as :func:`decode_sample`)."""
    _check_frame(data, KIND_COMMAND, key)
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


def is_forward(new: int, old: int) -> bool:
    """The contract's sequence rule: ``(new - old) mod 2**32`` in [1, 2**31 - 1]. The same seq,
    an older one and a jump of exactly 2**31 are not forward."""
    return seq_delta(new, old) > 0
