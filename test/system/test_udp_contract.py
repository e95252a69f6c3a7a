"""The firmware contract in docs/hardware.md, tested as a document.

- Its test vectors (handshake, session key, MACs of given packets, window decisions) are checked
  against the implementation (``flexlink_hw.udp_protocol``) and against HMACs computed here with
  the standard library from the documented rules.
- ``test/support/contract_device.py``, a device written from the document alone (no flexlink_hw code),
  passes ``flexlink-device-check`` and drives the real ``hw_bridge_node`` over real UDP.
- A device that breaks the sequence rule (a stray sample far ahead, a jump back) costs the
  bridge's loop at most one new handshake; a forward jump costs nothing.
"""
import hashlib
import hmac
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from flexlink_hw import udp_protocol as proto
from flexlink_hw.key_file import write_key_file
from flexlink_common.ready_file import wait_for_ready_file
from support.ros_process import dies_with_this_thread
from test_hw_support import (BIN, STARTUP_TIMEOUT_S, key_file, read_log, run_device_check,
                             start_bridge, stop, wait_for)

DOC = Path(__file__).resolve().parents[2] / "docs" / "hardware.md"
DEVICE = Path(__file__).resolve().parents[1] / "support" / "contract_device.py"
PERIOD = 0.01          # the contract device's period: 10 ms, so one period is well above the
                       # ~8 ms a loaded VM takes a vCPU away (docs/performance.md, "Limits you cannot set away")


def _block(name: str) -> str:
    block = re.search(rf"```text {name}\n(.*?)```", DOC.read_text(), re.S)
    assert block, f"docs/hardware.md has no {name} block"
    return block.group(1).strip()


def _vectors() -> dict[str, str]:
    return dict(re.match(r"(\S+)\s*=\s*(.*)$", line).groups()
                for line in _block("test-vectors").splitlines())


def _fields(text: str) -> dict:
    return {k: (float(v) if "." in v else int(v, 0)) for k, v in
            (f.split("=") for f in text.split() if "=" in f)}


def _tag(key: bytes, body: bytes) -> bytes:
    """The document's MAC rule, with the standard library: HMAC-SHA256, first 16 bytes."""
    return hmac.new(key, body, hashlib.sha256).digest()[:16]


def test_the_documented_handshake_and_session_key():
    v = _vectors()
    key, boot, host = (bytes.fromhex(v[n]) for n in ("key", "boot_nonce", "host_nonce"))
    hello = bytes.fromhex(v["hello.body"]) + bytes.fromhex(v["hello.mac"])
    assert _tag(key, hello[:-16]) == hello[-16:]
    assert proto.encode_hello(proto.Hello(host), key) == hello
    challenge = bytes.fromhex(v["challenge.body"]) + bytes.fromhex(v["challenge.mac"])
    assert _tag(key, challenge[:-16]) == challenge[-16:]
    f = _fields(v["challenge"])
    assert proto.decode_challenge(challenge, key) == proto.Challenge(
        boot, f["session"], host, f["torque_limit"], f["timeout_us"])
    # The session key from its documented input, both computed here and by the implementation.
    sk_input = bytes.fromhex(v["sk.input"])
    assert sk_input == b"flexlink v3 session key" + boot + struct.pack("<I", 1) + host
    sk = bytes.fromhex(v["session_key"])
    assert hmac.new(key, sk_input, hashlib.sha256).digest() == sk
    assert proto.session_key(key, boot, 1, host) == sk
    boot2 = bytes.fromhex(v["boot2_nonce"])
    assert proto.session_key(key, boot2, 1, host).hex() == v["boot2.session_key"]


@pytest.mark.parametrize("name", ["command1", "command2", "sample1"])
def test_the_documented_packets_match_the_implementation(name):
    v = _vectors()
    key, sk = bytes.fromhex(v["key"]), bytes.fromhex(v["session_key"])
    body, mac = bytes.fromhex(v[f"{name}.body"]), bytes.fromhex(v[f"{name}.mac"])
    assert _tag(sk, body) == mac
    fields = _fields(v[name])
    if name.startswith("command"):
        packet = proto.CommandPacket(**fields)
        assert proto.encode_command(packet, sk) == body + mac
        assert proto.decode_command(body + mac, sk) == packet
        size = proto.COMMAND_SIZE
    else:
        packet = proto.SamplePacket(**fields)
        assert proto.encode_sample(packet, sk) == body + mac
        assert proto.decode_sample(body + mac, sk) == packet
        size = proto.SAMPLE_SIZE
    # Byte offsets in the document's tables: session at 4, seq at 8 (both kinds).
    assert int.from_bytes(body[4:8], "little") == fields["session"]
    assert int.from_bytes(body[8:12], "little") == fields["seq"]
    assert len(body) + len(mac) == size
    # Under the pre-shared key, or under the key of another boot, the same packet is refused.
    for other in (key, bytes.fromhex(v["boot2.session_key"])):
        with pytest.raises(proto.AuthenticationError):
            (proto.decode_command if name.startswith("command") else proto.decode_sample)(
                body + mac, other)
    if name == "command1":
        assert _tag(bytes.fromhex(v["boot2.session_key"]), body).hex() == v["boot2.command1.mac"]


