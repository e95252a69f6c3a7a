"""``flexlink-device-check HOST:PORT --key-file F``: does a device keep the protocol-v2 contract?

A conformance checker for firmware developers (docs/hardware.md, "The device protocol"). It acts
as a host on the device's configured host address: it starts a session, then sends valid,
forged, replayed, earlier-session and malformed commands, datagrams from a second port, a host
restart, and finally stops commanding. It judges each case by what the device answers in its
samples (``session``, ``last_command_seq``, ``status``, ``applied_torque``) and by where the
samples go, prints one PASS/FAIL line per check, and exits 0 only if every check passed (1 if
one failed, 2 on bad arguments or an unusable key file).

Every command it sends that a correct device must refuse has the drive-enable flag clear and
zero torque, so a faulty device that accepts one disables its drive rather than moving the link;
the valid commands request ``--torque`` (default 0 N m) with the drive enabled.
"""
from __future__ import annotations

import argparse
import ipaddress
import math
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass

from . import udp_protocol as proto
from .key_file import KeyFileError, load_key

__all__ = ["main", "build_parser", "run_checks", "CheckResult", "TIMEOUT_MARGIN_S"]

#: Allowed lateness [s] of the device-side timeout beyond the contract's value, on the device's
#: clock: the device notices at its next period and the acknowledging sample may come one period
#: after the command arrived, so a few periods of a 1-10 ms device; 50 ms leaves room for a
#: device that checks its timeout at a slower, 10-20 ms housekeeping rate.
TIMEOUT_MARGIN_S = 0.05
#: How many samples after a refused packet the device must keep showing it was refused.
_JUDGE_SAMPLES = 5
_FIRST_SAMPLE_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class CheckResult:
    name: str
    passed: bool
    detail: str


