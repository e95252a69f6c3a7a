"""``flexlink-device-check``: does a device keep the protocol-v3 contract?

A conformance checker for firmware developers (docs/hardware.md, "The device protocol
(version 3)"). It acts as the device's host: it opens sessions by handshake, then sends valid,
forged, replayed, earlier-session, unknown-session and malformed commands, commands above the
device's torque limit, datagrams from a second port and from a foreign address, a host restart,
stops commanding (the timeout), and finally restarts the device and replays a recording of its
first session to the fresh boot. It judges each case by what the device answers: its challenges
and its samples (``session``, ``last_command_seq``, ``status``, ``applied_torque``, where they
go). One PASS/FAIL line per check; exit 0 only if every check passed (1 if one failed, 2 on bad
arguments or an unusable key file).

The device is given either by address (``HOST:PORT``; its restart by ``--restart-command``) or
as a program the checker starts itself (``--spawn CMD``: it runs ``CMD --port P --key-file K
--ready-file F`` and restarts it by killing and starting it again on the same port): the
emulator and the C reference device take these flags.

Every command a correct device must refuse has the drive-enable flag clear and zero torque, so
a faulty device that accepts one disables its drive rather than moving the link; the valid
commands request ``--torque`` (default 0 N m); the clamp check requests +-(L + 2) N m, L the
limit the device reports, until a sample acknowledges it (a few periods), once each way.
"""
from __future__ import annotations

import argparse
import ipaddress
import math
import os
import secrets
import select
import shlex
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

from . import udp_protocol as proto
from .key_file import KeyFileError, load_key

__all__ = ["main", "build_parser", "run_checks", "CheckResult", "Target", "TIMEOUT_MARGIN_S",
           "CLAMP_EXCESS_NM"]

#: Allowed lateness [s] of the device-side timeout beyond the contract's value, on the device's
#: clock: the device notices at its next period and the acknowledging sample may come one period
#: after the command arrived, so a few periods of a 1-10 ms device; 50 ms leaves room for a
#: device that checks its timeout at a slower, 10-20 ms housekeeping rate.
TIMEOUT_MARGIN_S = 0.05
#: How far above the device's limit the clamp check asks [N m]: clearly beyond any rounding of
#: the f32 limit, small enough that a device without a clamp is not asked for much more.
CLAMP_EXCESS_NM = 2.0
#: How many samples after a refused packet the device must keep showing it was refused.
_JUDGE_SAMPLES = 5
#: Samples a judged window starts with that may predate the packet judged, although the host's
#: queue was drained right before it was sent (Host.send_fresh): the one of the device's
#: period in progress when the packet arrived (a device reads its commands once a period,
#: before it sends that period's sample).
_IN_FLIGHT_SAMPLES = 1
#: How long an answer the device owes is waited for [s]: it comes within a period or two
#: (1-10 ms); this only bounds a hang (host builds of a device were starved for 1-3.6 s at a
#: time at load 23-30 on the 2-core development machine).
_ANSWER_TIMEOUT_S = 10.0
#: How long a datagram that must stay unanswered is waited for [s] where no later answer can
#: stand in as a fence (the foreign address's hello, the second port).
_QUIET_S = 0.5
#: The foreign sender's address on loopback (the whole 127/8 is local on Linux).
_LOOPBACK_FOREIGN = "127.0.0.2"


@dataclass(frozen=True)
class CheckResult:
    name: str
    passed: bool
    detail: str


class Target:
    """The device under test: its address, and how to restart it (None: the checker cannot)."""

    def __init__(self, address: tuple[str, int], restart_command: str | None = None):
        self.address = address
        self._restart_command = restart_command

    @property
    def can_restart(self) -> bool:
        return self._restart_command is not None

    def restart(self, while_off=lambda: None) -> None:
        """Restart the device; returns once it may be listening again. ``while_off`` runs once
        the old boot sends no more (here: before the command; a power cut is immediate)."""
        while_off()
        subprocess.run(self._restart_command, shell=True, check=True, timeout=120)

    def close(self) -> None:
        pass