def test_the_documented_window_decisions():
    lines = _block("window-vectors").splitlines()
    assert len(lines) >= 10
    for line in lines:
        m = re.match(r"(seq|time) last=(\d+) new=(\d+) -> (accept|drop)$", line)
        assert m, line
        kind, last, new, verdict = m.group(1), int(m.group(2)), int(m.group(3)), m.group(4)
        # The rule as the document states it, written here ...
        doc_rule = (1 <= (new - last) % 2**32 <= 2**31 - 1) if kind == "seq" else new > last
        assert doc_rule == (verdict == "accept"), line
        # ... and the implementation's.
        if kind == "seq":
            assert proto.is_forward(new, last) == (verdict == "accept"), line


def start_device(tmp: Path, *extra: str):
    log, ready_file = tmp / "device.jsonl", tmp / "device.ready"
    ready_file.unlink(missing_ok=True)
    proc = subprocess.Popen([sys.executable, str(DEVICE), "--key-file", str(key_file(tmp)),
                             "--period", repr(PERIOD), "--log", str(log),
                             "--ready-file", str(ready_file), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=dies_with_this_thread())
    ready = wait_for_ready_file(ready_file, STARTUP_TIMEOUT_S, pid=proc.pid,
                                alive=lambda: proc.poll() is None)
    assert ready is not None, proc.stdout.read() if proc.poll() is not None else "not ready"
    return proc, ready["port"], log


@pytest.mark.timeout(180)
def test_the_checker_passes_a_device_written_from_the_contract(tmp_path):
    out = run_device_check([sys.executable, str(DEVICE), "--period", repr(PERIOD)], tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "FAIL" not in out.stdout and "24 of 24 checks passed" in out.stdout


def _max_unanswered(events: list[dict], t_from: float, t_to: float) -> int:
    """The most samples the device sent between two commands it received, less the one the
    second command answers: the periods the bridge's loop was down while the device streamed
    (a pause of the device itself, a descheduled process, does not count against the bridge)."""
    commands = [e["t"] for e in events if e["event"] == "command" and t_from <= e["t"] <= t_to]
    sent = [e["t"] for e in events if e["event"] == "sample" and t_from <= e["t"] <= t_to]
    assert len(commands) > 10, "too few commands to judge"
    return max(sum(a < t < b for t in sent) - 1 for a, b in zip(commands, commands[1:]))


UDP_TIMEOUT_S = 0.1    # the bridge's udp.timeout (default): how long it waits before a new hello


@pytest.mark.ros
@pytest.mark.timeout(120)
@pytest.mark.parametrize("option, jump, sessions", [
    ("--stray-at", 2**31, 1),       # behind (exactly 2^31): dropped, costs nothing
    ("--jump-at", 1000, 1),         # a forward jump: followed at once
    ("--stray-at", 1000, 2),        # followed (authenticated), then the real ones are behind
    ("--jump-at", -5000, 2),        # a device that went back: never followed within a session
])
def test_a_device_breaking_the_sequence_costs_the_loop_at_most_a_new_handshake(
        tmp_path, option, jump, sessions):
    at = 150   # samples sent before the event: the bridge is in its strain-bias phase or
               # past it, writing one (zero, disabled) command per accepted sample either way
    device, port, log = start_device(tmp_path, option, f"{at}:{jump}")
    bridge = start_bridge(port, tmp_path / "bridge.out", control_period=PERIOD,
                          **{"encoder.velocity_cutoff_hz": 20.0})   # below Nyquist at 10 ms

    def done():
        assert bridge.poll() is None, (tmp_path / "bridge.out").read_text()
        return sum(e["event"] == "sample" for e in read_log(log)) >= at + 100

    try:
        wait_for(done,
                 STARTUP_TIMEOUT_S + (at + 100) * PERIOD * 3, "100 samples after the event")
    finally:
        stop(bridge)
        stop(device)
    events = read_log(log)
    samples = [e for e in events if e["event"] == "sample"]
    t_event = samples[at - 1]["t"]
    seen = {e["session"] for e in events if e["event"] == "command"}
    assert len(seen) == sessions, f"sessions {seen}"
    down = _max_unanswered(events, t_event - 0.2, samples[at + 80]["t"])
    # A sequence the bridge can follow costs nothing; one it cannot (samples behind within the
    # session) costs the bridge's udp.timeout until its next hello, plus the handshake's round
    # trip (2 periods). Plus 10 periods (100 ms: the bridge process alone reported stalls of
    # up to 88 ms on this loaded 2-core machine, with nothing injected). The exact rules are
    # asserted in lock-step on the driver, in test_udp_protocol.py.
    bound = (UDP_TIMEOUT_S / PERIOD + 2 if sessions == 2 else 0) + 10
    print(f"\n{option} {jump}: at most {down} samples in a row unanswered (bound {bound:g})")
    assert down <= bound
    # And the loop runs on after it: commands keep arriving to the end of the window.
    assert any(e["event"] == "command" and e["t"] > samples[at + 90]["t"] for e in events)


def test_the_bridge_refuses_a_key_file_others_can_read(tmp_path):
    path = write_key_file(tmp_path / "open.key")
    os.chmod(path, 0o644)
    out = subprocess.run([str(BIN / "hw_bridge_node"), "--ros-args", "-p", f"udp.key_file:={path}"],
                         capture_output=True, text=True, timeout=STARTUP_TIMEOUT_S * 2)
    assert out.returncode == 2, out.stdout + out.stderr
    text = out.stdout + out.stderr
    assert "group or others (mode 0644)" in text and "chmod 600" in text
    assert path.read_text().strip() not in text            # the path is named, never the key


def test_the_bridge_refuses_to_start_without_a_key_file(tmp_path):
    out = subprocess.run([str(BIN / "hw_bridge_node")],
                         capture_output=True, text=True,
                         timeout=STARTUP_TIMEOUT_S * 2)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "no key file given" in out.stdout + out.stderr


@pytest.mark.ros
@pytest.mark.timeout(120)
def test_a_restarted_bridge_is_recognised_by_its_new_session(tmp_path):
    """The v1 failure: a restarted host began again at sequence 1 and a device that drops
    non-newer sequences ignored it. Bridge A is SIGKILLed, bridge B starts: the device (written
    from the contract) must open a new session for B's hello, take B's sequence from 1, and
    stream to B."""
    device, port, log = start_device(tmp_path)
    params = dict(control_period=PERIOD, **{"encoder.velocity_cutoff_hz": 20.0})

    def commands_of(session=None):
        return [e for e in read_log(log) if e["event"] == "command"
                and (session is None or e["session"] == session)]

    try:
        first = start_bridge(port, tmp_path / "a.out", **params)
        wait_for(lambda: len(commands_of()) >= 20, STARTUP_TIMEOUT_S, "bridge A commanding")
        first.kill()
        first.wait(5)
        session_a = commands_of()[-1]["session"]
        second = start_bridge(port, tmp_path / "b.out", **params)
        try:
            wait_for(lambda: len([c for c in commands_of() if c["session"] != session_a]) >= 50,
                     STARTUP_TIMEOUT_S, "bridge B commanding")
        finally:
            stop(second)
    finally:
        stop(device)
    later = [c for c in commands_of() if c["session"] != session_a]
    assert later[0]["session"] > session_a        # the device's next handshake number
    assert [c["seq"] for c in later[:50]] == list(range(1, 51))   # every one accepted, from 1
    # Commands 2..50 answer samples: the device streamed to B (it sends to the port of the latest
    # accepted command), so B's handshake was enough to move the stream to it.
    assert sum(e["event"] == "sample" and e["t"] > later[0]["t"] for e in read_log(log)) >= 49


def test_bringup_emulate_gives_both_sides_one_private_key_file_and_removes_it(tmp_path):
    out = subprocess.run([str(BIN / "flexlink-bringup"), "--plant", "hw", "--driver", "udp",
                          "--emulate", "--dry-run", "--scenario", "test1"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    emulator = next(line for line in out.stdout.splitlines() if "udp_emulator" in line)
    bridge = next(line for line in out.stdout.splitlines() if "hw_bridge_node" in line)
    path = re.search(r"--key-file (\S+)", emulator).group(1)
    assert f"udp.key_file:={path}" in bridge
    assert re.search(r"flexlink-key-[^/]+/udp\.key$", path)
    # A run's key lives as long as the run: the folder is gone once the bring-up has exited.
    assert not Path(path).exists() and not Path(path).parent.exists()
    assert not re.search(r"\b[0-9a-f]{64}\b", out.stdout + out.stderr), "a key was printed"
