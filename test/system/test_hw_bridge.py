"""hw_bridge_node + udp_emulator as real processes over real UDP on 127.0.0.1 and real ROS.

Every safety property is checked on what the emulator actually received (its command log), not
on what the bridge says it did.
"""
import math
import signal
import subprocess
import sys
import time

import pytest

from support.ros_process import dies_with_this_thread
from test_hw_support import (BIN, STARTUP_TIMEOUT_S, BridgeTestNode, commands, key_file, read_log,
                             start_bridge, start_emulator, stop, wait_for)

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]

PERIOD = 1e-3
TORQUE_LIMIT = 2.0
RATE_LIMIT = 200.0          # N m/s -> at most 0.2 N m between two writes (capped at one period)
WATCHDOG = 0.05
# The module's rig: its pushes (2 N m) swing the freely hanging link past 40 deg, and a
# violation latches the stop, so the soft limits here are out of reach (they are tested in
# test_plant_faults.py).
RIG_POS_LIMIT = 3.0
# A device error latches only after lasting this long: longer than the emulator process is
# starved on a 2-core machine shared by many (hundreds of ms seen). Latching is tested on its own.
RIG_SILENCE_LATCH = 5.0


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hw")
    log = tmp / "emulator.jsonl"
    emu, port = start_emulator(log, "--log-steps", "1")
    bridge = start_bridge(port, tmp / "bridge.out", torque_limit=TORQUE_LIMIT,
                          torque_rate_limit=RATE_LIMIT, watchdog_timeout=WATCHDOG,
                          position_min=-RIG_POS_LIMIT, position_max=RIG_POS_LIMIT,
                          command_reject_limit=50.0, device_silence_latch=RIG_SILENCE_LATCH,
                          # status every 0.1 s: the tests wait for its counters (cumulative) and
                          # levels; none judges anything over a status period
                          **{"diagnostic_updater.period": 0.1})
    node = BridgeTestNode()
    try:
        wait_for(lambda: node.joint_states, STARTUP_TIMEOUT_S, "joint_states from the bridge")
        yield dict(log=log, emu=emu, bridge=bridge, node=node, tmp=tmp)
    finally:
        node.close()
        stop(bridge)
        stop(emu)


def enabled_torques(log, since):
    return [(c["t"], c["torque"]) for c in commands(log) if c["t"] >= since and c["enabled"]]


