"""The C reference device (``firmware/``): its unit tests, and its host build over real UDP.

1. ``make firmware``'s build, into a temporary folder, with the flags the contract asks of a lab
   (``gcc -std=c99 -Wall -Wextra -Werror -pedantic``), then the unit-test binary: SHA-256 against
   FIPS 180-4's examples, HMAC-SHA256 against RFC 4231's cases 1-7, protocol v3's test vectors
   and window decisions from docs/hardware.md, the device timeout, clamp, limits and faults, the
   device state machine over a fake board. Skipped only where gcc is missing (it is on every
   machine this project runs on, CI included).
2. ``build/firmware/flexlink_device`` on loopback against the simulated rig (``flexlink_sim.
   rig_pipe``), driven by a host written in this file from the contract's text alone (hashlib,
   hmac, struct: a second formulation, independent of ``flexlink_hw.udp_protocol`` and of the C
   code): the handshake, the sample stream, the clamp at the device's limit, the timeout by
   elapsed device time, a foreign address, and a reboot fed the recording of the boot before.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import select
import shutil
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flexlink_ros.child_process import ChildProcess
from flexlink_common.ready_file import wait_for_ready_file

REPO = Path(__file__).resolve().parents[2]
GCC = shutil.which("gcc")
pytestmark = pytest.mark.skipif(GCC is None, reason="gcc is not installed: the C reference "
                                "device cannot be built (docs/firmware.md needs a C99 compiler)")
#: The rig process imports the model and loads its numba kernels: seconds on a loaded machine.
STARTUP_TIMEOUT_S = 120.0
TIMEOUT_US = 100_000          # the contract's device command timeout
TORQUE_LIMIT = 10.0           # the contract's L
STATUS_DRIVE_ENABLED, STATUS_COMMAND_TIMEOUT, STATUS_TORQUE_SATURATED = 1, 1 << 4, 1 << 5


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> Path:
    """The library, unit tests and host build, made with the firmware Makefile (the same rules
    as ``make firmware``) into a fresh folder."""
    out = tmp_path_factory.mktemp("firmware")
    done = subprocess.run(["make", "-C", str(REPO / "firmware"), f"O={out}"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"the firmware build failed:\n{done.stdout}\n{done.stderr}"
    assert "-std=c99 -Wall -Wextra -Werror -pedantic" in done.stdout
    return out


def test_unit_tests_pass(build):
    done = subprocess.run([str(build / "fl_unit_tests")], capture_output=True, text=True,
                          timeout=120)
    print(done.stdout)
    assert done.returncode == 0, done.stdout
    lines = done.stdout.splitlines()
    # every group ran (a test list that lost one would still exit 0)
    for name in ("test_sha256_fips_examples", "test_hmac_rfc4231", "test_vector_commands_sample",
                 "test_window_vectors", "test_safety_timeout_elapsed_time", "test_safety_clamp",
                 "test_device_new_session_and_restart", "test_device_limits_in_samples"):
        assert f"PASS {name}" in lines
    assert lines[-1].endswith(" 0 failed checks, 0 failed tests")


def test_a_broken_hash_fails_the_unit_tests(build, tmp_path):
    """The runner can fail: one round constant of SHA-256 changed makes the vectors fail."""
    src = tmp_path / "firmware"
    shutil.copytree(REPO / "firmware", src)
    sha = src / "src" / "fl_sha256.c"
    sha.write_text(sha.read_text().replace("0x428a2f98u", "0x428a2f99u"))
    subprocess.run(["make", "-C", str(src), f"O={tmp_path / 'out'}", str(tmp_path / "out" /
                    "fl_unit_tests")], check=True, capture_output=True, timeout=300)
    done = subprocess.run([str(tmp_path / "out" / "fl_unit_tests")], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 1
    assert "FAIL test_sha256_fips_examples" in done.stdout
    assert "FAIL test_hmac_rfc4231" in done.stdout


# ---------------------------------------------------------------- a v3 host from the contract
def _mac(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:16]


class _Host:
    """The host side of docs/hardware.md's protocol v3, as much as these tests need."""

    def __init__(self, key: bytes, port: int, bind: str = "127.0.0.1"):
        self.key, self.device = key, ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind, 0))
        self.sent: list[bytes] = []          # everything sent: the "recording"
        self.seq = 0
        self.session = self.sk = self.boot_nonce = None

    def close(self):
        self.sock.close()

    def send(self, data: bytes):
        self.sent.append(data)
        self.sock.sendto(data, self.device)

    def receive(self, timeout: float):
        """The next datagram from the device within ``timeout`` s, or None."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            if select.select([self.sock], [], [], left)[0]:
                data, addr = self.sock.recvfrom(2048)
                if addr == self.device:
                    return data
        return None

    def handshake(self, timeout: float = 10.0):
        nonce = secrets.token_bytes(16)
        body = b"FX\x03\x03" + nonce + bytes(4)
        self.send(body + _mac(self.key, body))
        deadline = time.monotonic() + timeout
        while (data := self.receive(deadline - time.monotonic())) is not None:
            if len(data) == 64 and data[3] == 4 and data[24:40] == nonce:
                break
        assert data is not None, "no challenge answered the hello"
        assert data[:4] == b"FX\x03\x04" and hmac.compare_digest(_mac(self.key, data[:48]), data[48:])
        boot_nonce, session = data[4:20], struct.unpack_from("<I", data, 20)[0]
        torque_limit, timeout_us = struct.unpack_from("<fI", data, 40)
        assert (torque_limit, timeout_us) == (TORQUE_LIMIT, TIMEOUT_US)
        self.boot_nonce, self.session, self.seq = boot_nonce, session, 0
        self.sk = hmac.new(self.key, b"flexlink v3 session key" + boot_nonce
                           + struct.pack("<I", session) + nonce, hashlib.sha256).digest()
        return boot_nonce, session

    def command(self, torque: float, enable: bool) -> int:
        self.seq += 1
        body = struct.pack("<2sBBIIQfHH", b"FX", 3, 2, self.session, self.seq,
                           time.monotonic_ns() // 1000, torque, int(enable), 0)
        self.send(body + _mac(self.sk, body))
        return self.seq

    def samples_until(self, done, timeout: float = 10.0) -> list[dict]:
        """Authenticated samples of the session until ``done(samples)`` holds."""
        out, deadline = [], time.monotonic() + timeout
        while not done(out):
            data = self.receive(deadline - time.monotonic())
            assert data is not None, f"timed out after {timeout} s with {len(out)} samples"
            if len(data) != 56 or data[3] != 1:
                continue
            assert hmac.compare_digest(_mac(self.sk, data[:40]), data[40:]), "bad sample MAC"
            (session, seq, t_us, count, volts, status, _, ack, applied) = struct.unpack_from(
                "<IIQIfHHIf", data, 4)
            assert session == self.session
            out.append(dict(seq=seq, t_us=t_us, count=count, status=status, ack=ack,
                            applied=applied))
        return out


@pytest.fixture
def key_path(tmp_path) -> Path:
    path = tmp_path / "rig.key"
    path.write_text(secrets.token_hex(32) + "\n")
    path.chmod(0o600)
    return path


def _start(build: Path, key_path: Path, folder: Path, port: int = 0, *extra: str):
    """flexlink_device on 127.0.0.1 with its rig process; (child, port) once its ready file
    (the udp_emulator format) is there."""
    ready = folder / "device.ready"
    ready.unlink(missing_ok=True)
    child = ChildProcess([build / "flexlink_device", "--port", str(port), "--key-file", key_path,
                          "--ready-file", ready, "--python", sys.executable,
                          "--log", folder / "device.jsonl", *extra])
    values = wait_for_ready_file(ready, STARTUP_TIMEOUT_S, pid=child.pid,
                                 alive=lambda: child.poll() is None)
    assert values is not None, f"flexlink_device never got ready:\n{child.output}"
    assert set(values) == {"pid", "host", "port"} and values["host"] == "127.0.0.1"
    return child, int(values["port"])


def _stopped(child: ChildProcess, folder: Path) -> dict:
    assert child.stop() == 0, child.output
    events = [json.loads(line) for line in (folder / "device.jsonl").read_text().splitlines()]
    return [e for e in events if e["event"] == "stopped"][-1]


def test_host_build_session_clamp_and_timeout(build, key_path, tmp_path):
    child, port = _start(build, key_path, tmp_path)
    key = bytes.fromhex(key_path.read_text().strip())
    host = _Host(key, port)
    try:
        _, session = host.handshake()
        assert session == 1
        first = host.command(0.0, False)
        stream = host.samples_until(lambda s: len(s) >= 50)
        # the stream: seq 1, 2, ... (gaps only where the device fell behind), device time
        # strictly forward, acknowledging the session's first command, drive off
        assert stream[0]["seq"] == 1 and stream[0]["ack"] == first
        assert all(b["seq"] > a["seq"] and b["t_us"] > a["t_us"] for a, b in zip(stream, stream[1:]))
        assert all(s["applied"] == 0.0 and not s["status"] & STATUS_DRIVE_ENABLED for s in stream)
        # the encoder counter starts at 0 at boot, and the link is held at rest until the
        # drive is first enabled
        assert all(s["count"] == 0 for s in stream)
        # the clamp: 12.5 N m requested, the device applies its limit L = 10 N m
        seq = host.command(12.5, True)
        got = host.samples_until(lambda s: s and s[-1]["ack"] == seq)[-1]
        host.command(0.0, False)
        assert got["applied"] == TORQUE_LIMIT
        assert got["status"] == STATUS_DRIVE_ENABLED | STATUS_TORQUE_SATURATED
        # the timeout: enabled at zero torque, then silence. The command was accepted after the
        # last sample that did not acknowledge it and no later than the first that did, so on
        # the device's clock every sample more than 100 ms after that first one must show the
        # timeout (zero, drive off), and every sample within 100 ms of the one before must not.
        seq = host.command(0.0, True)
        window = host.samples_until(lambda s: any(x["status"] & STATUS_COMMAND_TIMEOUT
                                                  for x in s))
        ack = next(i for i, s in enumerate(window) if s["ack"] == seq)
        t_before = window[ack - 1]["t_us"] if ack > 0 else None
        t_ack = window[ack]["t_us"]
        window += host.samples_until(lambda s: len(s) >= 20)
        for s in window[ack:]:
            timed_out = bool(s["status"] & STATUS_COMMAND_TIMEOUT)
            if s["t_us"] - t_ack > TIMEOUT_US:
                assert timed_out and s["applied"] == 0.0 and not s["status"] & STATUS_DRIVE_ENABLED, s
            if t_before is not None and s["t_us"] - t_before <= TIMEOUT_US:
                assert not timed_out and s["status"] & STATUS_DRIVE_ENABLED, s
    finally:
        host.close()
    stopped = _stopped(child, tmp_path)
    assert stopped["sessions"] == 1 and stopped["unauthenticated"] == 0


def test_host_build_foreign_address_and_reboot_replay(build, key_path, tmp_path):
    """A valid hello from another address gets no answer. After a reboot (the process killed
    and started again on its port), the recording of the first boot (hello and commands, one
    enabling 2 N m) opens nothing: the challenge carries a new boot nonce, every recorded
    command fails its MAC, no sample is sent and no torque is applied."""
    child, port = _start(build, key_path, tmp_path)
    key = bytes.fromhex(key_path.read_text().strip())
    foreign = _Host(key, port, bind="127.0.0.2")
    host = _Host(key, port)
    try:
        nonce = secrets.token_bytes(16)
        body = b"FX\x03\x03" + nonce + bytes(4)
        foreign.send(body + _mac(key, body))
        boot1, _ = host.handshake()
        host.command(0.0, False)
        seq = host.command(2.0, True)
        host.samples_until(lambda s: s and s[-1]["ack"] == seq)
        host.command(0.0, False)
        assert foreign.receive(0.2) is None
        recording = list(host.sent)
    finally:
        foreign.close()
    stopped = _stopped(child, tmp_path)
    assert stopped["foreign"] == 1 and stopped["hellos"] == 1
    (tmp_path / "device.jsonl").unlink()
    child, port2 = _start(build, key_path, tmp_path, port)
    assert port2 == port
    try:
        replayer = _Host(key, port)
        for data in recording:
            replayer.send(data)
        challenge = replayer.receive(5.0)
        assert challenge is not None and challenge[3] == 4, "the replayed hello was not answered"
        assert challenge[4:20] != boot1, "the reboot kept its boot nonce"
        assert replayer.receive(0.3) is None, "the device sent something after the recording"
        replayer.close()
    finally:
        host.close()
    stopped = _stopped(child, tmp_path)
    # the 3 recorded commands: the session they name is pending, under a key nobody holds
    assert stopped["unauthenticated"] == 3 and stopped["commands"] == 0
    assert stopped["sessions"] == 0 and stopped["samples"] == 0


# ---------------------------------------------------------------- flexlink-device-check
def _checker_speaks_v3() -> bool:
    from flexlink_hw import device_check
    return hasattr(device_check, "SpawnedTarget")


#: The C library's deliberate defects (``flexlink_device --defect``), and the checks that must
#: fail for each: its own, and only those its rule implies. None: the correct device.
C_DEFECTS = {
    None: set(),
    "no-clamp": {"torque clamp"},
    "no-timeout": {"device timeout"},
    "any-address": {"foreign address"},
    "accept-replay": {"replayed command", "seq jump of 2^31"},
    # The MAC is not checked, but the session still is (the key is chosen by it first), so
    # unknown and earlier sessions stay refused; a forged command from another port is taken
    # and redirects the stream.
    "accept-bad-mac": {"forged MAC", "wrong key", "stream destination"},
    # Any sender from the host address gets the stream (other addresses are still refused).
    "stream-to-sender": {"stream destination"},
    "no-restart-detection": {"restart behaviour"},
    # The restored session streams right after the boot, before any handshake.
    "replay-after-restart": {"replay after restart", "restart behaviour"},
}


@pytest.mark.timeout(200)
@pytest.mark.realtime    # the device under the real-time set-up (test_hw_support.run_device_check)
@pytest.mark.parametrize("defect", list(C_DEFECTS), ids=lambda d: d or "correct")
def test_device_check_on_the_c_device(build, key_path, defect):
    """``flexlink-device-check --spawn`` (it starts, and restarts, the device itself) passes the
    C device and fails each deliberate defect on exactly its checks."""
    from support.ros_process import REALTIME_LOOP_ENV
    import shlex
    if not _checker_speaks_v3():
        pytest.skip("needs flexlink-device-check for protocol v3 (--spawn), from the proto branch")
    device = [str(build / "flexlink_device"), "--python", sys.executable]
    if defect is not None:
        device += ["--defect", defect, "--nvram", str(key_path.parent / "nvram")]
    checker = Path(sys.executable).parent / "flexlink-device-check"
    out = subprocess.run([str(checker), "--spawn", shlex.join(device), "--key-file",
                          str(key_path)], capture_output=True, text=True, timeout=180,
                         env={**os.environ, **REALTIME_LOOP_ENV})
    failed = {line.split("  ")[2].strip() for line in out.stdout.splitlines()
              if line.strip().startswith("FAIL")}
    assert out.returncode == (1 if defect else 0), out.stdout + out.stderr
    assert failed == C_DEFECTS[defect], out.stdout


def test_bringup_plans_the_c_device_in_the_emulators_place(build, monkeypatch, capsys):
    """``--emulate --device c``: the C host build is started where udp_emulator would be, with
    the emulator's flags and this interpreter for its rig process; the bridge is wired to its
    ready file as to the emulator's."""
    from flexlink_bringup.bringup import main
    monkeypatch.setenv("FLEXLINK_C_DEVICE", str(build / "flexlink_device"))
    assert main(["--plant", "hw", "--driver", "udp", "--emulate", "--device", "c",
                 "--rate", "500", "--dry-run"]) == 0
    out = capsys.readouterr().out
    device = next(line for line in out.splitlines() if str(build / "flexlink_device") in line)
    for flag in ("--port 0", "--key-file", "--ready-file", "--initial-position",
                 "--period 0.002", f"--python {sys.executable}"):
        assert flag in device, device
    assert not any("bin/udp_emulator" in line for line in out.splitlines()), out
    monkeypatch.setenv("FLEXLINK_C_DEVICE", str(build / "missing"))
    assert main(["--plant", "hw", "--driver", "udp", "--emulate", "--device", "c",
                 "--dry-run"]) == 2
    assert "make firmware" in capsys.readouterr().err
