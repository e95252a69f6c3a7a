"""The three attacks of issue 32 against protocol v2, run against v3: real processes (udp_emulator,
hw_bridge_node), real UDP on loopback, real ROS. The attacker sees the rig network through the
emulator's ``--mirror`` port (what a switch's mirror port shows) and holds no key.

1. Sample replay within a session: captured samples sent to the bridge, with the device's source
   address (a raw socket: as root, like an attacker on the wire), three back to back, then the
   rest at the device's rate (slower while the bridge's socket queue is half full, so the
   kernel drops none). None may be published; the live samples still are.
2. A restart that re-zeroes the encoder (SIGHUP: the emulator reboots in place, the link stays
   at its angle, the counter starts again): the bridge latches a stop naming the restart,
   publishes nothing (its own count stays put while it takes the new boot's samples) and sends
   only disabled zero-torque commands until the operator acknowledges a re-home;
   ``reset_estop`` is refused until then.
3. A recording (hello and commands) replayed to a freshly booted device with no host running:
   nothing of it is applied.

Each is judged on what the device received and applied (the emulator's command and step log)
and on what the bridge published (joint_states in a test node).
"""
import bisect
import math
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from flexlink_hw import udp_protocol as proto
from flexlink_hw.encoder import EncoderConfig
from support.ros_process import (REALTIME_LOOP_ENV, dies_with_this_thread, udp_queued_bytes,
                                 udp_socket_drops)
from test_hw_bridge import CONTROLLER
from test_hw_support import (STARTUP_TIMEOUT_S, BridgeTestNode, commands, give_realtime_priority,
                             read_log, start_bridge, start_emulator, stop, wait_for)

# pytest.mark.realtime: SCHED_FIFO loops (docs/testing.md rule 5), never beside another real-time
# test under xdist (test/conftest.py)
pytestmark = [pytest.mark.ros, pytest.mark.timeout(240), pytest.mark.realtime]

KIND_SAMPLE, KIND_COMMAND, KIND_HELLO = 1, 2, 3    # byte 3 of every packet (docs/hardware.md)


class Tap:
    """The attacker's view of the rig network: every datagram the emulator received or sent,
    copied to this socket, kept with the time it was seen."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.seen: list[tuple[float, bytes]] = []
        self._times: list[float] = []     # seen's times (ascending): packets() starts at t_from
        self._lock = threading.Lock()
        self._running = True
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while self._running:
            try:
                data = self.sock.recv(2048)
            except OSError:
                continue
            with self._lock:
                now = time.monotonic()
                self.seen.append((now, data))
                self._times.append(now)

    def packets(self, kind: int, t_from: float = 0.0, t_to: float = float("inf")) -> list[bytes]:
        # polled every 20 ms while ~1000 datagrams a second arrive: scan from t_from only
        with self._lock:
            first = bisect.bisect_left(self._times, t_from)
            return [d for t, d in self.seen[first:] if len(d) > 3 and d[3] == kind and t <= t_to]

    def close(self):
        self._running = False
        self._thread.join(2)
        self.sock.close()


def spoofed_udp(payload: bytes, src: tuple[str, int], dst: tuple[str, int]) -> bytes:
    """An IPv4 + UDP datagram with a forged source (the kernel fills the IP checksum, id and
    length; a UDP checksum of 0 means none)."""
    udp = struct.pack("!HHHH", src[1], dst[1], 8 + len(payload), 0) + payload
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, socket.IPPROTO_UDP, 0,
                     socket.inet_aton(src[0]), socket.inet_aton(dst[0]))
    return ip + udp


def real_time_rig(tmp_path, monkeypatch, *emulator_args, **bridge_params):
    """Emulator and bridge with the real-time set-up (docs/testing.md, rule 5): these tests
    need the link to move under a commanded torque, and at load 23-26 the bridge was held off
    for up to 2.8 s at a time at normal priority (21 commands in 60 s reached the device)."""
    log = tmp_path / "emulator.jsonl"
    emu, port = start_emulator(log, "--log-steps", "1", *emulator_args)
    give_realtime_priority(emu)
    for name, value in REALTIME_LOOP_ENV.items():
        monkeypatch.setenv(name, value)
    bridge = start_bridge(port, tmp_path / "bridge.out", **bridge_params)
    for name in REALTIME_LOOP_ENV:
        monkeypatch.delenv(name)
    return log, emu, port, bridge


def commander(torque: float, stamps) -> subprocess.Popen:
    """A controller process publishing ``torque + 1e-6 k`` every 2 ms (distinct values), at
    real-time priority like the loop it stands in for."""
    proc = subprocess.Popen([sys.executable, "-c", CONTROLLER, repr(torque), str(stamps)],
                            preexec_fn=dies_with_this_thread())
    give_realtime_priority(proc)
    return proc


def _bridge_port(log) -> int:
    """The bridge's UDP port, as the attacker learns it: the source of the commands it sees."""
    return [e for e in read_log(log) if e["event"] == "challenge"][-1]["port"]


