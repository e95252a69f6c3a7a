"""Helpers for tests that start flexlink node processes and talk to them over ROS.

- :class:`NodeProcess`: a child process (a console script from the venv, or any command) whose
  merged stdout/stderr is collected by a thread, with ``wait_for_output`` and orderly stop
  (:class:`flexlink_ros.child_process.ChildProcess`, the runner the bring-up and the benches use).
- :class:`RosProbe`: an rclpy node *in the test process* (own context) with ``spin_until``, and
  ``wait_ready`` on a node's latched readiness (:mod:`flexlink_ros.readiness`): tests wait for a
  node to be ready on that status, never on its log lines.

Timeouts are generous on purpose (rclpy start-up takes 1-2 s, more on a loaded 2-core machine);
they bound how long a failing test hangs, they are never used to measure speed.
"""
from __future__ import annotations

import fcntl
import math
import os
import random
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

from flexlink_ros.child_process import ChildProcess, death_signal_setter

VENV_BIN = Path(sys.executable).parent
START_TIMEOUT_S = 60.0   # bounds a failing test only: a node starts in ~2 s quiet, 20-30 s at load 15-20


def executable(name: str) -> str:
    """Path of a console script installed next to the test interpreter."""
    path = VENV_BIN / name
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: run `make venv` (pip install -e .)")
    return str(path)


def dies_with_this_thread(sig: int = signal.SIGTERM):
    """A ``preexec_fn`` for a test's own ``subprocess.Popen``: the child gets ``sig`` when the
    thread that started it dies, whatever killed it, SIGKILL included (``PR_SET_PDEATHSIG``, as
    the bring-up starts its nodes), so a killed pytest leaves no emulator or node running.
    SIGTERM by default: a node's orderly stop, bounded by node_main's ``ORPHAN_EXIT_BOUND_S``.
    Start such a child from a thread that lives as long as it should (the test's own)."""
    return death_signal_setter(os.getpid(), sig)


