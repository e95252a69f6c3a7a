"""Helpers (no tests) for the hardware-bridge tests: start the UDP emulator and the bridge as real processes
on loopback, and a test-side rclpy node that commands torque and watches topics and diagnostics.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from support.ros_process import REALTIME_LOOP_ENV, dies_with_this_thread

BIN = Path(sys.executable).parent
# Bounds a hang only: rclpy + model start-up took more than 30 s at load average ~20 on 2 cores.
STARTUP_TIMEOUT_S = 120.0


def key_file(folder: Path) -> Path:
    """The test's pre-shared key file in ``folder`` (created once, mode 0600)."""
    from flexlink_hw.key_file import write_key_file
    path = Path(folder) / "udp.key"
    if not path.exists():
        write_key_file(path)
    return path


def start_emulator(log_path: Path, *extra: str) -> tuple[subprocess.Popen, int]:
    """Start `udp_emulator --port 0` on 127.0.0.1 with the key file beside ``log_path``; return
    the process and its port (from its ready file, beside the log)."""
    from flexlink_common.ready_file import wait_for_ready_file
    ready_file = Path(log_path).with_suffix(".ready")
    ready_file.unlink(missing_ok=True)
    proc = subprocess.Popen([str(BIN / "udp_emulator"), "--bind", "127.0.0.1", "--port", "0",
                             "--key-file", str(key_file(Path(log_path).parent)),
                             "--log", str(log_path), "--ready-file", str(ready_file), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=dies_with_this_thread())
    ready = wait_for_ready_file(ready_file, STARTUP_TIMEOUT_S, pid=proc.pid,
                                alive=lambda: proc.poll() is None)
    if ready is None:
        stop(proc)
        raise RuntimeError(f"udp_emulator did not start: {proc.stdout.read()}")
    return proc, int(ready["port"])


def raw_session(sock, key: bytes, port: int, timeout: float = 10.0) -> tuple[int, bytes]:
    """Open a protocol-v3 session with the device on 127.0.0.1:``port`` from the bare UDP socket
    ``sock`` (hello, challenge): returns (session number, session key). The caller sends the
    session's first command."""
    import secrets

    from flexlink_hw import udp_protocol as proto
    nonce = secrets.token_bytes(proto.NONCE_SIZE)
    sock.sendto(proto.encode_hello(proto.Hello(nonce), key), ("127.0.0.1", port))
    deadline = time.monotonic() + timeout
    while True:
        assert time.monotonic() < deadline, "no challenge from the device"
        try:
            data = sock.recv(2048)
        except OSError:        # socket.timeout
            continue
        if len(data) == proto.CHALLENGE_SIZE:
            ch = proto.decode_challenge(data, key)
            if ch.host_nonce == nonce:
                return ch.session, proto.session_key(key, ch.boot_nonce, ch.session, nonce)


def give_realtime_priority(proc: subprocess.Popen, priority: int = 50) -> None:
    """SCHED_FIFO at ``priority`` for every thread of ``proc`` (a plain program such as the
    emulator, which does not read FLEXLINK_RT_PRIORITY): a device keeps its own time whatever
    else runs, so a test that judges the device's timing gives it the CPU it needs (root)."""
    for task in os.listdir(f"/proc/{proc.pid}/task"):
        os.sched_setscheduler(int(task), os.SCHED_FIFO, os.sched_param(priority))


def start_bridge(port: int, out_path: Path, namespace: str | None = None,
                 **params) -> subprocess.Popen:
    """Start hw_bridge_node on ``port`` with the key file beside ``out_path`` (as the emulator's),
    in ``namespace`` if given."""
    params.setdefault("udp.key_file", key_file(Path(out_path).parent))
    args = [str(BIN / "hw_bridge_node"), "--ros-args", "-p", f"udp.device_port:={port}"]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    for name, value in params.items():
        args += ["-p", f"{name}:={value!r}" if isinstance(value, float) else f"{name}:={value}"]
    return subprocess.Popen(args, stdout=open(out_path, "w"), stderr=subprocess.STDOUT,
                            preexec_fn=dies_with_this_thread())


def run_device_check(device: list[str], folder: Path) -> subprocess.CompletedProcess:
    """Run `flexlink-device-check --spawn` on the device program ``device`` (the checker starts
    and restarts it; key file in ``folder``); return the checker's completed process.

    A device that reads FLEXLINK_RT_PRIORITY runs under the real-time set-up (SCHED_FIFO; the
    C device applies it before it starts its rig process, which inherits it, and the Python
    emulator applies it itself), so the tests that spawn one are marked ``realtime``. A real device keeps its own time on its own hardware; an
    emulated one is a host process, and its device-timeout verdict (100 ms + 50 ms, on its own
    clock) is only about the device if the host cannot hold its loop off: the C device waits on
    its rig process every period, and at normal priority a fresh-clone suite held that pair off
    80 ms past the bound."""
    import shlex
    return subprocess.run([str(BIN / "flexlink-device-check"), "--spawn", shlex.join(device),
                           "--key-file", str(key_file(folder))],
                          capture_output=True, text=True, timeout=150,
                          env={**os.environ, **REALTIME_LOOP_ENV},
                          preexec_fn=dies_with_this_thread())


def stop(proc: subprocess.Popen, sig=signal.SIGINT, timeout=60.0) -> int:
    """Signal a process we started and wait for it (SIGKILL only as a last resort). The timeout
    bounds a hang: a node's orderly exit (acknowledgements, executor shutdown) took more than
    10 s at load ~25."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


#: path -> (inode, bytes parsed, events): what read_log parsed of each log so far.
_PARSED_LOGS: dict[str, tuple[int, int, list[dict]]] = {}


def read_log(path: Path) -> list[dict]:
    """Every event of a JSON-lines log (the emulator's, the device's), in order.

    Tests poll these logs every 20 ms while the device writes one line per period (500 a
    second with ``--log-steps 1``): parsing the whole file at each poll cost more CPU than the
    processes under test. So each call parses only the complete lines added since the last
    one (a log written anew, another inode or shorter, is parsed from its start)."""
    path = str(path)
    with open(path, "rb") as f:
        inode, size = os.fstat(f.fileno()).st_ino, os.fstat(f.fileno()).st_size
        known_inode, offset, events = _PARSED_LOGS.get(path, (inode, 0, []))
        if known_inode != inode or size < offset:
            offset, events = 0, []
        f.seek(offset)
        data = f.read()
    complete = data.rfind(b"\n") + 1        # a line being written right now waits for the next call
    for line in data[:complete].splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            pass   # not an event
    _PARSED_LOGS[path] = (inode, offset + complete, events)
    return list(events)


def commands(path: Path) -> list[dict]:
    """Every command packet the emulator accepted, in arrival order."""
    return [e for e in read_log(path) if e["event"] == "command"]


def wait_for(predicate, timeout: float, what: str, poll: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class BridgeTestNode:
    """A test-side node on its own context and executor thread."""

    def __init__(self, name="hw_test", bridge: str | None = None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64

        from flexlink_ros import diagnostics_keys as keys
        from flexlink_ros import qos
        from flexlink_common import topics
        from flexlink_ros.diagnostics_tap import DiagnosticsTap
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.pub = self.node.create_publisher(Float64, topics.TORQUE_COMMAND, qos.COMMAND)
        self.joint_states = []
        self.joint_stamps = []      # the samples' header stamps [s], in arrival order
        self._lock = threading.Lock()
        self.node.create_subscription(JointState, topics.JOINT_STATES, self._on_js, qos.SAMPLES)
        # ``bridge``: the tapped bridge's qualified name, when another bridge may run beside it
        self.tap = DiagnosticsTap(self.node, bridge or keys.HwBridgeNode.NAME)
        self._Float64 = Float64
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _spin(self):
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_js(self, msg):
        with self._lock:
            self.joint_states.append((time.monotonic(), msg.position[0], msg.effort[0]))
            self.joint_stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    @property
    def diag(self) -> dict:
        """The bridge's latest diagnostics key/values (empty before the first status)."""
        return self.tap.values

    @property
    def diag_level(self):
        return self.tap.level

    @property
    def diag_message(self) -> str:
        return self.tap.message

    def publish(self, torque: float):
        self.pub.publish(self._Float64(data=float(torque)))

    def command_for(self, torque: float, seconds: float, rate_hz: float = 500.0):
        """Publish a constant torque for `seconds` (bounded loop)."""
        n = max(1, int(seconds * rate_hz))
        for _ in range(n):
            self.publish(torque)
            time.sleep(1.0 / rate_hz)

    def call_trigger(self, service: str, timeout: float = 10.0):
        from std_srvs.srv import Trigger
        client = self.node.create_client(Trigger, service)
        assert client.wait_for_service(timeout_sec=timeout), f"service {service} not available"
        future = client.call_async(Trigger.Request())
        wait_for(future.done, timeout, f"{service} response")
        return future.result()

    def diag_value(self, key: str) -> float:
        return self.tap.number(key)

    def close(self):
        import rclpy
        self._running = False
        self._thread.join(2.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


_PF_KTHREAD = 0x00200000      # /proc/<pid>/stat flags: a kernel thread (migration/N, ...)
_KERNEL_THREADS: set[int] = set()


def _is_kernel_thread(pid: int) -> bool:
    if pid not in _KERNEL_THREADS:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        # the fields after the name: field k of proc(5) at k - 3; flags is field 9
        if int(stat[stat.rindex(")") + 2:].split()[6]) & _PF_KTHREAD:
            _KERNEL_THREADS.add(pid)
            return True
        return False
    return True


def foreign_realtime_tasks(priority: int) -> set[tuple[int, str, int]]:
    """(pid, name, priority) of every user-space process, not this one nor one it started, that
    has a thread at SCHED_FIFO or SCHED_RR at ``priority`` or above: what can hold a real-time
    loop of that priority off its CPU (a task of the same priority runs until it blocks).
    Normal-priority load cannot; another session's real-time loop on this machine can."""
    import psutil
    me = psutil.Process()
    ours = {me.pid, *(p.pid for p in me.children(recursive=True))}
    found = set()
    for pid in map(int, filter(str.isdigit, os.listdir("/proc"))):
        try:
            if pid in ours or _is_kernel_thread(pid):
                continue
            for tid in map(int, os.listdir(f"/proc/{pid}/task")):
                if (os.sched_getscheduler(tid) in (os.SCHED_FIFO, os.SCHED_RR)
                        and os.sched_getparam(tid).sched_priority >= priority):
                    with open(f"/proc/{pid}/comm") as f:
                        found.add((pid, f.read().strip(), os.sched_getparam(tid).sched_priority))
                    break
        except (OSError, ValueError):
            continue                           # exited meanwhile

    def started_here(pid):                     # since the children were listed
        try:
            return me in psutil.Process(pid).parents()
        except psutil.Error:
            return True                        # exited: it cannot hold us off any more
    return {task for task in found if not started_here(task[0])}


class RealtimeWatch:
    """Samples :func:`foreign_realtime_tasks` every ``period_s`` on a thread while a real-time
    loop runs (``with RealtimeWatch(50) as watch: ...``; then ``watch.seen``). A sweep asks the
    scheduler about every thread on the machine (a few ms of CPU): once a second catches any
    loop that runs for seconds, as the ones that disturb ours do."""

    def __init__(self, priority: int, period_s: float = 1.0):
        self.priority, self.period_s = int(priority), period_s
        self.seen: set[tuple[int, str, int]] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="realtime-watch")

    def _run(self):
        while True:
            self.seen |= foreign_realtime_tasks(self.priority)
            if self._stop.wait(self.period_s):
                return

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(10)
