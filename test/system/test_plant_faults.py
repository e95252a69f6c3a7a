"""Faults that latch, and no stale torque after a stall: hw_bridge_node + udp_emulator as real
processes over real UDP and real ROS, each test with its own rig (a latched stop must not leak
into other tests). Asserted on what the emulator received (its command log)."""
import signal
import struct
import subprocess
import sys
import time

import pytest

from support.ros_process import REALTIME_LOOP_ENV
from test_hw_bridge import CONTROLLER
from test_hw_support import (STARTUP_TIMEOUT_S, BridgeTestNode, commands, give_realtime_priority,
                             read_log, start_bridge, start_emulator, stop, wait_for)

# pytest.mark.realtime: SCHED_FIFO loops (docs/testing.md rule 5), never beside another real-time
# test under xdist (test/conftest.py)
pytestmark = [pytest.mark.ros, pytest.mark.timeout(180), pytest.mark.realtime]

TORQUE_LIMIT = 2.0
WATCHDOG = 0.05
POS_LIMIT = 0.1             # rad


def test_soft_limit_violation_latches_until_reset(tmp_path):
    """Pushing the link past +0.1 rad latches the stop: from then on (after the bridge's reaction
    time) the device gets zero torque with the drive disabled, whatever is commanded, until a
    reset succeeds; the reset is refused, naming the soft limit, while the link is outside."""
    log = tmp_path / "emulator.jsonl"
    emu, port = start_emulator(log, "--log-steps", "1")
    bridge = start_bridge(port, tmp_path / "bridge.out", torque_limit=TORQUE_LIMIT,
                          watchdog_timeout=WATCHDOG, position_min=-POS_LIMIT,
                          position_max=POS_LIMIT, device_silence_latch=10.0)   # only the soft limit
    node = BridgeTestNode("hw_test_soft_limit")
    try:
        wait_for(lambda: node.joint_states, STARTUP_TIMEOUT_S, "joint_states from the bridge")
        t0 = time.monotonic()
        node.command_for(TORQUE_LIMIT, 1.5)       # pushes the link up and out past +0.1 rad
        steps = [e for e in read_log(log) if e["event"] == "step" and e["t"] >= t0]
        crossed = next((e["t"] for e in steps if e["q"] > POS_LIMIT), None)
        assert crossed is not None, "the link never left the soft limit"
        # The bridge decides on a sample one or two periods old and a process can be starved for
        # tens of ms on a loaded 2-core machine: 50 ms after the crossing, all must be zero.
        LATENCY_ALLOWANCE = 0.05
        after = [c for c in commands(log) if c["t"] > crossed + LATENCY_ALLOWANCE]
        assert len(after) > 50, "too few commands after the crossing to judge"
        assert all(c["torque"] == 0.0 and not c["enabled"] for c in after), \
            [c for c in after if c["torque"] != 0.0 or c["enabled"]][:3]
        assert wait_for(lambda: node.diag_level == 2 and "soft_limit" in node.diag_message, 5,
                        "an ERROR diagnostic naming the soft limit")
        assert node.diag_value("safety.position_limited") > 0
        # The link swings freely, damped by gravity and its own damping; while it is outside,
        # the reset is refused and says why. Try until it is accepted (link back inside).
        refusals = []

        calls = []

        def reset_accepted():
            calls.append(time.monotonic())
            reply = node.call_trigger("reset_estop")
            if not reply.success:
                refusals.append(reply.message)
            return reply.success
        wait_for(reset_accepted, 60, "reset_estop accepted once the link is back inside")
        # Enabled again after an accepted reset, once a new command came: waited for, commanding
        # zero, because the command, the bridge's packet and the device's log line can each be
        # held up on a loaded machine (a fixed 0.1 s of commands was once not enough, in a
        # quiet fresh-clone run). The link may swing out once more meanwhile, which latches the
        # stop again: the reset is then asked again, and a refusal must name the soft limit.
        accepted = [calls[-1]]

        def enabled_since_the_accepted_reset():
            node.command_for(0.0, 0.02)
            if any(c["enabled"] for c in commands(log) if c["t"] > accepted[-1]):
                return True
            if node.diag_level == 2 and "soft_limit" in node.diag_message and reset_accepted():
                accepted.append(calls[-1])
            return False
        wait_for(enabled_since_the_accepted_reset, 60,
                 "the drive enabled at the device after an accepted reset")
        assert all("soft_limit" in m for m in refusals), refusals
    finally:
        node.close()
        stop(bridge)
        stop(emu)