class NodeProcess(ChildProcess):
    """A child process with collected output (:class:`flexlink_ros.child_process.ChildProcess`).
    It stops when the thread that started it dies (``die_with_parent``: SIGTERM by
    ``PR_SET_PDEATHSIG``), so a killed pytest leaves no node behind.

    Parameters
    ----------
    command : sequence of str
        The command; a bare console-script name is looked up in the venv's bin.
    env : dict, optional
        Extra environment variables (on top of this process's environment).
    """

    def __init__(self, command: Sequence[str], env: dict | None = None,
                 cwd: str | Path | None = None):
        command = list(command)
        if os.sep not in command[0] and (VENV_BIN / command[0]).exists():
            command[0] = str(VENV_BIN / command[0])
        super().__init__(command, env=env, cwd=cwd, die_with_parent=True)

    def wait_for_output(self, text: str, timeout: float = START_TIMEOUT_S) -> bool:
        """True once ``text`` appeared in the output; False on timeout or process exit."""
        return super().wait_for_output(text, timeout)

    def wait(self, timeout: float = START_TIMEOUT_S) -> int:
        return super().wait(timeout)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL of the whole process group if it does not end in ``timeout``."""
        return super().stop(timeouts=(timeout,))


# ---------------------------------------------------------------- ROS domains for concurrent runs
#: Fast DDS's port mapping (RTPS 2.x, section 9.6.1.1): domain d owns the UDP ports
#: ``PB + DG * d`` to ``PB + DG * (d + 1) - 1`` (discovery and user traffic, every participant).
_FASTDDS_PORT_BASE, _FASTDDS_DOMAIN_GAIN = 7400, 250


def _udp_sockets():
    """(port, bytes queued to receive, datagrams dropped) of every bound UDP socket on this
    machine, IPv4 and IPv6 (the kernel's tables: rx_queue, and drops, the last column)."""
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            yield (int(fields[1].rsplit(":", 1)[1], 16), int(fields[4].split(":")[1], 16),
                   int(fields[-1]))


def udp_socket_drops() -> dict[int, int]:
    """Every bound UDP port on this machine (IPv4 and IPv6) and the datagrams the kernel dropped
    at its sockets (their receive buffers full), summed per port."""
    drops: dict[int, int] = {}
    for port, _, dropped in _udp_sockets():
        drops[port] = drops.get(port, 0) + dropped
    return drops


def udp_queued_bytes(port: int) -> int:
    """Bytes waiting to be read at the UDP sockets bound to ``port`` (in the kernel's accounting:
    each datagram's buffer size), 0 if none is bound."""
    return sum(queued for bound, queued, _ in _udp_sockets() if bound == port)


def _bound_udp_ports() -> set[int]:
    return set(udp_socket_drops())


def worker_domains() -> range:
    """The ROS domain ids this pytest process may use. Domain ids 1-100 are safe for Fast DDS on
    Linux; under pytest-xdist, worker ``gwK`` of ``N`` (``PYTEST_XDIST_WORKER``,
    ``PYTEST_XDIST_WORKER_COUNT``) owns the K-th of N equal slices, so no two workers of one
    session ever share a domain (workers inherit the controller's environment, and with it one
    ``ROS_DOMAIN_ID``)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if not worker.startswith("gw") or count <= 1:
        return range(1, 101)
    size = 100 // count
    if size < 2:
        raise RuntimeError(f"{count} pytest-xdist workers leave fewer than 2 ROS domains each")
    index = int(worker[2:])
    return range(1 + index * size, 1 + (index + 1) * size)


def _domains_in_use() -> set[int]:
    """Domains a participant on this machine uses now (a bound UDP port in the domain's Fast
    DDS port range)."""
    return {(port - _FASTDDS_PORT_BASE) // _FASTDDS_DOMAIN_GAIN for port in _bound_udp_ports()
            if port >= _FASTDDS_PORT_BASE}


#: Claims of domains by this process: domain -> the descriptor of its lock file, held (flock)
#: until this process ends, so no other pytest process on this machine (another worker, another
#: clone's session, another user's) is handed the same domain while this one may use it. A
#: participant's bound ports only show a domain in use while its nodes run; between two tests a
#: domain looks free although its session will use it again.
_CLAIMED: dict[int, int] = {}


def _claim(domain: int) -> bool:
    """Take the machine-wide claim on ``domain`` (a non-blocking ``flock`` on
    ``$TMPDIR/flexlink-ros-domain-<domain>.lock``); False if another live process holds it or
    the lock file cannot be opened. The descriptor is not inherited by children (Python opens
    it close-on-exec), so the claim ends with this process, however it ends."""
    if domain in _CLAIMED:
        return True
    path = Path(tempfile.gettempdir()) / f"flexlink-ros-domain-{domain}.lock"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _CLAIMED[domain] = fd
    return True


def _draw_domain(candidates: list[int]) -> int | None:
    """A domain of ``candidates`` drawn at random and claimed; None if every one is claimed."""
    candidates = list(candidates)
    random.SystemRandom().shuffle(candidates)
    return next((d for d in candidates if _claim(d)), None)


def session_domain_id() -> int:
    """This pytest process's own domain (conftest.py): drawn at random from
    :func:`worker_domains`, avoiding the domains in use on the machine, and claimed for this
    process's lifetime (:func:`_claim`), so concurrent sessions (other clones, other users)
    never share one. If every domain of the slice is claimed, one is drawn unclaimed (a
    collision is then possible, as before claims existed)."""
    domains = worker_domains()
    in_use = _domains_in_use()
    free = [d for d in domains if d not in in_use]
    domain = _draw_domain(free)
    return domain if domain is not None else random.SystemRandom().choice(free or list(domains))


def spare_domain_id() -> int:
    """A ROS domain id of this process's :func:`worker_domains` other than this session's, than
    any handed out before in this process, than any a participant on this machine uses now and
    than any another process claims: for a set-up that runs beside another one at the same time
    and must not see it (pass it to the children as ``ROS_DOMAIN_ID`` and to
    :class:`RosProbe`). Claimed for this process's lifetime like the session's; never another
    xdist worker's."""
    taken = {int(os.environ["ROS_DOMAIN_ID"]), *_HANDED_OUT, *_domains_in_use()}
    domains = worker_domains()
    domain = _draw_domain([d for d in domains if d not in taken])
    if domain is None:
        raise RuntimeError(f"no spare ROS domain id left in {domains.start}-{domains.stop - 1}: "
                           "every one is this process's already, in use or claimed by another "
                           "process (flexlink-ros-domain-*.lock in the temporary folder)")
    _HANDED_OUT.add(domain)
    return domain


_HANDED_OUT: set[int] = set()


class RosProbe:
    """An rclpy node in the test process, on its own context, for publishing and listening."""

    def __init__(self, name: str = "test_probe", namespace: str | None = None,
                 domain_id: int | None = None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.context = rclpy.Context()
        # domain_id None: the session's (ROS_DOMAIN_ID, conftest.py)
        rclpy.init(context=self.context, domain_id=domain_id)
        kwargs = {"context": self.context}
        if namespace:
            kwargs["namespace"] = namespace
        self.node = Node(name, **kwargs)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._readiness_subscriptions: list = []

    def spin_until(self, predicate: Callable[[], bool], timeout: float = START_TIMEOUT_S) -> bool:
        """Spin until ``predicate()`` is true; False on timeout."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def readiness(self, node_name: str, namespace: str | None = None) -> list:
        """Subscribe the readiness of ``node_name``; the list collects every status received
        (as key-value dicts, :func:`flexlink_ros.readiness.status_values`)."""
        from diagnostic_msgs.msg import DiagnosticStatus

        from flexlink_ros.readiness import ready_qos, ready_topic_of, status_values
        got: list = []
        self._readiness_subscriptions.append(self.node.create_subscription(
            DiagnosticStatus, ready_topic_of(node_name, namespace),
            lambda msg: got.append(status_values(msg)), ready_qos()))
        return got

    def wait_ready(self, node_name: str, pid: int | None = None, namespace: str | None = None,
                   timeout: float = START_TIMEOUT_S) -> bool:
        """True once ``node_name`` (of process ``pid`` if given) has announced it is ready."""
        got = self.readiness(node_name, namespace)
        return self.spin_until(
            lambda: any(pid is None or v.get("pid") == str(pid) for v in got), timeout)

    def wait_for_subscribers(self, publisher, count: int = 1,
                             timeout: float = START_TIMEOUT_S) -> bool:
        return self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout)

    def close(self) -> None:
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


#: How long an idempotent service request (a query: ``get_state``) waits before it is asked
#: again [s]. rmw_fastrtps drops a response it cannot deliver: the server waits at most 100 ms
#: for the client's reply reader to match, and its discovery of a client it has just met can
#: lag the client's discovery of it (services_ready) by more than that on a loaded machine; the
#: response is never sent again. An answer, when it is not lost, is one loopback message once
#: the server's process runs; a query asked again costs nothing, and any answer will do.
QUERY_RETRY_S = 2.0


def ask_until_answered(ask: Callable[[], object], wait: Callable[[Callable[[], bool], float], bool],
                       timeout: float = START_TIMEOUT_S):
    """The response to an idempotent request: ``ask()`` (a service call's future) again every
    :data:`QUERY_RETRY_S` until one of the futures is done, waiting with ``wait(predicate,
    seconds)`` (e.g. :meth:`RosProbe.spin_until`); None when none is answered within
    ``timeout``. Never for a request that changes the server's state (``change_state``)."""
    futures = []
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        futures.append(ask())
        if wait(lambda: any(f.done() for f in futures), min(QUERY_RETRY_S, left)):
            return next(f for f in futures if f.done()).result()
    return None


# ---------------------------------------------------------------- lock-step closed loop
def throttled(predicate: Callable[[], bool], period_s: float = 0.05) -> Callable[[], bool]:
    """``predicate`` evaluated at most every ``period_s``: spin_until calls it after every
    callback, and an O(n) check there makes the probe fall behind a 1 kHz loop."""
    state = {"next": 0.0, "value": False}

    def check():
        now = time.monotonic()
        if now >= state["next"]:
            state["next"], state["value"] = now + period_s, bool(predicate())
        return state["value"]
    return check


def mapped_files(pid: int) -> set[str]:
    """The files mapped into process ``pid`` (``/proc/<pid>/maps``): the shared libraries it has
    loaded, seen from outside it. A process that imported numba has llvmlite's library mapped."""
    with open(f"/proc/{pid}/maps") as maps:
        return {parts[5] for parts in (line.split(maxsplit=5) for line in maps) if len(parts) == 6}


def loaded_numba(pid: int) -> bool:
    """Whether process ``pid`` has numba's compiler (llvmlite's library) loaded: a node whose
    kernels run ahead of time never has (flexlink_common.kernels)."""
    return any("llvmlite" in path for path in mapped_files(pid))


def parse_reference_changes(text: str) -> list[tuple[float, float]]:
    """The controller's ``reference_changes`` diagnostic ("stamp:q_ref;...") as (stamp, q_ref)."""
    pairs = [item.split(":") for item in text.split(";") if item]
    return [(float(t), float(q)) for t, q in pairs]


def bag_diagnostics(bag, node_suffix: str) -> list:
    """Every ``DiagnosticStatus`` of the node whose name ends with ``node_suffix`` recorded on a
    ``.../diagnostics`` topic of the bag, in order (rosbags, no ROS needed)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/diagnostics")]
        for conn, _t, raw in reader.messages(connections=conns):
            out.extend(status for status in ts.deserialize_cdr(raw, conn.msgtype).status
                       if status.name.endswith(node_suffix))
    return out


def header_stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


#: Environment for the loop nodes (plant, estimator, controller) of a test that runs the loop in
#: *real time* and judges its behaviour (a watchdog, a restart): the real-time set-up the docs
#: recommend for a real-time loop (SCHED_FIFO, flexlink_plant.realtime). Under SCHED_OTHER a
#: loaded 2-core machine starves the three Python processes: estimates arrive seconds late,
#: the controllers (rightly) answer none of them, and the behaviour cannot be observed at all.
#: Without the privilege the node logs a warning and runs as before (the test stays
#: load-sensitive there: docs/testing.md).
REALTIME_LOOP_ENV = {"FLEXLINK_RT_PRIORITY": "50"}

#: The shortest control period a lock-step run in the tests uses [s] (the default, 1 kHz).
LOCKSTEP_MIN_PERIOD_S = 1e-3


def _with_depth(profile, depth: int):
    import copy
    out = copy.copy(profile)
    out.depth = int(depth)
    return out


def run_lockstep_loop(controller: str, scenario_file: Path, initial_angle: float,
                      duration_s: float, settings_file: str | None, run_timeout_s: float = 240.0,
                      probe_name: str = "closed_loop_probe", node: str | None = None,
                      node_env: dict | None = None) -> dict:
    """Run sim (lock-step) + estimator + ``<controller>_node`` + scenario as four processes and
    record, in this process, every sample, strain, command and estimate, and the controller's
    last diagnostics. ``node``: the controller's executable (default ``<controller>_node``;
    ``controller_node`` is given ``controller`` as its parameter), ``node_env`` its extra
    environment (e.g. a PYTHONPATH for a controller from outside the package); no
    ``settings_file``: the controller's default. Returns a dict: ``joint_states`` [(stamp, position, effort)], ``strain``,
    ``torque``, ``estimate_stamps``, ``estimated_strain``, ``controller_diag`` (key -> value),
    ``loaded_numba`` (node -> whether it had numba's compiler loaded at the end, the sim's
    excepted: it has ended), ``outputs`` (node -> output text).

    The test's subscriptions are transient-local (:func:`flexlink_ros.qos.publisher_profile`,
    what the nodes offer), so it gets every message from the first whatever the discovery
    timing; the sim waits for two ``joint_states`` subscribers (estimator + this probe).
    """
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from flexlink_ros import diagnostics_keys as keys
    from flexlink_ros import qos, state_msg
    from flexlink_common import topics
    from flexlink_ros.diagnostics_tap import DiagnosticsTap
    from flexlink_ros.qos import publisher_profile

    # The probe's reader histories hold the whole run. The lock-step sim waits for the
    # controller's answer, not for this probe: on a loaded machine the probe's Python executor
    # can fall more than the contract's depth (1000, one second at 1 kHz) behind the loop, and a
    # full KEEP_LAST reader history drops the oldest message. Sized from the run: one message
    # per sample per topic, plus a re-publication for every sample at worst.
    depth = 2 * int(math.ceil(duration_s / LOCKSTEP_MIN_PERIOD_S)) + qos.SAMPLE_DEPTH
    samples_qos = _with_depth(publisher_profile(qos.SAMPLES), depth)
    command_qos = _with_depth(publisher_profile(qos.COMMAND), depth)
    estimate_qos = _with_depth(publisher_profile(qos.ESTIMATE), depth)
    node_name = node or f"{controller}_node"
    node_params = [] if settings_file is None else ["-p", f"settings_file:={settings_file}"]
    if node == "controller_node":
        node_params += ["-p", f"controller:={controller}"]
    with RosProbe(probe_name) as probe:
        rec = {"joint_states": [], "strain": [], "torque": [], "estimate_stamps": [],
               "estimated_strain": [], "controller_diag": {}}
        node = probe.node
        node.create_subscription(JointState, topics.JOINT_STATES,
                                 lambda m: rec["joint_states"].append(
                                     (header_stamp(m), m.position[0], m.effort[0])), samples_qos)
        node.create_subscription(Float64, topics.STRAIN,
                                 lambda m: rec["strain"].append(m.data), samples_qos)
        upstream = [
            node.create_subscription(Float64, topics.TORQUE_COMMAND,
                                     lambda m: rec["torque"].append(m.data), command_qos),
            node.create_subscription(state_msg.LinkState, topics.ESTIMATED_STATE,
                                     lambda m: rec["estimate_stamps"].append(header_stamp(m)),
                                     estimate_qos),
            node.create_subscription(Float64, topics.ESTIMATED_STRAIN,
                                     lambda m: rec["estimated_strain"].append(m.data),
                                     estimate_qos)]

        controller_diag = DiagnosticsTap(node, node_name)
        procs = [
            # The estimated strain's zero where the plant took its bias, as flexlink-bringup
            # and the offline run give it (the rest at initial_angle, not at the first measured
            # angle, which is an encoder count below it unless initial_angle is one).
            NodeProcess(["estimator_node", "--ros-args", "-p", "strain_zero:=angle",
                         "-p", f"strain_zero_angle:={initial_angle!r}"]),
            # Status every 0.1 s: the wait below for a status that counts the whole run is
            # then at most a tenth of a second after the run (lock-step: the status timing
            # changes no number of the run).
            NodeProcess([node_name, "--ros-args", *node_params,
                         "-p", "diagnostic_updater.period:=0.1"], env=node_env),
            NodeProcess(["scenario_node", "--ros-args", "-p", "use_sim_time:=true",
                         "-p", f"scenario:={scenario_file}"]),
        ]
        try:
            # Start the plant only once this probe has matched the estimator's and the
            # controller's publishers: the sim waits for its own subscribers, not for ours, and
            # Fast DDS sometimes discovers a participant only after > 1 s, by when more than the
            # publishers' 1000-message history would have gone by.
            matched = probe.spin_until(
                lambda: all(sub.get_publisher_count() >= 1 for sub in upstream), run_timeout_s)
            assert matched, "the probe never matched the estimator/controller publishers\n" + \
                "\n".join(p.output for p in procs)
            procs.append(NodeProcess(["sim_node", "--ros-args", "-p", "lockstep:=true",
                                      "-p", f"initial_angle:={initial_angle!r}",
                                      "-p", f"max_duration:={duration_s}",
                                      "-p", "start_min_subscribers:=2"]))
            sim = procs[-1]
            finished = probe.spin_until(lambda: sim.proc.poll() is not None, run_timeout_s)
            assert finished, "lock-step run did not finish\n" + "\n".join(p.output for p in procs)
            assert sim.proc.returncode == 0, sim.output
            # Wait for the controller's diagnostics (every 0.1 s, on its wall clock) to count every
            # command this probe received, so the counts read below belong to the whole run. A
            # condition, not a time: on a loaded machine the next status can be seconds away.
            # In lock-step every published sample is answered by one estimate and one command
            # (the sample at max_duration is never published), so the probe has taken the
            # whole run once it holds as many of each as the controller counted steps, and a
            # strain for every joint_states it holds (published together, but on two topics: a
            # re-published sample made 3001 joint_states, and the last strain was still on its
            # way when 3000 of each were enough). The status must count the whole run (one step
            # per sample below max_duration): one from mid-run matched a probe that was as far
            # behind (2808 of 3000 samples taken).
            n_samples = int(round(duration_s / LOCKSTEP_MIN_PERIOD_S))

            def complete() -> bool:
                steps = controller_diag.count(keys.ControllerNode.STEPS)
                return (steps >= n_samples and steps == len(rec["torque"])
                        and len(rec["joint_states"]) >= steps
                        and len(rec["strain"]) == len(rec["joint_states"])
                        and len(set(rec["estimate_stamps"])) >= steps
                        and len(rec["estimated_strain"]) >= len(rec["estimate_stamps"]))
            assert probe.spin_until(complete, run_timeout_s), (
                f"the probe did not get the whole run: controller {controller_diag}, probe "
                f"{ {k: len(v) for k, v in rec.items() if isinstance(v, list)} }")
            rec["controller_diag"] = controller_diag.values
            # Still running (the sim has ended): whether each loaded numba's compiler.
            rec["loaded_numba"] = {p.command[0].rsplit("/", 1)[-1]: loaded_numba(p.proc.pid)
                                   for p in procs if p is not sim}
        finally:
            for proc in procs:
                if proc.proc.poll() is None:
                    proc.stop()
        rec["outputs"] = {p.command[0].rsplit("/", 1)[-1]: p.output for p in procs}
        return rec