def _socket_drops(port: int) -> int:
    """Datagrams the kernel dropped at the UDP socket bound to ``port`` (its receive buffer was
    full): they never reached the bridge, so it cannot judge them."""
    drops = udp_socket_drops()
    assert port in drops, f"no UDP socket bound to port {port}"
    return drops[port]


#: Half the default receive buffer (net.core.rmem_default; the bridge does not change its own):
#: the replay waits below it, so a bridge held off for a moment (its SCHED_FIFO peers, another
#: session's real-time loops) finds the replayed samples queued, not dropped by the kernel.
QUEUE_LIMIT_BYTES = int(Path("/proc/sys/net/core/rmem_default").read_text()) // 2


#: The bridge's verdicts on samples it did not publish (flexlink_hw.udp_driver), and its sessions.
VERDICTS = ("behind", "wrong_session", "duplicated", "time_behind", "unauthenticated",
            "skipped_backlog", "handshakes")


def _verdicts(node) -> dict[str, int]:
    return {name: node.tap.count(f"driver.{name}") for name in VERDICTS}


STALE = 0.05     # phase A commands 0.1 + 1e-6 k N m, phase B -0.05 + 1e-6 k: effort above is old


def test_replayed_samples_within_a_session_are_never_published(tmp_path, monkeypatch):
    tap = Tap()
    log, emu, port, bridge = real_time_rig(tmp_path, monkeypatch, "--mirror", str(tap.port),
                                           device_silence_latch=10.0)
    node = BridgeTestNode("attack_replay")
    ctl = commander(0.1, tmp_path / "a.txt")
    raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
    try:
        wait_for(lambda: any(c["torque"] > STALE and c["enabled"] for c in commands(log)),
                 STARTUP_TIMEOUT_S, "phase A torque at the device")
        # Capture: 500 samples while the device applies phase A's torque (their
        # applied_torque, the bridge's effort, is above STALE: the marker of a stale sample).
        t_capture = time.monotonic()
        at_capture = _verdicts(node)             # a status up to a diagnostics period old
        wait_for(lambda: len(tap.packets(KIND_SAMPLE, t_capture)) >= 500, 30, "captured samples")
        captured = tap.packets(KIND_SAMPLE, t_capture)
        # Phase B: another controller, negative torque. Once one sample with phase B's effort
        # is published, no live sample can carry phase A's again (the bridge takes commands in
        # order, and the device reports what it applies).
        stop(ctl, signal.SIGKILL)
        ctl = commander(-0.05, tmp_path / "b.txt")
        wait_for(lambda: any(e < -0.01 for _, _, e in node.joint_states), STARTUP_TIMEOUT_S,
                 "phase B's effort published")
        first_b = next(i for i, (_, _, e) in enumerate(node.joint_states) if e < -0.01)
        behind_before = node.diag_value("driver.behind") if node.diag else 0
        t_replay = time.monotonic()
        target = ("127.0.0.1", _bridge_port(log))
        drops_before = _socket_drops(target[1])
        for data in captured[:3]:                              # three back to back ...
            raw.sendto(spoofed_udp(data, ("127.0.0.1", port), target), target)
        for data in captured[3:]:                              # ... then at the device's rate
            deadline = time.monotonic() + 5.0                  # or slower, as the bridge reads
            while (udp_queued_bytes(target[1]) > QUEUE_LIMIT_BYTES
                   and time.monotonic() < deadline):
                time.sleep(0.001)
            raw.sendto(spoofed_udp(data, ("127.0.0.1", port), target), target)
            time.sleep(0.001)
        t_end = time.monotonic()
        # The bridge counts them as behind (they reached it and were judged), and keeps
        # publishing the live samples. A bridge starved of CPU while 500 datagrams arrive in
        # 0.5 s lets its socket's receive buffer fill: those the kernel dropped never reached
        # it (they are not published either) and are counted from the socket's drop counter.
        try:
            wait_for(lambda: node.diag and node.diag_value("driver.behind") - behind_before
                     + _socket_drops(target[1]) - drops_before >= 0.9 * len(captured), 30,
                     "the replayed samples counted as behind (or dropped by the kernel)")
        finally:
            after_replay = _verdicts(node)
            print(f"\nbridge verdicts at the capture {at_capture}, after the replay {after_replay}"
                  f"; kernel drops {_socket_drops(target[1]) - drops_before}")
        # Within a session: a new handshake since the capture (the bridge or the device held
        # off past udp.timeout) makes the replay another session's samples, judged as such.
        sessions = {proto.packet_session(d, KIND_SAMPLE) for d in captured}
        live = wait_for(lambda: {proto.packet_session(d, KIND_SAMPLE)
                                 for d in tap.packets(KIND_SAMPLE, t_end)}, 30,
                        "the device's samples after the replay, at the tap")
        assert sessions == live, \
            f"the session changed between capture ({sessions}) and replay ({live}): not a replay " \
            f"within a session"
        assert node.diag_value("driver.behind") - behind_before >= 0.5 * len(captured), \
            "most replayed samples never reached the bridge: the test did not test it"
        wait_for(lambda: sum(t > t_end for t, _, _ in node.joint_states) >= 50, 30,
                 "live samples published after the replay")
    finally:
        raw.close()
        stop(ctl, signal.SIGKILL)
        node.close()
        stop(bridge)
        stop(emu)
        tap.close()
    after = [e for _, _, e in node.joint_states[first_b:]]
    during = [t for t, _, _ in node.joint_states[first_b:] if t_replay <= t <= t_end + 0.5]
    stale = [e for e in after if e > STALE]
    print(f"\n{len(captured)} samples replayed; {len(during)} published meanwhile, "
          f"{len(stale)} with a stale effort")
    assert during, "nothing published during the replay: the live samples were lost"
    assert not stale, stale[:5]
    # And the device never applied phase A's torque again.
    steps = [e for e in read_log(log) if e["event"] == "step" and t_replay <= e["t"] <= t_end]
    assert steps and all(e["applied"] <= STALE for e in steps)