def _process_state(pid: int) -> str:
    """The one-letter state of a process (``/proc/<pid>/stat``): "T" when stopped."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0]


@pytest.mark.parametrize("end", ["killed_while_publishing", "stopped_then_killed"])
def test_watchdog_when_the_controller_process_is_killed(rig, end):
    """The controller dies by SIGKILL; zero reaches the device within the watchdog of the last
    command the bridge got, and stays zero. ``stopped_then_killed``: the controller is first
    silent for twice the watchdog, then writes down a value and stops (SIGSTOP) before publishing
    it, as a controller starved on a loaded machine does (seen in CI); the watchdog must act on
    the silence, before the kill, and the unpublished value must never reach the device."""
    log = rig["log"]
    stamps = rig["tmp"] / f"controller_publish_times_{end}.txt"
    t_start = time.monotonic()
    controller = subprocess.Popen([sys.executable, "-c", CONTROLLER, "0.3", str(stamps),
                                   str(2 * WATCHDOG)],
                                  preexec_fn=dies_with_this_thread())
    try:
        wait_for(lambda: any(0.3 <= q <= 0.34 for _, q in enabled_torques(log, t_start)),
                 STARTUP_TIMEOUT_S, "the controller's torque reaching the emulator")
        if end == "stopped_then_killed":
            controller.send_signal(signal.SIGUSR1)   # go silent, then stop at the next value
            wait_for(lambda: _process_state(controller.pid) == "T", STARTUP_TIMEOUT_S,
                     "the controller to stop itself")
        else:
            time.sleep(0.3)
        t_kill = time.monotonic()
        controller.send_signal(signal.SIGKILL)
        controller.wait(5)
        time.sleep(WATCHDOG + 1.5)   # then watch it stay zero for 1.5 s
    finally:
        if controller.poll() is None:
            controller.kill()
    # The controller wrote each value (distinct, 1e-6 apart; f32 on the wire is exact to ~3e-8
    # here) before publishing it; the kill, or its own stop, may fall between the two.
    published = [float(line.split()[1]) for line in stamps.read_text().splitlines()
                 if len(line.split()) == 2]
    # Each command the device took, with when it took it ("t") and when the bridge sent it
    # ("sent", the packet's host_time_us): CLOCK_MONOTONIC, one clock for every process here.
    cmds = [c for c in commands(log) if c["t"] >= t_start]
    received = [(c["t"], c["torque"]) for c in cmds]
    # The last torque the device had must be one the controller published; where the bridge got
    # it first is when the watchdog's time began. (Not "the first zero after the last value
    # written down": a controller starved past the watchdog is zeroed before it dies, and the
    # value it wrote down last may never have been published.)
    last_value = next(q for _, q in reversed(received) if q != 0.0)
    assert any(abs(last_value - v) < 1e-7 for v in published), last_value
    first_last = next(c for c in cmds if abs(c["torque"] - last_value) < 1e-7)
    zero = next(c for c in cmds if c["t"] > first_last["t"] and c["torque"] == 0.0)
    assert all(q == 0.0 for t, q in received if t >= zero["t"]), "torque came back after zero"
    if end == "stopped_then_killed":
        assert zero["t"] < t_kill, "the watchdog waited for the kill instead of the silence"
        unpublished = published[-1]
        assert not any(abs(q - unpublished) < 1e-7 for _, q in received), unpublished
    # Judged on the bridge's own send stamps: it sent the last command at once when it took it
    # (take_command writes), so its watchdog began at or before that send; the zero goes out at
    # the first check of its 1 kHz loop past the watchdog. So the zero is sent within the
    # watchdog plus one gap between two of the bridge's sends (one period plus how late its
    # loop ran), plus the stretches between a check's clock reading and its packet's stamp:
    # microseconds, unless the thread was preempted there, which then shows as a late send;
    # bounded by a second longest gap. The device's own lag in taking the zero (the emulator
    # process is starved too on a loaded machine) is measured and reported apart; it is not the
    # bridge's: two starvations at different moments (bridge 4 ms, emulator 4 ms) added up past
    # a bound made of one gap at the device (CI beside two CPU-bound processes: 59.9 > 59.4 ms).
    sent = [c["sent"] for c in cmds if first_last["sent"] <= c["sent"] <= zero["sent"]]
    gap = max(b - a for a, b in zip(sent, sent[1:]))
    reaction = zero["sent"] - first_last["sent"]
    print(f"\nwatchdog ({end}): the bridge sent zero torque {reaction * 1e3:.1f} ms after it sent "
          f"the last command (longest gap between its sends meanwhile {gap * 1e3:.1f} ms); the "
          f"device took it {(zero['t'] - zero['sent']) * 1e3:.1f} ms after, "
          f"{(zero['t'] - first_last['t']) * 1e3:.1f} ms after it took the last command and "
          f"{(zero['t'] - t_kill) * 1e3:.1f} ms after SIGKILL (watchdog {WATCHDOG * 1e3:.0f} ms)")
    assert reaction <= WATCHDOG + 2 * gap, (reaction, gap)


CONTROLLER = r"""
import os, signal, sys, time, rclpy
from std_msgs.msg import Float64
from flexlink_ros import qos
from flexlink_common import topics
rclpy.init()
node = rclpy.create_node("fake_controller")
pub = node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
torque = float(sys.argv[1])
stop_asked = []
signal.signal(signal.SIGUSR1, lambda *_: stop_asked.append(True))
with open(sys.argv[2], "w", buffering=1) as stamps:
    for k in range(30000):          # bounded: at most 60 s
        value = torque + 1e-6 * k   # distinct, so the device's log shows which one it got
        if stop_asked:
            time.sleep(float(sys.argv[3]))   # silent, as if starved
            stamps.write(f"{time.monotonic()} {value!r}\n")
            os.kill(os.getpid(), signal.SIGSTOP)   # written down, never published
        stamps.write(f"{time.monotonic()} {value!r}\n")
        pub.publish(Float64(data=value))
        time.sleep(0.002)