def test_device_silence_latches_until_reset(tmp_path, monkeypatch):
    """The emulator goes silent (SIGUSR1) while the drive is enabled: zero torque at once, and
    once the error lasted device_silence_latch (0.5 s) the stop latches. The reset is refused
    while the device is silent, naming it; when it answers again (the next SIGUSR1), commands
    still give zero torque until a reset succeeds."""
    log = tmp_path / "emulator.jsonl"
    emu, port = start_emulator(log)
    # The device and the bridge with the real-time set-up (docs/testing.md, rule 5): the latch
    # is a matter of time (0.5 s of silence on the bridge's clock), and a starved emulator or
    # bridge read or sent packets long after their time.
    give_realtime_priority(emu)
    for name, value in REALTIME_LOOP_ENV.items():
        monkeypatch.setenv(name, value)
    bridge = start_bridge(port, tmp_path / "bridge.out", device_silence_latch=0.5)
    for name in REALTIME_LOOP_ENV:
        monkeypatch.delenv(name)
    node = BridgeTestNode("hw_test_silent")

    def silences():
        return [e for e in read_log(log) if e["event"] == "silence"]
    try:
        wait_for(lambda: node.joint_states, STARTUP_TIMEOUT_S, "joint_states")
        node.command_for(0.3, 0.5)                 # drive enabled before the silence
        wait_for(lambda: (node.command_for(0.3, 0.05) or True) and any(
            abs(c["torque"] - 0.3) < 1e-6 and c["enabled"] for c in commands(log)),
            STARTUP_TIMEOUT_S, "0.3 N m applied at the device before the silence")
        emu.send_signal(signal.SIGUSR1)
        wait_for(lambda: silences(), STARTUP_TIMEOUT_S, "the emulator's silence")
        # Whatever is commanded meanwhile, the bridge latches once the silence lasted 0.5 s on
        # its clock; the condition waited for is the ERROR saying so (the timeout bounds a hang).
        assert wait_for(lambda: (node.command_for(0.3, 0.05) or True) and node.diag_level == 2
                        and "not answering" in node.diag_message
                        and node.diag.get("estop") == "True", 30, "an ERROR diagnostic saying the device is not answering, stop latched")
        reply = node.call_trigger("reset_estop")
        assert not reply.success and "device" in reply.message and "not answering" in reply.message
        assert bridge.poll() is None, "the bridge must keep running"
        emu.send_signal(signal.SIGUSR1)
        wait_for(lambda: len(silences()) >= 2, STARTUP_TIMEOUT_S, "the end of the silence")
        t_answering = silences()[1]["t"]
        # Answering again, still latched: wait until the bridge has the device back (no driver
        # error in its status) while commanding torque.
        wait_for(lambda: (node.command_for(0.3, 0.05) or True) and "latched" in node.diag_message
                 and node.diag.get("driver_ok") == "True", 30, "the latched stop reported")
        node.command_for(0.3, 0.5)
        # Judged by when the bridge sent each command (its steady clock, in the packet; ours too).
        back = [c for c in commands(log) if c["sent"] > t_answering]
        assert len(back) > 20, "too few commands after the device answered again to judge"
        assert all(c["torque"] == 0.0 and not c["enabled"] for c in back), \
            [c for c in back if c["torque"] != 0.0 or c["enabled"]][:3]
        reply = node.call_trigger("reset_estop")
        assert reply.success and "device" in reply.message
        t_reset = time.monotonic()
        wait_for(lambda: (node.command_for(0.3, 0.05) or True) and any(
            abs(c["torque"] - 0.3) < 1e-6 and c["enabled"] for c in commands(log)
            if c["sent"] > t_reset), STARTUP_TIMEOUT_S, "0.3 N m at the device after the reset")
    finally:
        node.close()
        stop(bridge)
        stop(emu)


