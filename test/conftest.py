"""Session-wide test set-up.

Every test session gets its own ROS 2 domain and localhost-only discovery, so parallel sessions
(and other users of this machine) never see each other's nodes. The variables are set at import
time, before any test starts a node process, and child processes inherit them. Under
pytest-xdist (``make test`` runs three workers) each worker draws its domain from a slice of 1-100
of its own (``support.ros_process.worker_domains``), so the workers never see each other's nodes
either, and ``spare_domain_id()`` hands out only domains of that slice.

Scheduling under xdist (``--dist loadgroup``): the tests of one file run in one worker (their
module fixtures are set up once), and the tests marked ``realtime`` (a loop at SCHED_FIFO, the
real-time set-up of docs/testing.md rule 5) all run in one worker, one after the other: a
SCHED_FIFO loop takes the CPU it needs from normal processes, which is what it is for, but two
such loops at once would take it from each other.

No child outlives its test: after each test's teardown, a process this pytest process started
(directly or further down, orphans included) that is still alive fails that test and is killed.

No test is re-run automatically: a test that fails on a loaded machine has a timing assumption
to fix (docs/testing.md says how to write one that does not).
"""
import json
import os
import resource
import time

import psutil
import pytest

from support.ros_process import session_domain_id

if os.environ.get("PYTEST_XDIST_WORKER"):
    # The controller's (or the caller's) domain is every worker's: each worker takes its own.
    os.environ["ROS_DOMAIN_ID"] = str(session_domain_id())
else:
    os.environ.setdefault("ROS_DOMAIN_ID", str(session_domain_id()))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ.setdefault("MPLBACKEND", "Agg")
# The nodes' BLAS in one thread, as flexlink-bringup starts them (launch.SINGLE_THREADED_BLAS),
# for the nodes a test starts itself too: every process start pays for the threads otherwise.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _compile_project_bytecode() -> None:
    """Every node process a test starts imports ~75 of the project's modules from this checkout
    (an editable install: pip compiled the venv's packages, not these). Where
    PYTHONDONTWRITEBYTECODE is set (some shells and CI images set it) no process ever caches
    their bytecode, and each compiled them from source again: ~0.08 s of CPU of a node's ~1 s of
    imports (``import flexlink_ros.mpc_node, flexlink_ros.sim_node``: median of 7 runs 1.10 s
    without, 1.02 s with the cache).
    compileall writes the cache whatever that variable says, skips files whose cache is up to
    date, and writes each file atomically (two xdist workers may run this at once). A checkout
    it cannot write to is left as it is, silently (quiet=2): the processes then compile from
    source, as before."""
    import compileall
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    for package in sorted(root.glob("flexlink*/__init__.py")):
        compileall.compile_dir(package.parent, quiet=2)


_compile_project_bytecode()

#: Every process started from this one inherits this variable naming it: how an orphan (re-parented
#: to init once its parent died) is still found to be ours.
OWNER_ENV = "FLEXLINK_TEST_OWNER"
os.environ[OWNER_ENV] = str(os.getpid())
_SESSION_START = time.time()
#: A child a test stopped may still be exiting when its teardown returns (a grandchild told to stop
#: by PR_SET_PDEATHSIG shuts rclpy down, 1-2 s of CPU on a loaded machine): the check waits this
#: long for it to exit, returning as soon as it has; a leaked child never exits on its own.
LEAK_GRACE_S = 10.0
#: Helpers the interpreter keeps for its own lifetime once a test used multiprocessing.
_INTERPRETER_HELPERS = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")


def _descendants() -> set:
    """Live processes this one started: its children, recursively, and any process carrying
    this process's OWNER_ENV (an orphan whose parent died)."""
    me = psutil.Process()
    found = set(me.children(recursive=True))
    for proc in psutil.process_iter(["create_time"]):
        if proc.pid == me.pid or proc in found or (proc.info["create_time"] or 0) < _SESSION_START - 1:
            continue
        try:
            if proc.environ().get(OWNER_ENV) == os.environ[OWNER_ENV]:
                found.add(proc)
        except (psutil.Error, OSError):
            pass
    alive = set()
    for proc in found:
        try:
            if proc.status() == psutil.STATUS_ZOMBIE:
                continue
            if any(helper in " ".join(proc.cmdline()) for helper in _INTERPRETER_HELPERS):
                continue
        except psutil.Error:
            continue
        alive.add(proc)
    return alive


#: Processes started while a module-, class- or session-scoped fixture was set up: they may live
#: until that fixture is finalized.
_FIXTURE_CHILDREN: dict = {}
#: The module-, class- and package-scoped fixtures set up and not yet finalized. While one is, a
#: process that outlives a test may be that fixture's (one started later by a thread of it), so
#: the check waits for the end of the module.
_WIDER_FIXTURES: set = set()
#: What was alive before the first test of a module, and before the current test's set-up.
_BEFORE_MODULE: dict = {}
_BEFORE_TEST: set = set()