"""


def test_torque_and_rate_limits_and_bad_commands(rig):
    node, log = rig["node"], rig["log"]
    # Bad commands are counted: each is sent alone and the next only after the bridge counted it.
    # The bridge keeps only the newest command (qos.COMMAND_LATEST, depth 1), so a command sent
    # while it has not yet taken the one before replaces that one unread; on a loaded machine its
    # executor may lag by many 2 ms steps. Nothing before this test sent a bad command.
    nonfinite, out_of_range = "safety.rejected_nonfinite", "safety.rejected_out_of_range"
    stale = "safety.rejected_stale"
    wait_for(lambda: nonfinite in node.diag, STARTUP_TIMEOUT_S, "the bridge's first diagnostics")
    expected = {nonfinite: node.diag_value(nonfinite), out_of_range: node.diag_value(out_of_range)}
    for value, key in ((float("nan"), nonfinite), (float("inf"), nonfinite),
                       (float("-inf"), nonfinite), (1000.0, out_of_range),
                       (-1000.0, out_of_range)):
        expected[key] += 1
        # A command published while the bridge's loop was held off longer than the watchdog (a
        # starved process) is rightly discarded as stale, before it is judged (rejected_stale):
        # then it is sent again, stamped anew. Diagnostics come every 0.1 s of the bridge's clock
        # here (diagnostic_updater.period): the timeout only bounds a hang.
        while node.diag_value(key) < expected[key]:
            stale_before = node.diag_value(stale)
            node.publish(value)
            wait_for(lambda: node.diag_value(key) >= expected[key]
                     or node.diag_value(stale) > stale_before, 30, f"{value!r} counted")
        assert node.diag_value(key) == expected[key], f"{value!r} counted more than once"
    t0 = time.monotonic()
    # 0.8 s: a huge request, NaN, Inf and an absurd value, 2 ms apart each: whichever of them the
    # bridge takes, the device must only ever get finite torque within the limits.
    for _ in range(100):
        for value in (20.0, float("nan"), float("inf"), 1000.0):
            node.publish(value)
            time.sleep(0.002)
    got = enabled_torques(log, t0)
    assert len(got) > 50, "the emulator received too few commands to judge"
    torques = [t for _, t in got]
    assert all(math.isfinite(t) for t in torques)
    # float32 on the wire: 2.0 is exact, so the clamp must hold exactly (tiny epsilon for f32).
    assert max(abs(t) for t in torques) <= TORQUE_LIMIT + 1e-6
    assert max(torques) == pytest.approx(TORQUE_LIMIT, abs=1e-6)   # it did reach the limit
    # Rate: every step between two received commands is within rate * period, except a drop to
    # exactly zero (position limit / watchdog remove torque at once by design).
    steps = [abs(b - a) for a, b in zip(torques, torques[1:]) if b != 0.0]
    assert max(steps) <= RATE_LIMIT * PERIOD + 1e-6
    assert rig["bridge"].poll() is None


def test_estop_latches_and_reset_restores(rig):
    node, log = rig["node"], rig["log"]
    node.command_for(0.2, 0.3)
    t_call = time.monotonic()
    assert node.call_trigger("estop").success
    node.command_for(0.2, 0.5)
    # The bridge writes a disabled zero under its lock before it replies; packets it sent before
    # may still reach the device after the reply on a loaded machine (the emulator takes one per
    # 1 ms step), so judge by order, not by a time after the reply: from the first disabled
    # command on, every command must be a disabled zero.
    since_call = [c for c in commands(log) if c["t"] >= t_call]
    first_off = next(i for i, c in enumerate(since_call) if not c["enabled"])
    during = since_call[first_off:]
    assert during and all(c["torque"] == 0.0 and not c["enabled"] for c in during)
    assert wait_for(lambda: node.diag_level == 2 and "estop" in node.diag_message, 3,
                    "an ERROR diagnostic naming the e-stop")
    reply = node.call_trigger("reset_estop")
    assert reply.success and "new torque command" in reply.message
    t_reset = time.monotonic()
    # Torque flows again (not necessarily 0.2 every time: the link may still be past the soft
    # limit from the test before, where outward torque is refused until it swings back in):
    # command until some reaches the device, bounded only as a hang guard.
    wait_for(lambda: (node.command_for(0.2, 0.1) or True) and any(
        t != 0.0 for _, t in enabled_torques(log, t_reset)), STARTUP_TIMEOUT_S,
        "torque at the device after reset_estop")


def test_sigterm_leaves_zero_torque(rig):
    node, log = rig["node"], rig["log"]
    t0 = time.monotonic()

    def torque_applied():
        # commanded until the torque is at the emulator (at load ~25, 50 ms of commands were
        # not there yet when the log was read right after them)
        node.command_for(0.05, 1.0)
        return any(t != 0.0 for _, t in enabled_torques(log, t0))
    wait_for(torque_applied, STARTUP_TIMEOUT_S, "the commanded torque at the emulator")
    stop(rig["bridge"], signal.SIGTERM)
    assert rig["bridge"].returncode == 0
    # The bridge is gone, so nothing is sent any more; the emulator logs its last packets when
    # it gets to them (a loaded machine delays it): wait for the log to end in its zero.
    wait_for(lambda: (lambda last: last["torque"] == 0.0 and not last["enabled"])(commands(log)[-1]),
             STARTUP_TIMEOUT_S, "the bridge's last command, a disabled zero, at the emulator")


def test_packet_faults_counted_and_sigint_zeroes(tmp_path):
    log = tmp_path / "emulator.jsonl"
    emu, port = start_emulator(log, "--drop-every", "50", "--duplicate-every", "70",
                               "--reorder-every", "90", "--corrupt-every", "110")
    bridge = start_bridge(port, tmp_path / "bridge.out")
    node = BridgeTestNode("hw_test_faults")
    try:
        wait_for(lambda: node.joint_states, STARTUP_TIMEOUT_S, "joint_states")
        node.command_for(0.1, 2.0)
        # A flipped byte fails the MAC: protocol v3 counts it as unauthenticated; a reordered
        # sample arrives behind the one after it.
        wait_for(lambda: node.diag_value("driver.unauthenticated") > 0, 5, "diagnostics with counters")
        for key in ("driver.lost", "driver.behind", "driver.duplicated", "driver.unauthenticated"):
            assert node.diag_value(key) > 0, key
        # The point is that samples keep coming after the faults, judged on the samples' own
        # stamps: how many is the machine's speed, not the bridge's behaviour (at load ~25 the
        # bridge itself stamped 16 in that half second; 16 reached the test in 0.5 s of its own
        # time at load ~22, where the test asked for 20).
        n, t_faults = len(node.joint_stamps), node.joint_stamps[-1]
        wait_for(lambda: node.joint_stamps[-1] >= t_faults + 0.5, STARTUP_TIMEOUT_S,
                 "samples stamped half a second after the faults")
        assert len(node.joint_stamps) - n >= 2, "the bridge stopped publishing"
        assert stop(bridge, signal.SIGINT) == 0
        wait_for(lambda: (lambda last: last["torque"] == 0.0 and not last["enabled"])(
            commands(log)[-1]), STARTUP_TIMEOUT_S,
            "the bridge's last command, a disabled zero, at the emulator")
    finally:
        node.close()
        stop(bridge)
        stop(emu)


def test_no_device_at_all_is_an_error_not_a_crash_loop(tmp_path):
    # A port nobody listens on (bound, then closed; loopback only).
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    # In a namespace of its own, judged on its own status: the module's rig bridge may still run
    # beside it, and at load ~25 its ERROR (its starved emulator "not answering") was taken for
    # this one's while this one was still importing (then killed there by the SIGINT: exit -2).
    bridge = start_bridge(port, tmp_path / "bridge.out", namespace="/nodevice")
    node = BridgeTestNode("hw_test_nodevice", bridge="/nodevice/hw_bridge_node")
    try:
        wait_for(lambda: node.diag_level == 2, STARTUP_TIMEOUT_S, "an ERROR diagnostic")
        assert "not answering" in node.diag_message
        time.sleep(1.0)
        assert bridge.poll() is None
        assert node.diag_value("driver_errors") >= 1
    finally:
        node.close()
        assert stop(bridge) == 0



def test_bridge_streams_and_enables_the_drive_only_once_the_loop_is_connected(tmp_path):
    """The bridge measures the strain bias, then publishes nothing and keeps the drive disabled
    (zero torque, not enabled, at the device) until joint_states has a subscriber and
    torque_command a publisher; then it runs. In its own namespace, so the module's running
    rig (whose test node publishes torque_command) is not part of this loop."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_ros import qos
    from flexlink_common import topics

    log = tmp_path / "emulator.jsonl"
    emu, port = start_emulator(log)
    out = tmp_path / "bridge.out"
    bridge = subprocess.Popen([str(BIN / "hw_bridge_node"), "--ros-args", "-r", "__ns:=/gate",
                               "-p", f"udp.device_port:={port}",
                               "-p", f"udp.key_file:={key_file(tmp_path)}"],
                              stdout=open(out, "w"), stderr=subprocess.STDOUT,
                              preexec_fn=dies_with_this_thread())
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("gate_listener", namespace="/gate", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    samples = []
    node.create_subscription(JointState, topics.JOINT_STATES, samples.append, qos.SAMPLES)

    def spin(seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)

    try:
        wait_for(lambda: "torque_command publisher (0/1)" in out.read_text(), STARTUP_TIMEOUT_S,
                 "the bridge waiting for a command publisher")
        spin(1.0)                                 # > start_delay: it would have started by now
        assert samples == [], "the bridge published before the loop was connected"
        sent = commands(log)
        assert sent and all(c["torque"] == 0.0 and not c["enabled"] for c in sent), sent[-3:]
        node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while not samples and time.monotonic() < deadline:
            spin(0.1)
        assert samples, out.read_text()
        assert "publishing the first sample" in out.read_text()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
        stop(bridge)
        stop(emu)