def test_no_stale_torque_after_the_bridge_was_stopped(tmp_path):
    """The way it failed: the bridge is stopped (SIGSTOP) for 0.8 s, the commander is SIGKILLed
    0.3 s into the stop, then the bridge continues (SIGCONT). The commander's last torque waits in
    the bridge's queue and looked fresh on arrival; it was published before the loop resumed, so
    it must be discarded: no torque the bridge decides after SIGCONT is nonzero.

    The one exception is physical, not a tolerance: the period in flight. A SIGSTOP that lands
    between the bridge's safety decision and its send holds that packet, which goes out right
    after the resume carrying the torque decided before the stop (the packet's host_time_us is
    read as it is sent); the next period is the first decision after the resume. So the first
    packet sent after SIGCONT may carry a torque only if it is the very next packet (seq + 1 of
    the last one sent before) and the torque is one the controller published before the stop. A
    command taken from the queue (published during the stop) is neither: that is the bug."""
    log = tmp_path / "emulator.jsonl"
    emu, port = start_emulator(log)
    bridge = start_bridge(port, tmp_path / "bridge.out", watchdog_timeout=WATCHDOG,
                          device_silence_latch=10.0)   # the stop itself must not latch a fault
    stamps = tmp_path / "controller_publish_times.txt"
    controller = None
    node = BridgeTestNode("hw_test_stall")    # a joint_states subscriber: the loop starts
    try:
        controller = subprocess.Popen([sys.executable, "-c", CONTROLLER, "0.3", str(stamps)])
        # The controller sends 0.3 + 1e-6 k (distinct values, k < 30000): any of them.
        wait_for(lambda: any(abs(c["torque"] - 0.3) < 0.05 and c["enabled"] for c in commands(log)),
                 STARTUP_TIMEOUT_S, "the controller's torque reaching the emulator")
        t_stop = time.monotonic()
        bridge.send_signal(signal.SIGSTOP)
        # The stall itself is the stimulus: its length is what the test is about, not a wait.
        time.sleep(0.3)
        controller.send_signal(signal.SIGKILL)
        controller.wait(5)
        time.sleep(0.5)
        t_cont = time.monotonic()
        bridge.send_signal(signal.SIGCONT)
        # Watch what the device receives for 1 s after the resume (1000 periods).
        wait_for(lambda: any(c["sent"] > t_cont + 1.0 for c in commands(log)), 20,
                 "a second of commands after SIGCONT")
        # Judged by when the bridge sent each command (its steady clock, in the packet; the
        # same CLOCK_MONOTONIC as ours), not by when the device read it: a device starved on a
        # loaded machine reads packets sent before the stop after it.
        sent = commands(log)
        after = sorted((c for c in sent if c["sent"] > t_cont), key=lambda c: c["seq"])
        last_before = max(c["seq"] for c in sent if c["sent"] <= t_cont)
        # The values published before the stop, as the packet carries them (float32). One the
        # controller published after t_stop cannot have reached the bridge before the signal
        # stopped it: a message takes far longer through the middleware than a SIGSTOP to land.
        published_before_stop = set()
        for line in stamps.read_text().splitlines():
            t_pub, value = line.split()
            if float(t_pub) < t_stop:
                published_before_stop.add(struct.unpack("<f", struct.pack("<f", float(value)))[0])
        in_flight = (after[:1] if after and after[0]["seq"] == last_before + 1
                     and after[0]["torque"] in published_before_stop else [])
        nonzero = [c for c in after if c["torque"] != 0.0 and c not in in_flight]
        assert not nonzero, (f"{len(nonzero)} nonzero torques decided after SIGCONT, first "
                             f"{nonzero[:3]} (the last packet before it: seq {last_before})")
        # Not vacuous: the bridge did write after the resume (a loaded machine delivers far
        # fewer than the nominal 1000 in that second).
        assert len(after) > 20, "too few commands after the resume to judge"
        assert bridge.poll() is None
    finally:
        if controller is not None and controller.poll() is None:
            controller.kill()
        if bridge.poll() is None:
            bridge.send_signal(signal.SIGCONT)
        node.close()
        stop(bridge)
        stop(emu)