@pytest.hookimpl(wrapper=True)
def pytest_fixture_setup(fixturedef, request):
    if fixturedef.scope == "function":
        return (yield)
    before = _descendants()
    try:
        return (yield)
    finally:
        if fixturedef.scope != "session":
            _WIDER_FIXTURES.add(fixturedef)
        for proc in _descendants() - before:
            _FIXTURE_CHILDREN[proc] = fixturedef


def pytest_fixture_post_finalizer(fixturedef, request):
    _WIDER_FIXTURES.discard(fixturedef)
    for proc in [p for p, owner in _FIXTURE_CHILDREN.items() if owner is fixturedef]:
        del _FIXTURE_CHILDREN[proc]


def _describe(proc) -> str:
    try:
        return f"pid {proc.pid}: {' '.join(proc.cmdline())[:200]}"
    except psutil.Error:
        return f"pid {proc.pid}"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    global _BEFORE_TEST
    _BEFORE_TEST = _descendants()
    _BEFORE_MODULE.setdefault(item.path, _BEFORE_TEST)
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item, nextitem):
    """A process started since the test's set-up (or, while a wider fixture of the module is
    active, since the module's first test) and alive after the teardown fails the test."""
    failed = True
    try:
        result = yield
        failed = False
        return result
    finally:
        if nextitem is None or nextitem.path != item.path:
            allowed, since = _BEFORE_MODULE.pop(item.path, set()), "the module's first test"
        elif _WIDER_FIXTURES:
            allowed = None                   # judged at the end of the module
        else:
            allowed, since = _BEFORE_TEST, "its set-up"
        leaked = [] if allowed is None else \
            [p for p in _descendants() if p not in allowed and p not in _FIXTURE_CHILDREN]
        if leaked:
            _, alive = psutil.wait_procs(leaked, timeout=LEAK_GRACE_S)
            described = "; ".join(_describe(p) for p in alive)
            for proc in alive:
                try:
                    proc.kill()
                except psutil.Error:
                    pass
            if alive and not failed:
                pytest.fail(f"{len(alive)} child process(es) started since {since} outlived the "
                            f"teardown by {LEAK_GRACE_S:.0f} s (now killed): {described}",
                            pytrace=False)


#: Each xdist group's wall seconds in a profiled run of the suite (written by
#: ``test/support/schedule_report.py LOG --write-group-seconds``); a group it lacks counts 0.
GROUP_SECONDS_FILE = os.path.join(os.path.dirname(__file__), "support", "group_seconds.json")


def pytest_collection_modifyitems(config, items):
    """One xdist group per test file, and one for every test marked ``realtime`` (module
    docstring); the groups take effect with ``--dist loadgroup`` (the Makefile's).

    Under loadgroup the groups are also put in the order of their wall time, the longest first
    (GROUP_SECONDS_FILE), each group's tests in their own order: xdist sends the groups in
    collection order (pytest.ini turns its reorder by number of tests off), and a long group
    sent last is the tail the other workers wait for."""
    groups = {}
    for item in items:
        if item.get_closest_marker("realtime"):
            group = "realtime"
        else:
            group = str(item.path.relative_to(config.rootpath))
        item.add_marker(pytest.mark.xdist_group(group))
        groups[item.nodeid] = group
    if config.getoption("dist", "no") == "loadgroup" and os.path.exists(GROUP_SECONDS_FILE):
        with open(GROUP_SECONDS_FILE) as f:
            seconds = json.load(f)
        first = {}
        for i, item in enumerate(items):
            first.setdefault(groups[item.nodeid], i)
        items.sort(key=lambda item: (-seconds.get(groups[item.nodeid], 0.0),
                                     first[groups[item.nodeid]]))


# ------------------------------------------------------------- CPU seconds per test (optional)
#: With FLEXLINK_TEST_CPU_LOG=<file>, every test appends one JSON line: its node id, its xdist
#: group, its wall time and the CPU seconds (user + system) of this process and of every child it
#: reaped (children's children included once they were reaped), set-up and teardown included.
#: `test/support/cpu_report.py <file>` sums them per file, `test/support/schedule_report.py
#: <file>` per xdist group, with the critical path.
_CPU_LOG = os.environ.get("FLEXLINK_TEST_CPU_LOG")


def _cpu_seconds() -> float:
    own, reaped = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + reaped.ru_utime + reaped.ru_stime


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if not _CPU_LOG:
        return (yield)
    cpu, wall = _cpu_seconds(), time.monotonic()
    try:
        return (yield)
    finally:
        line = json.dumps({"test": item.nodeid,
                           "group": item.get_closest_marker("xdist_group").args[0],
                           "wall_s": round(time.monotonic() - wall, 3),
                           "cpu_s": round(_cpu_seconds() - cpu, 3)})
        with open(_CPU_LOG, "a") as log:
            log.write(line + "\n")


def pytest_runtest_logreport(report):
    """With FLEXLINK_TEST_CPU_LOG, a failure is logged as it happens (the summary under xdist
    comes only at the end of the session)."""
    if _CPU_LOG and report.failed and getattr(report, "node", None) is None:   # not the controller's copy
        with open(_CPU_LOG, "a") as log:
            log.write(json.dumps({"test": report.nodeid, "when": report.when,
                                  "failure": report.longreprtext[-6000:]}) + "\n")