#: The soft limits of the re-zeroing test [rad]. The device restarts wherever the swinging link
#: is, at most the peak of its step response to 1 N m: twice the static 7 deg, 13.3 deg
#: in the emulator's log (a restart handled late comes near it). Then, at zero torque, the
#: lightly damped link swings about its true rest through as much again on the other side, and
#: the restarted device, zeroed where it restarted, reads up to 2 x 13.3 = 26.6 deg, past the
#: default 25 deg (which would latch a soft-limit stop before the reset_estop under test). 45 deg
#: leaves a margin; the limits are not what this test is about.
RESTART_SOFT_LIMIT_RAD = math.radians(45.0)


def test_a_re_zeroing_restart_latches_until_the_operator_re_homes(tmp_path, monkeypatch):
    log, emu, port, bridge = real_time_rig(tmp_path, monkeypatch, device_silence_latch=10.0,
                                           position_min=-RESTART_SOFT_LIMIT_RAD,
                                           position_max=RESTART_SOFT_LIMIT_RAD,
                                           **{"diagnostic_updater.period": 0.1})
    node = BridgeTestNode("attack_restart")
    # 1 N m moves the hanging link's equilibrium about 7 deg out (0.3 N m: 2 deg, measured).
    ctl = commander(1.0, tmp_path / "ctl.txt")
    try:
        # The link is pushed out; the restart comes once it is 5 deg off its start.
        wait_for(lambda: node.joint_states and node.joint_states[-1][1] > 0.087, 60,
                 "the link 5 deg out")
        emu.send_signal(1)                                      # SIGHUP: reboot in place
        wait_for(lambda: any(e["event"] == "boot" for e in read_log(log)), 30, "the reboot")
        t_boot = next(e["t"] for e in read_log(log) if e["event"] == "boot")
        q_boot = next(e["q"] for e in read_log(log) if e["event"] == "boot")
        assert q_boot > 0.02                # re-zeroed off its home (the link swings meanwhile)
        wait_for(lambda: node.diag_level == 2 and "device_restart" in node.diag_message, 30,
                 "an ERROR naming the device restart")
        # Latched: everything of the old boot was published before the new boot's challenge
        # came; from here the bridge's own count must not move while the new boot streams.
        published_latched = node.diag_value("samples_published")
        accepted_latched = node.diag_value("driver.samples")
        reply = node.call_trigger("reset_estop")
        assert not reply.success and "device_restart" in reply.message, reply.message
        # Half a second more of commanding 0.3 N m: the device gets nothing but disabled zeros,
        # and the bridge publishes nothing (its angle would be 5 deg off).
        t_judge = time.monotonic()
        wait_for(lambda: len([c for c in commands(log) if c["t"] > t_judge]) >= 100, 30,
                 "commands after the restart")
        after_boot = [c for c in commands(log) if c["t"] > t_boot]
        # A status from after those commands: the bridge took 100 more samples by then.
        wait_for(lambda: node.diag_value("driver.samples") >= accepted_latched + 100, 30,
                 "the bridge's status after 100 samples of the new boot")
        assert node.diag_value("samples_published") == published_latched
        # Every sample of the old boot was published (and stamped: ROS time when it was taken,
        # strictly increasing) before now; every one published from here on is of the new boot.
        # The test node may still be working through old ones (its queue holds up to 1000, a
        # second of samples), so the new ones are told by their stamp, not by arrival.
        t_latched_ros = time.time()

        def new_boot():
            """(stamp [s, ROS time], angle) of the new boot's samples received so far."""
            # One publisher's samples arrive in order, so the stamps received are increasing.
            first = bisect.bisect_right(node.joint_stamps, t_latched_ros)
            return [(stamp, q) for stamp, (_, q, _) in zip(node.joint_stamps[first:],
                                                           node.joint_states[first:])]
        t_rehome_asked = time.monotonic()
        reply = node.call_trigger("acknowledge_rehome")
        t_rehome_replied = time.monotonic()
        assert reply.success and "initial_angle" in reply.message, reply.message
        wait_for(lambda: len(new_boot()) > 10, 30, "samples published again after the re-home")
        t_reset_asked = time.monotonic()    # the bridge may apply commands before the reply
        assert node.call_trigger("reset_estop").success
        t_reset = time.monotonic()
        stop(ctl, signal.SIGKILL)           # a fresh controller: the first publishes for 60 s only
        ctl = commander(1.0, tmp_path / "ctl2.txt")
        wait_for(lambda: any(abs(c["torque"] - 1.0) < 0.05 and c["enabled"]
                             for c in commands(log) if c["t"] > t_reset), STARTUP_TIMEOUT_S,
                 "the controller's torque at the device again after the reset")
    finally:
        stop(ctl, signal.SIGKILL)
        node.close()
        stop(bridge)
        stop(emu)
    assert after_boot and all(c["torque"] == 0.0 and not c["enabled"] for c in after_boot), \
        [c for c in after_boot if c["torque"] != 0.0 or c["enabled"]][:3]
    # Every step of the new boot until the operator asked for the reset applied nothing (not a
    # fixed span after t_judge: on a quiet machine the re-home and the reset come within half a
    # second, and the steps after the reset rightly apply the controller's torque).
    steps = [e for e in read_log(log) if e["event"] == "step" and t_boot <= e["t"] < t_reset_asked]
    assert steps and all(e["applied"] == 0.0 for e in steps), \
        [(e["t"] - t_boot, e["applied"]) for e in steps if e["applied"] != 0.0][:3]
    # After the re-home the angle is initial_angle (0) at the count of the re-home, as
    # acknowledged: a sample taken at t reads q_true(t) - q_true(t_h), t_h the first sample the
    # bridge decoded after the request (between asking and the reply, plus a period). So
    # every new-boot sample gives back one offset X = q_true(t) - q, and that X is the true
    # angle (the emulator's, logged every period on the monotonic clock) at some instant
    # between the request and the reply. Judged on every sample the test node got, not on the
    # first one: at load 20 beside a CPU-bound process this node took ~1 sample in 20-50 while
    # the bridge published all (its queue dropping the rest), and got old-boot samples late
    # (told apart by stamp): the cause of this check's failures when it looked for the first.
    steps = [e for e in read_log(log) if e["event"] == "step"]
    t_true, q_true = np.array([e["t"] for e in steps]), np.array([e["q"] for e in steps])
    wall_minus_monotonic = time.time() - time.monotonic()
    after = new_boot()
    assert after, "no sample of the new boot reached the test node"
    t_after = np.array([stamp for stamp, _ in after]) - wall_minus_monotonic
    offsets = np.interp(t_after, t_true, q_true) - np.array([q for _, q in after])
    # The stamp's error (the device-to-host mapping of the least delayed packet): within 5
    # periods (5 ms); the link moves at most its largest step of a period in each; plus a count
    # of each of the two readings.
    tolerance = 5 * np.max(np.abs(np.diff(q_true))) + 2 * EncoderConfig().rad_per_count
    window = (t_true >= t_rehome_asked - 0.005) & (t_true <= t_rehome_replied + 0.005)
    assert window.any(), "no emulator step between the re-home request and its reply"
    low, high = q_true[window].min() - tolerance, q_true[window].max() + tolerance
    outside = [(float(t - t_rehome_asked), float(x)) for t, x in zip(t_after, offsets)
               if not low <= x <= high]
    assert not outside, (f"re-homed offsets outside the true angle at the re-home "
                         f"[{low:.4f}, {high:.4f}] rad (s after the request, offset):",
                         outside[:5], len(outside), len(after))