class _Host:
    """The checker's side of the link: two sockets (the host's port and a second one)."""

    def __init__(self, device: tuple[str, int], key: bytes, bind: str):
        self.device, self.key = device, key
        self.main = self._socket(bind)
        self.other = self._socket(bind)
        self.session = time.time_ns() // 1000
        self.seq = 0
        self.bad_macs = 0

    @staticmethod
    def _socket(bind: str) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((bind, 0))
        s.setblocking(False)
        return s

    def close(self):
        self.main.close()
        self.other.close()

    def command(self, torque: float, enable: bool, seq: int | None = None,
                session: int | None = None) -> bytes:
        """A signed command (next seq unless given)."""
        if seq is None:
            self.seq += 1
            seq = self.seq
        return proto.encode_command(proto.CommandPacket(
            seq, time.monotonic_ns() // 1000, torque, proto.COMMAND_ENABLE if enable else 0,
            self.session if session is None else session), self.key)

    def send(self, data: bytes, sock: socket.socket | None = None) -> None:
        (sock or self.main).sendto(data, self.device)

    def drain(self, sock: socket.socket | None = None) -> int:
        n = 0
        while True:
            try:
                (sock or self.main).recvfrom(2048)
                n += 1
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return n

    def samples(self, count: int, timeout: float, sock: socket.socket | None = None):
        """Up to ``count`` authenticated samples from the device within ``timeout`` s."""
        sock = sock or self.main
        out, deadline = [], time.monotonic() + timeout
        while len(out) < count:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select([sock], [], [], remaining)[0]:
                break
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                continue
            if addr != self.device:
                continue
            try:
                out.append((time.monotonic(), proto.decode_sample(data, self.key)))
            except proto.AuthenticationError:
                self.bad_macs += 1
            except proto.ProtocolError:
                self.bad_macs += 1
        return out

    def first(self, predicate, timeout: float):
        """The first sample within ``timeout`` s for which ``predicate`` holds, or None."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, s in self.samples(1, deadline - time.monotonic()):
                if predicate(s):
                    return t, s
        return None


def _resign(key: bytes, data: bytes) -> bytes:
    return data[:-proto.MAC_SIZE] + proto.mac(key, data[:-proto.MAC_SIZE])


def run_checks(device: tuple[str, int], key: bytes, bind: str = "0.0.0.0",
               torque: float = 0.0) -> list[CheckResult]:
    """Run every check against the device at ``device``; return the results in order."""
    host = _Host(device, key, bind)
    results: list[CheckResult] = []

    def record(name, passed, detail):
        results.append(CheckResult(name, bool(passed), detail))

    def feed():
        """A valid enabled command (keeps the device's timeout from firing); returns its seq."""
        host.drain()
        host.send(host.command(torque, True))
        return host.seq

    def refused(name, data, marker_seq, sock=None, what=""):
        """Send ``data`` (a command a correct device drops) and judge the next samples."""
        last = feed()
        got = host.first(lambda s: s.last_command_seq == last, 1.0)
        if got is None:
            record(name, False, f"the valid command before it (seq {last}) was never acknowledged")
            return
        host.send(data, sock)
        window = host.samples(_JUDGE_SAMPLES, 1.0)
        bad = [s for _, s in window if s.last_command_seq == marker_seq or s.session != host.session]
        if not window:
            record(name, False, f"{what}: the device stopped streaming after it")
        elif bad:
            record(name, False, f"{what}: accepted (last_command_seq {bad[0].last_command_seq}, "
                                f"session {bad[0].session:#x})")
        else:
            record(name, True, f"{what}: dropped; {len(window)} samples after it still show "
                               f"seq {window[-1][1].last_command_seq}")

    try:
        # 1. session start: a disabled, zero-torque first command.
        host.send(host.command(0.0, False))
        got = host.first(lambda s: s.session == host.session and s.last_command_seq == 1,
                         _FIRST_SAMPLE_TIMEOUT_S)
        if got is None:
            record("session start", False, f"no authenticated sample with session "
                   f"{host.session:#x} and last_command_seq 1 within {_FIRST_SAMPLE_TIMEOUT_S:g} s "
                   f"({host.bad_macs} packets failed the MAC or were malformed)")
            return results
        stream = host.samples(50, 1.0)
        seqs = [s.seq for _, s in stream]
        steps = [proto.seq_delta(b, a) for a, b in zip(seqs, seqs[1:])]
        dts = [(b.device_time_us - a.device_time_us) for (_, a), (_, b) in zip(stream, stream[1:])]
        period_us = sorted(dts)[len(dts) // 2] if dts else 0
        record("session start", True, f"samples echo session {host.session:#x}, "
               f"period {period_us / 1000:.3g} ms")
        record("sample stream", bool(stream) and all(d >= 1 for d in steps) and host.bad_macs == 0,
               f"{len(stream)} authenticated samples, seq steps {sorted(set(steps))[:4]}, "
               f"{host.bad_macs} failed the MAC")

        # 2. a valid enabled command is applied.
        seq = feed()
        got = host.first(lambda s: s.last_command_seq == seq, 1.0)
        ok = (got is not None and got[1].status & proto.STATUS_DRIVE_ENABLED
              and abs(got[1].applied_torque - torque) <= 1e-3 + 1e-6 * abs(torque))
        record("valid command applied", ok, "no sample acknowledged it" if got is None else
               f"last_command_seq {got[1].last_command_seq}, status {got[1].status:#06x}, "
               f"applied {got[1].applied_torque:.4g} N m (requested {torque:g})")

        # 3. forged: right layout, wrong MAC.
        marker = host.seq + 2
        forged = bytearray(host.command(0.0, False, seq=marker))
        forged[-1] ^= 0x01
        refused("forged MAC", bytes(forged), marker, what="a command with one MAC bit flipped")
        marker = host.seq + 2
        other_key = bytes(b ^ 0x5A for b in key)
        refused("wrong key", proto.encode_command(proto.CommandPacket(
            marker, 0, 0.0, 0, host.session), other_key), marker, what="a command under another key")

        # 4. replay: an earlier, disabling command sent again after a newer one.
        host.drain()
        old = host.command(0.0, False)
        old_seq = host.seq
        host.send(old)
        refused("replayed command", old, old_seq, what=f"command seq {old_seq} sent again")

        # 5. malformed packets, each with a marker seq and the drive disabled.
        def marked(edit):
            m = host.seq + 2
            return m, edit(host.command(0.0, False, seq=m))
        cases = [
            ("short packet", lambda d: d[:-1]),
            ("bad magic", lambda d: _resign(key, b"XF" + d[2:])),
            ("version 1", lambda d: _resign(key, d[:2] + b"\x01" + d[3:])),
            ("wrong kind", lambda d: _resign(key, d[:3] + b"\x01" + d[4:])),
            ("NaN torque", lambda d: _resign(key, d[:24] + struct.pack("<f", math.nan) + d[28:])),
            ("infinite torque", lambda d: _resign(key, d[:24] + struct.pack("<f", math.inf) + d[28:])),
        ]
        for label, edit in cases:
            m, data = marked(edit)
            refused(f"malformed: {label}", data, m, what=label + " (valid MAC)" if "short" not in label
                    else label)

        # 6. samples go to the host's port only, never to the sender of a refused datagram.
        feed()
        host.drain(host.other)
        m = host.seq + 2
        forged = bytearray(host.command(0.0, False, seq=m))
        forged[-1] ^= 0x01
        host.send(bytes(forged), host.other)
        host.send(b"FX\x02\x02", host.other)
        strays = host.samples(1, 0.1, sock=host.other)
        main = host.samples(_JUDGE_SAMPLES, 1.0)
        record("stream destination", not strays and main,
               f"{'samples went to the sender of a forged command' if strays else 'none to the other port'}"
               f", {len(main)} to the host's port")

        # 7. host restart: a larger session, seq 1, is taken at once.
        feed()
        old_session = host.session
        host.session += 1
        host.seq = 0
        seq = feed()
        got = host.first(lambda s: s.session == host.session and s.last_command_seq == seq, 1.0)
        record("host restart", got is not None, f"new session {host.session:#x} seq 1 " +
               ("accepted" if got else "never acknowledged"))
        # 8. ... and the earlier session is then refused, even with a seq far ahead.
        m = 1000
        refused("earlier session", host.command(0.0, False, seq=m, session=old_session), m,
                what=f"session {old_session:#x} seq {m} after the restart")

        # 9. the device-side timeout: stop commanding and time the zero.
        t_last = time.monotonic()    # just before the last command is sent: the bound's start
        seq = feed()
        got = host.first(lambda s: s.last_command_seq == seq, 1.0)
        if got is None:
            record("device timeout", False, "the last command was never acknowledged")
        else:
            def timed_out(s):
                return (s.status & proto.STATUS_COMMAND_TIMEOUT
                        and not s.status & proto.STATUS_DRIVE_ENABLED and s.applied_torque == 0.0)
            bound = proto.DEVICE_TIMEOUT_S + TIMEOUT_MARGIN_S
            hit = host.first(timed_out, bound + 1.0)
            if hit is None:
                record("device timeout", False, f"no COMMAND_TIMEOUT with zero torque and the drive "
                       f"disabled within {(bound + 1.0) * 1e3:.0f} ms of the last command")
            else:
                # Judged on the device's own clock, from the first sample that acknowledged the
                # last command to the first that shows the timeout, so the checking host's
                # scheduling does not count against the device.
                late = (hit[1].device_time_us - got[1].device_time_us) * 1e-6
                record("device timeout", late <= bound,
                       f"zero torque, drive disabled {late * 1e3:.0f} ms (device clock; "
                       f"{(hit[0] - t_last) * 1e3:.0f} ms here) after the last command "
                       f"(contract {proto.DEVICE_TIMEOUT_S * 1e3:.0f} ms + "
                       f"{TIMEOUT_MARGIN_S * 1e3:.0f} ms margin)")
    finally:
        try:
            host.send(host.command(0.0, False))      # leave the drive disabled
        except OSError:
            pass
        host.close()
    return results


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="flexlink-device-check", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Exit status: 0 every check passed, 1 a check failed, "
                                        "2 bad arguments or key file.")
    ap.add_argument("device", metavar="HOST:PORT", help="the device's IPv4 address and UDP port")
    ap.add_argument("--key-file", required=True,
                    help="the pre-shared key file (64 hex characters, mode 0600)")
    ap.add_argument("--bind", default="0.0.0.0",
                    help="local IPv4 address to send from: the device's configured host address "
                         "(default: chosen by the system)")
    ap.add_argument("--torque", type=float, default=0.0,
                    help="torque [N m] the valid commands request (default 0)")
    return ap


def _parse_device(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    try:
        ipaddress.IPv4Address(host)
        port_n = int(port)
    except ValueError:
        raise ValueError(f"device must be IPV4:PORT such as 127.0.0.1:47000, got {text!r}") from None
    if not sep or not 1 <= port_n <= 65535:
        raise ValueError(f"device port must be in [1, 65535], got {text!r}")
    return host, port_n


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        device = _parse_device(args.device)
        ipaddress.IPv4Address(args.bind)
        if not math.isfinite(args.torque) or abs(args.torque) > 1.0:
            raise ValueError(f"--torque must be finite and within +-1 N m (a check, not a test "
                             f"of the drive), got {args.torque}")
        key = load_key(args.key_file)
    except (ValueError, KeyFileError) as exc:
        print(f"flexlink-device-check: {exc}", file=sys.stderr)
        return 2
    results = run_checks(device, key, args.bind, args.torque)
    width = max(len(r.name) for r in results)
    print(f"flexlink-device-check {device[0]}:{device[1]} (protocol v{proto.VERSION})")
    for r in results:
        print(f"  {'PASS' if r.passed else 'FAIL'}  {r.name:<{width}}  {r.detail}")
    failed = [r.name for r in results if not r.passed]
    print(f"{len(results) - len(failed)} of {len(results)} checks passed"
          + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