def _stop_with_parent(parent_pid: int):
    """A ``preexec_fn``: the spawned device gets SIGTERM (its orderly stop) when the checker
    dies, whatever killed it (``PR_SET_PDEATHSIG``), so a killed checker leaves no device
    streaming on its own; if the checker died before this ran, the device stops at once."""
    import ctypes
    prctl = ctypes.CDLL(None, use_errno=True).prctl

    def set_death_signal():
        prctl(1, int(signal.SIGTERM), 0, 0, 0)            # 1: PR_SET_PDEATHSIG
        if os.getppid() != parent_pid:
            os.kill(os.getpid(), signal.SIGTERM)
    return set_death_signal


class SpawnedTarget(Target):
    """A host build of a device, started by the checker (``--spawn``)."""

    def __init__(self, command: list[str], key_file: str, startup_timeout_s: float = 120.0):
        self._command, self._key_file, self._timeout = command, key_file, startup_timeout_s
        self._folder = tempfile.mkdtemp(prefix="flexlink-device-check-")
        self._proc: subprocess.Popen | None = None
        super().__init__(("127.0.0.1", self._start(0)))

    @property
    def can_restart(self) -> bool:
        return True

    def _start(self, port: int) -> int:
        ready = os.path.join(self._folder, "ready.json")
        if os.path.exists(ready):
            os.unlink(ready)
        out = open(os.path.join(self._folder, "device.out"), "ab")
        self._proc = subprocess.Popen([*self._command, "--port", str(port), "--key-file",
                                       self._key_file, "--ready-file", ready],
                                      stdout=out, stderr=subprocess.STDOUT,
                                      preexec_fn=_stop_with_parent(os.getpid()))
        out.close()
        from flexlink_common.ready_file import wait_for_ready_file
        info = wait_for_ready_file(ready, self._timeout, pid=self._proc.pid,
                                   alive=lambda: self._proc.poll() is None)
        if info is None:
            with open(os.path.join(self._folder, "device.out"), errors="replace") as f:
                text = f.read()[-2000:]
            self.close()
            raise RuntimeError(f"the device {shlex.join(self._command)} did not write its ready "
                               f"file within {self._timeout:g} s; its output:\n{text}")
        return int(info["port"])

    def restart(self, while_off=lambda: None) -> None:
        self._proc.send_signal(signal.SIGKILL)     # a power cut: nothing saved on the way out
        self._proc.wait(10)
        while_off()
        self._start(self.address[1])

    def close(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGINT)
            try:
                self._proc.wait(10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(5)
        shutil.rmtree(self._folder, ignore_errors=True)


@dataclass
class _Session:
    number: int
    key: bytes
    boot_nonce: bytes
    torque_limit: float
    timeout_us: int


class _Host:
    """The checker's side of the link: the host's socket, a second port, a foreign address."""

    def __init__(self, device: tuple[str, int], key: bytes, bind: str, foreign_bind: str | None):
        self.device, self.key = device, key
        self.main = self._socket(bind)
        self.other = self._socket(bind)
        self.foreign = self._socket(foreign_bind) if foreign_bind else None
        self.session: _Session | None = None
        self.seq = 0
        self.bad = 0
        self.recording: list[bytes] | None = None   # datagrams sent, while recording

    @staticmethod
    def _socket(bind: str) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((bind, 0))
        s.setblocking(False)
        return s

    def close(self):
        for s in (self.main, self.other, self.foreign):
            if s is not None:
                s.close()

    def send(self, data: bytes, sock: socket.socket | None = None) -> None:
        (sock or self.main).sendto(data, self.device)
        if self.recording is not None and (sock or self.main) is self.main:
            self.recording.append(data)

    def send_fresh(self, data: bytes, sock: socket.socket | None = None) -> None:
        """Send ``data`` after reading away every sample queued on the main socket, so the
        samples read next were sent after it (but for :data:`_IN_FLIGHT_SAMPLES`). Without the
        drain, a checker that fell behind judged samples the device sent before it got the
        packet: a device that took a 2^31 seq jump passed at load ~10."""
        self.drain()
        self.send(data, sock)

    def command(self, torque: float, enable: bool, seq: int | None = None,
                session: _Session | None = None) -> bytes:
        """A command of the current session (next seq unless given)."""
        if seq is None:
            self.seq = (self.seq + 1) % (1 << 32)
            seq = self.seq
        s = session or self.session
        return proto.encode_command(proto.CommandPacket(
            seq, time.monotonic_ns() // 1000, torque, proto.COMMAND_ENABLE if enable else 0,
            s.number), s.key)

    def receive(self, timeout: float, sock: socket.socket | None = None):
        """The next datagram from the device within ``timeout`` s: (time, data) or None."""
        sock = sock or self.main
        deadline = time.monotonic() + timeout
        while True:
            remaining = max(0.0, deadline - time.monotonic())   # 0: poll once (drain)
            if not select.select([sock], [], [], remaining)[0]:
                return None
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                continue
            if addr == self.device:
                return time.monotonic(), data
            if time.monotonic() > deadline:
                return None

    def drain(self, sock: socket.socket | None = None) -> None:
        while self.receive(0.0, sock) is not None:
            pass

    def samples(self, count: int, timeout: float, sock: socket.socket | None = None,
                session: _Session | None = None):
        """Up to ``count`` samples of ``session`` (the current one) within ``timeout`` s."""
        s = session or self.session
        out, deadline = [], time.monotonic() + timeout
        while len(out) < count:
            got = self.receive(deadline - time.monotonic(), sock)
            if got is None:
                break
            t, data = got
            try:
                if proto.packet_session(data, proto.KIND_SAMPLE) == s.number:
                    out.append((t, proto.decode_sample(data, s.key)))
            except proto.ProtocolError:
                self.bad += 1
            if t > deadline:      # a stream of other datagrams must not hold the caller
                break
        return out

    def window(self, count: int, timeout: float, decisive, elsewhere=None):
        """Up to ``count`` samples of the current session on the host's port within
        ``timeout`` s, ending early at the first that is ``decisive`` or at the first sample
        from the device on ``elsewhere`` (a socket that must get none): (samples, that
        datagram or None). A verdict needs no more samples than the one that decides it."""
        out = []
        socks = [self.main] + ([elsewhere] if elsewhere not in (None, self.main) else [])
        deadline = time.monotonic() + timeout
        while len(out) < count:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not select.select(socks, [], [], remaining)[0]:
                break
            if len(socks) > 1:
                got = self.receive(0.0, elsewhere)
                if got is not None and len(got[1]) > 3 and got[1][3] == proto.KIND_SAMPLE:
                    return out, got
            for t, s in self.samples(1, 0.0):
                out.append((t, s))
                if decisive(s):
                    return out, None
        return out, None

    def first(self, predicate, timeout: float, sock=None):
        """The first sample of the session within ``timeout`` s for which ``predicate`` holds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, s in self.samples(1, deadline - time.monotonic(), sock):
                if predicate(s):
                    return t, s
        return None

    def challenge(self, host_nonce: bytes, timeout: float, sock=None) -> proto.Challenge | None:
        """The device's authenticated challenge answering ``host_nonce`` within ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            got = self.receive(deadline - time.monotonic(), sock)
            if got is None:
                return None
            try:
                ch = proto.decode_challenge(got[1], self.key)
                if ch.host_nonce == host_nonce:
                    return ch
            except proto.ProtocolError:
                pass
            if got[0] > deadline:
                return None

    def handshake(self, sock=None, hello: bytes | None = None) -> proto.Challenge | None:
        """Hello -> challenge -> the session's first command (seq 1, disabled). None: no answer."""
        nonce = secrets.token_bytes(proto.NONCE_SIZE)
        data = hello or proto.encode_hello(proto.Hello(nonce), self.key)
        if hello is not None:
            nonce = proto.decode_hello(hello, self.key).host_nonce
        self.drain(sock)
        self.send(data, sock)
        ch = self.challenge(nonce, _ANSWER_TIMEOUT_S, sock)
        if ch is None:
            return None
        self.session = _Session(ch.session, proto.session_key(self.key, ch.boot_nonce, ch.session,
                                                              nonce),
                                ch.boot_nonce, ch.torque_limit, ch.timeout_us)
        self.seq = 0
        self.send(self.command(0.0, False), sock)
        return ch


def _resign(key: bytes, data: bytes) -> bytes:
    return data[:-proto.MAC_SIZE] + proto.mac(key, data[:-proto.MAC_SIZE])


def run_checks(target: Target, key: bytes, bind: str = "127.0.0.1",
               foreign_bind: str | None = None, torque: float = 0.0) -> list[CheckResult]:
    """Run every check against ``target``; return the results in order."""
    host = _Host(target.address, key, bind, foreign_bind)
    results: list[CheckResult] = []

    def record(name, passed, detail):
        results.append(CheckResult(name, bool(passed), detail))

    def feed(value=torque, sock=None):
        """A valid enabled command (keeps the device's timeout from firing); returns its seq."""
        host.drain(sock)
        host.send(host.command(value, True), sock)
        return host.seq

    def acked(seq, sock=None, timeout=_ANSWER_TIMEOUT_S):
        return host.first(lambda s: s.last_command_seq == seq, timeout, sock)

    def refused(name, make, sock=None, what="", ahead=2):
        """Send ``make(marker)`` (a command a correct device drops, seq ``marker`` = ``ahead``
        past the last valid one), then a valid command with seq ``marker - 1``: a device that
        took the marker refuses that one as older, so it is never acknowledged."""
        last = feed()
        if acked(last) is None:
            record(name, False, f"the valid command before it (seq {last}) was never acknowledged")
            return
        marker = (last + ahead) % (1 << 32)
        host.send_fresh(make(marker), sock)
        # A sample acknowledging the marker, or one sent to the marker's sender, is a failure
        # at once: no fence is needed then (it would only time out).
        window, stray = host.window(_JUDGE_SAMPLES + _IN_FLIGHT_SAMPLES, _ANSWER_TIMEOUT_S,
                                    lambda s: s.last_command_seq == marker, elsewhere=sock)
        bad = [s for _, s in window if s.last_command_seq == marker]
        if bad or stray:
            record(name, False, f"{what}: accepted (last_command_seq {marker})" if bad else
                   f"{what}: samples went to its sender {sock.getsockname()[0]}:"
                   f"{sock.getsockname()[1]}")
            host.seq = marker
            return
        host.seq = (marker - 2) % (1 << 32)
        fence = feed()
        fenced = acked(fence)
        if fenced is None:
            record(name, False, f"{what}: the next valid command (seq {fence}) was never "
                                f"acknowledged: the device took the refused one, or stopped "
                                f"streaming to the host")
        else:
            record(name, True, f"{what}: dropped; the next valid command (seq {fence}) acknowledged")
        host.seq = marker      # the next valid command is ahead of the marker either way

    def disabled(edit=lambda d: d, session=None):
        """``make`` for :func:`refused`: a disabling command with the marker seq, edited."""
        return lambda m: edit(host.command(0.0, False, seq=m, session=session))

    try:
        # 1. the handshake and the session's first samples.
        host.recording = []
        ch = host.handshake()
        if ch is None:
            record("handshake", False, f"no authenticated challenge answering the hello within "
                   f"{_ANSWER_TIMEOUT_S:g} s (wrong key, wrong address, or not protocol v3)")
            return results
        first_session = host.session
        record("handshake", ch.timeout_us == round(proto.DEVICE_TIMEOUT_S * 1e6)
               and ch.torque_limit > 0 and ch.session >= 1,
               f"session {ch.session}, boot nonce {ch.boot_nonce[:4].hex()}..., torque limit "
               f"{ch.torque_limit:g} N m, timeout {ch.timeout_us / 1000:g} ms (contract "
               f"{proto.DEVICE_TIMEOUT_S * 1e3:g} ms)")
        got = acked(1)
        if got is None:
            record("session start", False, "no sample of the new session acknowledged its first "
                   f"command within {_ANSWER_TIMEOUT_S:g} s ({host.bad} failed the MAC or were "
                   f"malformed)")
            return results
        record("session start", not got[1].status & proto.STATUS_DRIVE_ENABLED
               and got[1].applied_torque == 0.0,
               f"samples of session {ch.session} acknowledge seq 1; drive "
               f"{'ENABLED' if got[1].status & proto.STATUS_DRIVE_ENABLED else 'disabled'}, "
               f"applied {got[1].applied_torque:g} N m")
        stream = host.samples(50, _ANSWER_TIMEOUT_S)
        seqs = [s.seq for _, s in stream]
        steps = [proto.seq_delta(b, a) for a, b in zip(seqs, seqs[1:])]
        dts = [b.device_time_us - a.device_time_us for (_, a), (_, b) in zip(stream, stream[1:])]
        period_us = sorted(dts)[len(dts) // 2] if dts else 0
        record("sample stream", len(stream) > 1 and all(d >= 1 for d in steps)
               and all(d > 0 for d in dts) and host.bad == 0,
               f"{len(stream)} authenticated samples, seq steps {sorted(set(steps))[:4]}, "
               f"device time steps {min(dts, default=0)}..{max(dts, default=0)} us (period "
               f"{period_us / 1000:.3g} ms), {host.bad} failed the MAC")

        # 2. a valid enabled command is applied; beyond the limit it is clamped.
        seq = feed()
        got = acked(seq)
        ok = (got is not None and got[1].status & proto.STATUS_DRIVE_ENABLED
              and abs(got[1].applied_torque - torque) <= 1e-3 + 1e-6 * abs(torque))
        record("valid command applied", ok, "no sample acknowledged it" if got is None else
               f"last_command_seq {got[1].last_command_seq}, status {got[1].status:#06x}, "
               f"applied {got[1].applied_torque:.4g} N m (requested {torque:g})")
        for _ in range(5):           # a short recording of this session, for the restart check
            feed()
        acked(host.seq)
        recording, host.recording = host.recording, None
        limit = ch.torque_limit
        seen = []
        for sign in (1.0, -1.0):
            seq = feed(sign * (limit + CLAMP_EXCESS_NM))
            got = acked(seq)
            seen.append(got[1] if got else None)
        seq = feed()
        acked(seq)
        # The f32 limit, to its rounding.
        ok = all(s is not None and abs(abs(s.applied_torque) - limit) <= 1e-5 * limit
                 and math.copysign(1.0, s.applied_torque) == sign
                 and s.status & proto.STATUS_TORQUE_SATURATED
                 for s, sign in zip(seen, (1.0, -1.0)))
        record("torque clamp", ok, "; ".join(
            f"requested {sign * (limit + CLAMP_EXCESS_NM):+g} N m: " +
            ("never acknowledged" if s is None else
             f"applied {s.applied_torque:+.4g} N m, TORQUE_SATURATED "
             f"{'set' if s.status & proto.STATUS_TORQUE_SATURATED else 'clear'}")
            for s, sign in zip(seen, (1.0, -1.0))) + f" (limit {limit:g} N m)")

        # 3. forged: right layout, wrong MAC; another pre-shared key.
        flip = lambda d: d[:-1] + bytes([d[-1] ^ 0x01])     # noqa: E731
        refused("forged MAC", disabled(flip), what="a command with one MAC bit flipped")
        other_key = bytes(b ^ 0x5A for b in key)
        other = _Session(host.session.number, proto.session_key(
            other_key, host.session.boot_nonce, host.session.number, b"\0" * proto.NONCE_SIZE),
            b"", 0.0, 0)
        refused("wrong key", disabled(session=other),
                what="a command under a session key from another pre-shared key")

        # 4. replays and the sequence rule.
        host.drain()
        old = host.command(0.0, False)
        old_seq = host.seq
        host.send(old)
        acked(old_seq)
        last = feed()
        acked(last)
        host.send_fresh(old)
        window = host.samples(_JUDGE_SAMPLES + _IN_FLIGHT_SAMPLES, _ANSWER_TIMEOUT_S)
        record("replayed command", window and all(s.last_command_seq == last for _, s in window),
               f"command seq {old_seq} sent again after seq {last}: " +
               ("the device stopped streaming" if not window else
                f"samples then show last_command_seq {window[-1][1].last_command_seq}"))
        refused("seq jump of 2^31", disabled(), ahead=2**31,
                what="a command 2^31 ahead of the last one")

        # 5. malformed packets (valid MACs under the session key where there is one).
        sk = host.session.key
        cases = [
            ("short packet", lambda d: d[:-1]),
            ("bad magic", lambda d: _resign(sk, b"XF" + d[2:])),
            ("version 2", lambda d: _resign(sk, d[:2] + b"\x02" + d[3:])),
            ("wrong kind", lambda d: _resign(sk, d[:3] + b"\x01" + d[4:])),
            ("NaN torque", lambda d: _resign(sk, d[:20] + struct.pack("<f", math.nan) + d[24:])),
            ("infinite torque", lambda d: _resign(sk, d[:20] + struct.pack("<f", math.inf) + d[24:])),
        ]
        for label, edit in cases:
            refused(f"malformed: {label}", disabled(edit),
                    what=label if label == "short packet" else label + " (valid MAC)")
        unknown = _Session(host.session.number + 7, proto.session_key(
            key, host.session.boot_nonce, host.session.number + 7, b"\1" * proto.NONCE_SIZE),
            b"", 0.0, 0)
        refused("unknown session", disabled(session=unknown),
                what=f"session {unknown.number}, never opened")

        # 6. only the configured host address is served.
        if host.foreign is None:
            record("foreign address", False, "not run: give --foreign-bind ADDR, a second local "
                   "address that is not the device's configured host")
        else:
            nonce = secrets.token_bytes(proto.NONCE_SIZE)
            host.send(proto.encode_hello(proto.Hello(nonce), key), host.foreign)
            answered = host.challenge(nonce, _QUIET_S, host.foreign)
            before = len(results)
            refused("foreign address", disabled(), sock=host.foreign,
                    what=f"a valid command from {host.foreign.getsockname()[0]}")
            strays = host.samples(1, 0.05, sock=host.foreign)
            if answered is not None or strays:
                results[before] = CheckResult("foreign address", False, (
                    "a hello from the foreign address was answered" if answered is not None
                    else "samples went to the foreign address"))
            elif results[before].passed:
                results[before] = CheckResult("foreign address", True,
                                              results[before].detail + "; its hello unanswered")

        # 7. samples go to the host's port only, never to the sender of a refused datagram:
        # a forged command and a malformed datagram from a second port, each followed by a
        # valid command from the host's port. Once that one is acknowledged there, any sample
        # the device sent to the second port in between has arrived (the device sends in order).
        host.drain(host.other)
        before = len(results)
        refused("stream destination", disabled(flip), sock=host.other,
                what="a forged command from a second port")
        refused("stream destination", lambda m: b"FX\x03\x02", sock=host.other,
                what="a malformed datagram from a second port")
        strays = host.samples(1, 0.0, sock=host.other)
        first, second = results[before:]
        del results[before:]
        record("stream destination", first.passed and second.passed and not strays,
               "samples went to the second port" if strays else
               first.detail if not first.passed else second.detail if not second.passed else
               "none to the second port; both dropped")

        # 8. host restart: a new handshake opens a new session of the same boot ...
        previous = host.session
        host.recording = []          # this session is the one recorded for the restart check
        ch = host.handshake()
        last_recording, host.recording = host.recording, None
        last_session = host.session
        got = acked(1) if ch is not None else None
        record("host restart", got is not None and ch.session > previous.number
               and ch.boot_nonce == previous.boot_nonce,
               "no challenge" if ch is None else
               f"new session {ch.session} (was {previous.number}), boot nonce "
               f"{'unchanged' if ch.boot_nonce == previous.boot_nonce else 'CHANGED'}, "
               + ("seq 1 acknowledged" if got else "its first command never acknowledged"))
        # ... the earlier session is then refused, even with a seq far ahead ...
        refused("earlier session", disabled(session=previous), ahead=1000,
                what=f"session {previous.number}, 1000 ahead, after the new handshake")
        # ... and a replayed hello and commands of the first session open nothing.
        last = feed()
        acked(last)
        host.drain()
        for data in recording:
            host.send(data)
        window = host.samples(_JUDGE_SAMPLES + _IN_FLIGHT_SAMPLES, _ANSWER_TIMEOUT_S)
        old = host.samples(1, 0.05, session=first_session)
        record("replayed handshake", window and not old
               and all(s.last_command_seq == last for _, s in window),
               f"the first session's hello and {len(recording) - 1} commands sent again: " +
               ("samples of that session came back" if old else
                "the device stopped streaming" if not window else
                f"ignored, samples still acknowledge seq {window[-1][1].last_command_seq}"))

        # 9. the device-side timeout: stop commanding and time the zero.
        t_last = time.monotonic()    # just before the last command is sent: the bound's start
        host.recording = last_recording
        seq = feed()
        host.recording = None
        got = acked(seq)
        if got is None:
            record("device timeout", False, "the last command was never acknowledged")
        else:
            def timed_out(s):
                return (s.status & proto.STATUS_COMMAND_TIMEOUT
                        and not s.status & proto.STATUS_DRIVE_ENABLED and s.applied_torque == 0.0)
            bound = proto.DEVICE_TIMEOUT_S + TIMEOUT_MARGIN_S

            def past_bound(s):       # on the device's clock: the verdict is in
                return (s.device_time_us - got[1].device_time_us) * 1e-6 > bound
            hit = host.first(lambda s: timed_out(s) or past_bound(s), bound + _ANSWER_TIMEOUT_S)
            if hit is None or not timed_out(hit[1]):
                record("device timeout", False, f"no COMMAND_TIMEOUT with zero torque and the drive "
                       + (f"disabled within {bound + _ANSWER_TIMEOUT_S:g} s of the last command"
                          if hit is None else f"disabled {bound * 1e3:.0f} ms (device clock) "
                          f"after the last command (contract {proto.DEVICE_TIMEOUT_S * 1e3:.0f} "
                          f"ms + {TIMEOUT_MARGIN_S * 1e3:.0f} ms margin)"))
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

        # 10. a restart: the recording of the last session is replayed to the fresh boot.
        _restart_checks(target, host, last_recording, last_session, record)
    finally:
        try:
            if host.session is not None:
                host.send(host.command(0.0, False))      # leave the drive disabled
        except OSError:
            pass
        host.close()
    return results


def _restart_checks(target, host, recording, recorded, record) -> None:
    """Restart the device, replay ``recording`` (the hello and commands of session
    ``recorded``, the last one before the restart) to the fresh boot, then handshake anew.

    Judged by order, not by quiet time: the device reads the replay before the new hello, so
    anything it does with the replay reaches the host before the new session's first sample."""
    names = ("replay after restart", "restart behaviour")
    if not target.can_restart:
        for name in names:
            record(name, False, "not run: give --restart-command CMD (a command that restarts "
                   "the device) or --spawn")
        return
    before = host.session
    target.restart(while_off=host.drain)     # what the old boot sent is not the new one's
    for data in recording:
        host.send(data)
    nonce = secrets.token_bytes(proto.NONCE_SIZE)
    ch, got, seen = None, None, []
    deadline = time.monotonic() + _ANSWER_TIMEOUT_S
    hello_at = -math.inf
    while got is None and time.monotonic() < deadline:
        if ch is None and time.monotonic() - hello_at > 1.0:    # a device still booting
            host.send(proto.encode_hello(proto.Hello(nonce), host.key))
            hello_at = time.monotonic()
        r = host.receive(min(1.0, max(0.0, deadline - time.monotonic())))
        if r is None:
            continue
        data = r[1]
        if ch is None:
            try:
                answer = proto.decode_challenge(data, host.key)
            except proto.ProtocolError:
                seen.append(data)
                continue
            if answer.host_nonce != nonce:
                continue             # the answer to the replayed hello
            ch = answer
            host.session = _Session(ch.session, proto.session_key(
                host.key, ch.boot_nonce, ch.session, nonce), ch.boot_nonce, ch.torque_limit,
                ch.timeout_us)
            host.seq = 0
            host.send(host.command(0.0, False))
            # The acknowledgement is a second answer the device owes: its own bound, not what
            # the boot and the challenge left of the first. (A C device's check at load ~20
            # failed here, unacknowledged; how late its challenge came was not recorded, so
            # the message below now says it.)
            challenged_after = _ANSWER_TIMEOUT_S - (deadline - time.monotonic())
            deadline = time.monotonic() + _ANSWER_TIMEOUT_S
            continue
        try:
            if proto.packet_session(data, proto.KIND_SAMPLE) == ch.session:
                s = proto.decode_sample(data, host.session.key)
                if s.last_command_seq == 1:
                    got = s
                continue
        except proto.ProtocolError:
            pass
        seen.append(data)
    samples_seen = [d for d in seen if len(d) > 3 and d[3] == proto.KIND_SAMPLE]
    replayed = []
    for d in samples_seen:
        try:
            if proto.packet_session(d, proto.KIND_SAMPLE) == recorded.number:
                replayed.append(proto.decode_sample(d, recorded.key))
        except proto.ProtocolError:
            pass
    seqs = sorted({proto.decode_command(d, recorded.key).seq for d in recording[1:]})
    record(names[0], not replayed,
           (f"samples of the recorded session came back (last_command_seq "
            f"{replayed[-1].last_command_seq}, applied {replayed[-1].applied_torque:g} N m)"
            if replayed else f"the recorded hello and commands seq {seqs[0]}..{seqs[-1]} opened "
            f"nothing"))
    problems = []
    if samples_seen:
        problems.append(f"it sent {len(samples_seen)} samples before a handshake of the new boot")
    if ch is None:
        problems.append("no challenge after the restart")
    else:
        if ch.boot_nonce == before.boot_nonce:
            problems.append("the same boot nonce as before the restart")
        if ch.session != 2:       # the replayed hello was the boot's first (session 1)
            problems.append(f"session {ch.session} for the second hello of the boot, not 2")
        if got is None:
            problems.append(f"the new session's first command never acknowledged (within "
                            f"{_ANSWER_TIMEOUT_S:g} s of the challenge, which came "
                            f"{challenged_after:.1f} s after the replay)")
        elif got.status & proto.STATUS_DRIVE_ENABLED or got.applied_torque != 0.0:
            problems.append("the drive enabled before any enabling command")
    record(names[1], not problems, "; ".join(problems) if problems else
           f"silent until the handshake; new boot nonce {ch.boot_nonce[:4].hex()}... (was "
           f"{before.boot_nonce[:4].hex()}...), session 2 (the replayed hello had 1), drive "
           f"disabled")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="flexlink-device-check", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Exit status: 0 every check passed, 1 a check failed, "
                                        "2 bad arguments or key file.")
    ap.add_argument("device", metavar="HOST:PORT", nargs="?",
                    help="the device's IPv4 address and UDP port (or --spawn)")
    ap.add_argument("--spawn", metavar="CMD", default=None,
                    help="start the device here: CMD --port P --key-file K --ready-file F "
                         "(a host build: udp_emulator, build/firmware/flexlink_device)")
    ap.add_argument("--key-file", required=True,
                    help="the pre-shared key file (64 hex characters, mode 0600)")
    ap.add_argument("--bind", default=None,
                    help="local IPv4 address to send from: the device's configured host address "
                         "(default 127.0.0.1 for a loopback device, else chosen by the system)")
    ap.add_argument("--foreign-bind", default=None,
                    help="a second local IPv4 address, not the device's host, for the foreign "
                         f"address check (default {_LOOPBACK_FOREIGN} for a loopback device)")
    ap.add_argument("--restart-command", default=None, metavar="CMD",
                    help="shell command that restarts the device (power cycle), for the restart "
                         "checks; it must return once the device may be listening again")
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
        if (args.device is None) == (args.spawn is None):
            raise ValueError("give the device as HOST:PORT or as --spawn CMD (one of them)")
        if args.spawn is not None and args.restart_command is not None:
            raise ValueError("--restart-command is for a device given by address; a --spawn "
                             "device is restarted by the checker")
        device = _parse_device(args.device) if args.device else ("127.0.0.1", 0)
        loopback = ipaddress.IPv4Address(device[0]).is_loopback
        bind = args.bind or ("127.0.0.1" if loopback else "0.0.0.0")
        foreign = args.foreign_bind or (_LOOPBACK_FOREIGN if loopback else None)
        for value in (bind, foreign):
            if value is not None:
                ipaddress.IPv4Address(value)
        if foreign is not None and foreign == bind:
            raise ValueError(f"--foreign-bind must differ from the host address {bind}")
        if not math.isfinite(args.torque) or abs(args.torque) > 1.0:
            raise ValueError(f"--torque must be finite and within +-1 N m (a check, not a test "
                             f"of the drive), got {args.torque}")
        key = load_key(args.key_file)
    except (ValueError, KeyFileError) as exc:
        print(f"flexlink-device-check: {exc}", file=sys.stderr)
        return 2
    try:
        target = (SpawnedTarget(shlex.split(args.spawn), args.key_file) if args.spawn
                  else Target(device, args.restart_command))
    except (RuntimeError, OSError) as exc:
        print(f"flexlink-device-check: {exc}", file=sys.stderr)
        return 2
    try:
        results = run_checks(target, key, bind, foreign, args.torque)
    finally:
        target.close()
    width = max(len(r.name) for r in results)
    print(f"flexlink-device-check {target.address[0]}:{target.address[1]} (protocol v{proto.VERSION})")
    for r in results:
        print(f"  {'PASS' if r.passed else 'FAIL'}  {r.name:<{width}}  {r.detail}")
    failed = [r.name for r in results if not r.passed]
    print(f"{len(results) - len(failed)} of {len(results)} checks passed"
          + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