@pytest.mark.parametrize("defect", [None, "no-restart-detection"])
def test_a_recording_replayed_to_a_fresh_boot_applies_nothing(tmp_path, monkeypatch, defect):
    """And the control: a device that draws the same boot nonce at every boot (the emulator's
    ``no-restart-detection`` defect, what v2 amounted to) does apply the recording, so the test
    can tell."""
    tap = Tap()
    # The real-time set-up: at normal priority, at load 25-30 with a CPU-bound process beside
    # it, the emulator and the bridge did not exchange 200 commands in 120 s.
    log, emu, port, bridge = real_time_rig(tmp_path, monkeypatch, "--mirror", str(tap.port),
                                           *(("--defect", defect) if defect else ()))
    node = BridgeTestNode("attack_recording")     # a joint_states subscriber: the loop starts
    ctl = commander(0.4, tmp_path / "ctl.txt")
    try:
        wait_for(lambda: len([c for c in commands(log) if c["torque"] >= 0.4 and c["enabled"]])
                 > 200, STARTUP_TIMEOUT_S, "a recording of 0.4 N m commands")
        stop(ctl, signal.SIGKILL)
        node.close()
        stop(bridge)
        recording = sorted((t, d) for t, d in tap.seen if len(d) > 3 and d[3] in (KIND_HELLO, KIND_COMMAND))
        assert any(d[3] == KIND_HELLO for _, d in recording)
        # Power cycle with no host running, then the whole recording, at its own pace.
        emu.send_signal(1)
        wait_for(lambda: any(e["event"] == "boot" for e in read_log(log)), 30, "the reboot")
        t_boot = next(e["t"] for e in read_log(log) if e["event"] == "boot")
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        attacker.bind(("127.0.0.1", 0))          # the host's address (on a network: spoofed)
        for _, data in recording:              # in order, one a millisecond
            attacker.sendto(data, ("127.0.0.1", port))
            time.sleep(0.001)
        t_end = time.monotonic()
        wait_for(lambda: any(e["event"] == "step" and e["t"] > t_end + 0.2 for e in read_log(log)),
                 30, "the device's steps after the replay")
        attacker.close()
    finally:
        stop(ctl, signal.SIGKILL)
        if node.context.ok():                    # not closed yet: the recording failed
            node.close()
        stop(bridge)
        stop(emu)
        tap.close()
    events = [e for e in read_log(log) if e["t"] > t_boot]
    accepted = [e for e in events if e["event"] == "command"]
    challenged = [e for e in events if e["event"] == "challenge"]
    rejected = [e for e in events if e["event"] == "rejected"]
    print(f"\n{len(recording)} datagrams replayed: {len(challenged)} hellos answered, "
          f"{len(accepted)} commands accepted, {len(rejected)} rejected")
    assert challenged, "the recorded hellos reached the fresh boot"
    if defect:
        assert any(e["enabled"] and e["torque"] >= 0.4 for e in accepted)
        return
    assert not accepted, accepted[:3]
    assert len(rejected) >= 0.9 * sum(d[3] == KIND_COMMAND for _, d in recording)
    steps = [e for e in events if e["event"] == "step"]
    assert steps and all(e["applied"] == 0.0 and not e["status"] & 1 for e in steps)
