"""The flexlink UDP device protocol (version 1): a small binary protocol for microcontroller rigs.

The device samples at its own fixed rate and sends one **sample packet** per period to the host;
the host answers with **command packets** carrying the hub torque. All fields are little-endian;
every packet ends with a CRC-32 (:func:`zlib.crc32`, the IEEE 802.3 polynomial) of all bytes
before it. A packet with the wrong size, magic, version, kind or CRC is *malformed* and dropped.

Sample packet (device -> host), 40 bytes::

    offset size type  field
     0     2    2s    magic              b"FX"
     2     1    u8    version            1
     3     1    u8    kind               1 = sample
     4     4    u32   seq                sample sequence number, +1 per sample, wraps at 2**32
     8     8    u64   device_time_us     device clock at the sample instant [us]
    16     4    u32   encoder_count      raw quadrature counter (x4 decoded), wraps at 2**bits
    20     4    f32   strain_volts       strain gauge amplifier output [V]
    24     2    u16   status             bit field, see STATUS_*
    26     2    u16   reserved           0
    28     4    u32   last_command_seq   seq of the last command the device applied
    32     4    f32   applied_torque     torque the device is applying [N m]
    36     4    u32   crc32

Command packet (host -> device), 28 bytes::

     0     2    2s    magic              b"FX"
     2     1    u8    version            1
     3     1    u8    kind               2 = command
     4     4    u32   seq                command sequence number, +1 per command, wraps
     8     8    u64   host_time_us       host steady clock when sent [us]
    16     4    f32   torque             requested hub torque [N m]
    20     2    u16   flags              bit 0 COMMAND_ENABLE: drive enabled (else no torque)
    22     2    u16   reserved           0
    24     4    u32   crc32

The host sends commands without COMMAND_ENABLE while it measures the strain bias and until a
controller has commanded (the drive stays disabled: no torque); the device applies ``torque`` only
with the flag set.

The device must apply only finite torques within its own limit and fall back to zero torque when
no command arrived for its own timeout (STATUS_COMMAND_TIMEOUT); the host's safety logic is the
first line, the device's the second.
"""
from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

__all__ = [
    "MAGIC", "VERSION", "KIND_SAMPLE", "KIND_COMMAND", "SAMPLE_SIZE", "COMMAND_SIZE",
    "STATUS_DRIVE_ENABLED", "STATUS_DRIVE_FAULT", "STATUS_ENCODER_ERROR", "STATUS_ADC_OVERRANGE",
    "STATUS_COMMAND_TIMEOUT", "STATUS_TORQUE_SATURATED", "COMMAND_ENABLE",
    "SamplePacket", "CommandPacket", "ProtocolError",
    "encode_sample", "decode_sample", "encode_command", "decode_command", "seq_delta",
]

MAGIC = b"FX"
VERSION = 1
KIND_SAMPLE = 1
KIND_COMMAND = 2

STATUS_DRIVE_ENABLED = 1 << 0
STATUS_DRIVE_FAULT = 1 << 1
STATUS_ENCODER_ERROR = 1 << 2
STATUS_ADC_OVERRANGE = 1 << 3
STATUS_COMMAND_TIMEOUT = 1 << 4
STATUS_TORQUE_SATURATED = 1 << 5
COMMAND_ENABLE = 1 << 0
#: Status bits that mean the sample cannot be trusted / the drive cannot apply torque.
STATUS_FAULT_MASK = STATUS_DRIVE_FAULT | STATUS_ENCODER_ERROR

_SAMPLE_BODY = struct.Struct("<2sBBIQIfHHIf")
_COMMAND_BODY = struct.Struct("<2sBBIQfHH")
_CRC = struct.Struct("<I")
SAMPLE_SIZE = _SAMPLE_BODY.size + _CRC.size
COMMAND_SIZE = _COMMAND_BODY.size + _CRC.size
_U32 = 1 << 32
_U64 = 1 << 64


class ProtocolError(ValueError):
    """A packet that is not a valid protocol-v1 packet (the message says what is wrong)."""


@dataclass(frozen=True)
class SamplePacket:
    seq: int
    device_time_us: int
    encoder_count: int
    strain_volts: float
    status: int = STATUS_DRIVE_ENABLED
    last_command_seq: int = 0
    applied_torque: float = 0.0


@dataclass(frozen=True)
class CommandPacket:
    seq: int
    host_time_us: int
    torque: float
    flags: int = COMMAND_ENABLE

    @property
    def enabled(self) -> bool:
        return bool(self.flags & COMMAND_ENABLE)


def _with_crc(body: bytes) -> bytes:
    return body + _CRC.pack(zlib.crc32(body))


def _check_frame(data: bytes, size: int, kind: int) -> None:
    if len(data) != size:
        raise ProtocolError(f"packet has {len(data)} bytes, expected {size}")
    expected_crc = zlib.crc32(data[:-_CRC.size])
    (crc,) = _CRC.unpack_from(data, size - _CRC.size)
    if crc != expected_crc:
        raise ProtocolError(f"CRC mismatch: packet says {crc:#010x}, content gives {expected_crc:#010x}")
    magic, version, got_kind = data[0:2], data[2], data[3]
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this host speaks version {VERSION}")
    if got_kind != kind:
        raise ProtocolError(f"packet kind {got_kind}, expected {kind}")


def _u32(name: str, value: int) -> int:
    value = int(value)
    if not 0 <= value < _U32:
        raise ProtocolError(f"{name} must be in [0, 2**32), got {value}")
    return value


def encode_sample(p: SamplePacket) -> bytes:
    """Serialise a sample packet (the device side; used by the emulator)."""
    if not 0 <= int(p.device_time_us) < _U64:
        raise ProtocolError(f"device_time_us must be in [0, 2**64), got {p.device_time_us}")
    if not 0 <= int(p.status) <= 0xFFFF:
        raise ProtocolError(f"status must be a 16-bit field, got {p.status}")
    body = _SAMPLE_BODY.pack(MAGIC, VERSION, KIND_SAMPLE, _u32("seq", p.seq), int(p.device_time_us),
                             int(p.encoder_count) % _U32, float(p.strain_volts), int(p.status), 0,
                             _u32("last_command_seq", p.last_command_seq), float(p.applied_torque))
    return _with_crc(body)


def decode_sample(data: bytes) -> SamplePacket:
    """Parse and validate a sample packet; raise :class:`ProtocolError` if malformed."""
    _check_frame(data, SAMPLE_SIZE, KIND_SAMPLE)
    (_, _, _, seq, t_us, count, volts, status, _reserved,
     last_cmd, applied) = _SAMPLE_BODY.unpack_from(data)
    if not (math.isfinite(volts) and math.isfinite(applied)):
        raise ProtocolError(f"non-finite value in sample: strain_volts={volts}, applied_torque={applied}")
    return SamplePacket(seq, t_us, count, volts, status, last_cmd, applied)


#: Largest finite IEEE-754 single-precision value (the torque field's type).
_F32_MAX = 3.4028234663852886e38


def encode_command(p: CommandPacket) -> bytes:
    """Serialise a command packet (the host side). The torque must be finite."""
    torque = float(p.torque)
    if not math.isfinite(torque):
        raise ProtocolError(f"torque must be finite, got {torque}")
    if abs(torque) > _F32_MAX:
        raise ProtocolError(f"torque {torque} N m does not fit the packet's 32-bit float "
                            f"(|torque| <= {_F32_MAX:.3e})")
    if not 0 <= int(p.host_time_us) < _U64:
        raise ProtocolError(f"host_time_us must be in [0, 2**64), got {p.host_time_us}")
    if not 0 <= int(p.flags) <= 0xFFFF:
        raise ProtocolError(f"flags must be a 16-bit field, got {p.flags}")
    return _with_crc(_COMMAND_BODY.pack(MAGIC, VERSION, KIND_COMMAND, _u32("seq", p.seq),
                                        int(p.host_time_us), torque, int(p.flags), 0))


def decode_command(data: bytes) -> CommandPacket:
    """Parse and validate a command packet; raise :class:`ProtocolError` if malformed."""
    _check_frame(data, COMMAND_SIZE, KIND_COMMAND)
    _, _, _, seq, t_us, torque, flags, _reserved = _COMMAND_BODY.unpack_from(data)
    if not math.isfinite(torque):
        raise ProtocolError(f"non-finite torque {torque}")
    return CommandPacket(seq, t_us, torque, flags)


def seq_delta(new: int, old: int) -> int:
    """Signed distance ``new - old`` of two u32 sequence numbers, modulo 2**32.

    Positive: ``new`` is later (1 = the next one, >1 = packets missing in between); 0: duplicate;
    negative: ``new`` is older than ``old`` (late / reordered).
    """
    d = (int(new) - int(old)) % _U32
    return d - _U32 if d >= _U32 // 2 else d
