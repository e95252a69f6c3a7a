"""flexlink-bringup: process supervision (with simple child commands) and the real system
(real node processes over the middleware, lock-step, short scenario)."""
import json
import math
import os
import re
import signal
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from flexlink_bringup.supervisor import ChildFailed, ChildSpec, Supervisor
from flexlink_common.ready_file import read_ready_file
from support.ros_process import START_TIMEOUT_S, NodeProcess

# A child that runs until SIGINT/SIGTERM, then says so and exits 0 (like our nodes). Once its
# handlers are in place it is ready: it writes its ready file (argv[2]).
POLITE = textwrap.dedent("""
    import signal, sys, time
    from flexlink_common.ready_file import write_ready_file
    name = sys.argv[1]
    def stop(signum, frame):
        print("stopped", name, flush=True); sys.exit(0)
    signal.signal(signal.SIGINT, stop); signal.signal(signal.SIGTERM, stop)
    print("up", name, flush=True)
    write_ready_file(sys.argv[2])
    while True: time.sleep(0.05)
""")
STUBBORN = "import signal, sys, time\nfrom flexlink_common.ready_file import write_ready_file\n" \
           "signal.signal(signal.SIGINT, signal.SIG_IGN)\n" \
           "signal.signal(signal.SIGTERM, signal.SIG_IGN)\nwrite_ready_file(sys.argv[1])\n" \
           "while True: time.sleep(0.05)\n"


def _ready_file(path):
    """The readiness condition of a child that writes ``path`` (flexlink_ros.readiness)."""
    return lambda pid: read_ready_file(path, pid)


def _polite(name, folder):
    path = folder / f"{name}.ready"
    return ChildSpec(name, [sys.executable, "-c", POLITE, name, str(path)],
                     ready=_ready_file(path), wait_ready=True)


class _Out:
    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_finisher_ends_the_run_and_others_stop_in_order(tmp_path):
    out = _Out()
    children = [_polite("a", tmp_path), _polite("b", tmp_path),
                ChildSpec("scenario", [sys.executable, "-c", "import time; time.sleep(0.5)"],
                          finishes_run=True)]
    result = Supervisor(children, stop_order=["b", "a", "scenario"], out=out).run()
    assert result.reason == "finished" and result.ok and result.exit_status == 0
    assert result.exit_codes == {"a": 0, "b": 0, "scenario": 0}
    # every output line carries its child's name; "b" was stopped before "a"
    assert "[a] up a" in out.text and "[b] stopped b" in out.text
    # "b" started only once "a" was ready, and the supervisor said so
    assert out.text.index("[bringup] a ready (pid") < out.text.index("[bringup] started b")
    assert out.text.index("[b] stopped b") < out.text.index("[a] stopped a")


AFTER_FILE = "import os, sys, time\nwhile not os.path.exists(sys.argv[1]): time.sleep(0.05)"


# A child still starting (its readiness condition never holds) that loses SIGINT, as a node
# does that gets it while still importing (Python swallows a KeyboardInterrupt raised in
# importlib's weakref callback); it keeps using CPU, so the supervisor never finds it idle.
# It writes argv[1] once its handlers are in place.
STILL_STARTING = textwrap.dedent("""
    import signal, sys, time
    def lose(signum, frame):
        print("lost", signal.Signals(signum).name, flush=True)
    def stop(signum, frame):
        print("stopped by", signal.Signals(signum).name, flush=True); sys.exit(0)
    signal.signal(signal.SIGINT, lose); signal.signal(signal.SIGTERM, stop)
    open(sys.argv[1], "w").close()
    while True:
        t = time.perf_counter()
        while time.perf_counter() - t < 0.003:
            pass
        time.sleep(0.007)
""")
# Ready once its handlers are in place; says which signal stopped it.
SAYS_ITS_SIGNAL = textwrap.dedent("""
    import signal, sys, time
    from flexlink_common.ready_file import write_ready_file
    def stop(signum, frame):
        print("stopped by", signal.Signals(signum).name, flush=True); sys.exit(0)
    signal.signal(signal.SIGINT, stop); signal.signal(signal.SIGTERM, stop)
    write_ready_file(sys.argv[1])
    while True: time.sleep(0.05)
""")


class _ShortCeilingSupervisor(Supervisor):
    STOP_CEILING_S = 15.0   # with SIGINT first, the still-starting child is waited on this long


def test_a_child_not_yet_ready_is_stopped_with_sigterm_and_a_ready_one_with_sigint(tmp_path):
    handlers = tmp_path / "starting.handlers"
    ready = tmp_path / "up.ready"
    children = [ChildSpec("up", [sys.executable, "-c", SAYS_ITS_SIGNAL, str(ready)],
                          ready=_ready_file(ready), wait_ready=True),
                ChildSpec("starting", [sys.executable, "-c", STILL_STARTING, str(handlers)],
                          ready=lambda pid: None),
                # Ends the run once the still-starting child's handlers are in place, so the
                # test does not depend on how fast it gets there.
                ChildSpec("scenario", [sys.executable, "-c", AFTER_FILE, str(handlers)],
                          finishes_run=True)]
    out = _Out()
    result = _ShortCeilingSupervisor(children, out=out).run()
    assert "[starting] stopped by SIGTERM" in out.text and "[starting] lost" not in out.text, out.text
    assert "[up] stopped by SIGINT" in out.text, out.text
    assert result.exit_codes == {"up": 0, "starting": 0, "scenario": 0}, out.text
    assert result.killed == [] and result.ok and "did not stop" not in out.text, out.text


def test_a_child_starts_only_once_an_earlier_child_is_ready_whatever_it_prints(tmp_path):
    """start_after: the plant must not start before the recorder is ready. 'slow' prints
    "ready" at once but writes its ready file (with the time it wrote it) only 0.8 s later;
    'late' records when it began: it must begin after the file, not after the text."""
    out = _Out()
    ready_path = tmp_path / "slow.ready"
    slow = ("import sys, time; from flexlink_common.ready_file import write_ready_file; "
            "print('ready', flush=True); time.sleep(0.8); "
            "write_ready_file(sys.argv[1], at=time.monotonic()); time.sleep(60)")
    late = "import time; print('began', time.monotonic(), flush=True)"
    children = [ChildSpec("slow", [sys.executable, "-c", slow, str(ready_path)],
                          ready=_ready_file(ready_path)),
                ChildSpec("late", [sys.executable, "-c", late], finishes_run=True,
                          start_after=("slow",))]
    result = Supervisor(children, out=out, sigint_timeout=2.0).run()
    assert result.reason == "finished", out.text
    began = float(re.search(r"\[late\] began (\S+)", out.text).group(1))
    # Both times are CLOCK_MONOTONIC of this machine, shared by all processes.
    assert began > read_ready_file(ready_path)["at"], out.text
    assert "[bringup] slow ready (pid" in out.text and "at=" in out.text


def test_a_waited_for_child_without_a_readiness_condition_is_refused():
    with pytest.raises(ValueError, match=r"\['a'\] are waited for but have no readiness"):
        Supervisor([ChildSpec("a", ["true"], wait_ready=True)])
    with pytest.raises(ValueError, match=r"\['a'\] are waited for"):
        Supervisor([ChildSpec("a", ["true"]), ChildSpec("b", ["true"], start_after=("a",))])


def test_a_dying_child_stops_the_others_and_fails_the_run(tmp_path):
    out = _Out()
    # The crash comes once the scenario child runs its sleep: a SIGINT during a python's
    # start-up ends it with a traceback of the import it broke (exit 1, seen at load ~17),
    # in its sleep with an uncaught KeyboardInterrupt (killed by SIGINT).
    sleeping = tmp_path / "sleeping"
    children = [_polite("a", tmp_path),
                ChildSpec("crash", [sys.executable, "-c", "import os, sys, time\n"
                                    "while not os.path.exists(sys.argv[1]): time.sleep(0.01)\n"
                                    "exit(3)", str(sleeping)]),
                ChildSpec("scenario", [sys.executable, "-c", "import pathlib, sys, time; "
                                       "pathlib.Path(sys.argv[1]).touch(); time.sleep(60)",
                                       str(sleeping)], finishes_run=True)]
    result = Supervisor(children, out=out, sigint_timeout=2.0).run()
    assert result.reason == "child-exited" and not result.ok and result.exit_status == 1
    assert result.exit_codes["crash"] == 3 and "crash" in result.failed
    assert result.exit_codes["a"] == 0 and "[a] stopped a" in out.text
    assert result.exit_codes["scenario"] == -signal.SIGINT   # plain python: killed by SIGINT


def test_a_run_wide_condition_that_fails_mid_run_stops_it_with_its_reason(tmp_path):
    """The bring-up's stray-node check (LifecycleManager.check_strays) is such a condition:
    asked every poll to the end of the run, not only while a child is waited for."""
    out, asked = _Out(), []
    started = tmp_path / "started"

    def watch():
        asked.append(started.exists())
        if started.exists():
            raise ChildFailed("a", "run alone", reason="another a runs")
    children = [ChildSpec("a", [sys.executable, "-c", f"open({str(started)!r}, 'w').close(); "
                                "import time; time.sleep(60)"]),
                ChildSpec("scenario", [sys.executable, "-c", "import time; time.sleep(60)"],
                          finishes_run=True)]
    result = Supervisor(children, out=out, sigint_timeout=2.0, watch=watch).run()
    assert result.reason == "child-failed" and not result.ok and result.exit_status == 1
    assert result.message == "a failed to run alone: another a runs", out.text
    assert "[bringup] a failed to run alone: another a runs, stopping the others" in out.text
    assert asked[-1] is True
    assert all(code is not None for code in result.exit_codes.values())


def test_stubborn_child_gets_sigterm_then_sigkill(tmp_path):
    out = _Out()
    ready = tmp_path / "stubborn.ready"
    children = [ChildSpec("stubborn", [sys.executable, "-c", STUBBORN, str(ready)],
                          ready=_ready_file(ready), wait_ready=True),
                ChildSpec("scenario", [sys.executable, "-c", "pass"], finishes_run=True)]
    result = Supervisor(children, out=out, sigint_timeout=0.5, sigterm_timeout=0.5).run()
    assert result.exit_codes["stubborn"] == -signal.SIGKILL
    assert result.killed == ["stubborn"] and not result.ok
    assert "sending SIGTERM" in out.text and "sending SIGKILL" in out.text


# Dies (exit 3) 0.3 s after its first start, runs politely when started again (a marker file
# tells the two apart).
DIES_ONCE = textwrap.dedent("""
    import os, signal, sys, time
    marker = sys.argv[1]
    if not os.path.exists(marker):
        open(marker, "w").close(); print("up, will die", flush=True); time.sleep(0.3); sys.exit(3)
    def stop(signum, frame):
        print("stopped again", flush=True); sys.exit(0)
    signal.signal(signal.SIGINT, stop); signal.signal(signal.SIGTERM, stop)
    print("up again", flush=True)
    open(marker + ".again", "w").close()
    while True: time.sleep(0.05)
""")
# Finishes the run once the restarted child is up (its ".again" marker): whatever the load,
# the restart happens within the run.
AFTER_RESTART = ("import os, sys, time\n"
                 "while not os.path.exists(sys.argv[1] + '.again'): time.sleep(0.05)")


def test_restart_policy_starts_a_dead_restartable_child_again(tmp_path):
    out = _Out()
    children = [_polite("plant", tmp_path),
                ChildSpec("controller", [sys.executable, "-c", DIES_ONCE, str(tmp_path / "m")],
                          restartable=True),
                ChildSpec("scenario", [sys.executable, "-c", AFTER_RESTART, str(tmp_path / "m")],
                          finishes_run=True)]
    result = Supervisor(children, out=out, sigint_timeout=2.0, restart_policy="restart").run()
    assert result.reason == "finished" and result.ok and result.exit_status == 0, out.text
    assert result.restarts == {"controller": [3]}
    assert "[controller] up again" in out.text and "[controller] stopped again" in out.text
    assert "controller exited with code 3; restarted it" in out.text
    assert result.exit_codes == {"plant": 0, "controller": 0, "scenario": 0}


def test_restart_budget_then_stop_and_never_a_plant_or_a_configuration_error(tmp_path):
    # Dies at once, every time: restarted max_restarts times, the next death stops the run.
    out = _Out()
    crash = [sys.executable, "-c", "import time; time.sleep(0.1); exit(1)"]
    children = [_polite("plant", tmp_path), ChildSpec("controller", crash, restartable=True),
                ChildSpec("scenario", [sys.executable, "-c", "import time; time.sleep(60)"],
                          finishes_run=True)]
    result = Supervisor(children, out=out, sigint_timeout=2.0, restart_policy="restart",
                        max_restarts=2).run()
    assert result.reason == "child-exited" and not result.ok and result.exit_status == 1
    assert result.restarts == {"controller": [1, 1]} and "controller" in result.failed
    assert "restarted 2 time(s) already (--max-restarts 2): not restarted again" in out.text
    # A child that is not restartable (the plant) stops the run under either policy ...
    out = _Out()
    children = [ChildSpec("plant", crash),
                ChildSpec("scenario", [sys.executable, "-c", "import time; time.sleep(60)"],
                          finishes_run=True)]
    result = Supervisor(children, out=out, sigint_timeout=2.0, restart_policy="restart").run()
    assert result.reason == "child-exited" and result.restarts == {} and "plant" in result.failed
    # ... and so does a configuration error (exit 2): a restart would fail the same way.
    out = _Out()
    children = [ChildSpec("controller", [sys.executable, "-c", "import time; time.sleep(0.2); "
                                         "exit(2)"], restartable=True),
                ChildSpec("scenario", [sys.executable, "-c", "import time; time.sleep(60)"],
                          finishes_run=True)]
    result = Supervisor(children, out=out, sigint_timeout=2.0, restart_policy="restart").run()
    assert result.reason == "child-exited" and result.restarts == {}
    assert "(configuration error): not restarted" in out.text


@pytest.mark.parametrize("kwargs,message", [
    ({"restart_policy": "always"}, "restart_policy must be one of"),
    ({"max_restarts": 0}, "max_restarts must be an integer >= 1"),
    ({"max_restarts": 2.5}, "max_restarts must be an integer >= 1"),
    ({"max_restarts": True}, "max_restarts must be an integer >= 1"),
])
def test_supervisor_refuses_bad_restart_settings(kwargs, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        Supervisor([_polite("a", tmp_path)], **kwargs)


@pytest.mark.parametrize("argv,message", [
    (["--restart-policy", "always"], "invalid choice: 'always'"),
    (["--restart-policy", "restart", "--max-restarts", "two"], "invalid int value: 'two'"),
    (["--restart-policy", "restart", "--max-restarts", "0"], "--max-restarts 0: must be an "
                                                             "integer in 1..100"),
    (["--restart-policy", "restart", "--max-restarts", "101"], "must be an integer in 1..100"),
    (["--max-restarts", "2"], "--max-restarts needs --restart-policy restart"),
    (["--restart-policy", "restart", "--composed"], "with --composed every node runs in one "
                                                    "process"),
    (["--rt-priority", "100"], "real-time priority must be an integer 0-99 (0: off), got 100"),
    (["--rt-priority", "high"], "invalid int value: 'high'"),
    (["--cpu-dma-latency", "-1"], "CPU DMA latency must be an integer 0-2000000000 us, got -1"),
])
def test_bringup_refuses_bad_restart_options_with_exit_2(argv, message, capsys):
    from flexlink_bringup.bringup import main
    try:
        code = main([*argv, "--dry-run"])
    except SystemExit as exc:                    # argparse: choices and types
        code = exc.code
    assert code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("namespace", ["rig-1", "1rig", "rig//a", "rig a"])
def test_bringup_refuses_an_invalid_namespace_before_anything_starts(namespace, capsys):
    from flexlink_bringup.bringup import main
    assert main(["--namespace", namespace, "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert f"--namespace {namespace!r} is not a valid ROS namespace" in err


def test_bringup_accepts_valid_namespaces(capsys):
    from flexlink_bringup.bringup import main
    assert main(["--namespace", "lab/rig_1", "--dry-run"]) == 0
    assert "__ns:=/lab/rig_1" in capsys.readouterr().out


@pytest.mark.parametrize("section", ["sim_node", "/**", "/rig_b/sim_node"])
def test_bringup_refuses_params_that_its_own_wiring_would_override(tmp_path, section, capsys):
    """test1 starts at +15 deg: a file asking sim_node for 0 deg would silently be overridden."""
    from flexlink_bringup.bringup import main
    params = tmp_path / "p.yaml"
    params.write_text(f"'{section}':\n  ros__parameters:\n    initial_angle: 0.0\n    seed: 3\n")
    assert main(["--scenario", "test1", "--namespace", "rig_b", "--params", str(params),
                 "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert f"[{section}] sets sim_node initial_angle = 0.0, but the bring-up sets it to " \
           f"{math.radians(15.0)!r}" in err
    # The same value, or a key the bring-up does not set, is no conflict.
    params.write_text(f"'{section}':\n  ros__parameters:\n    initial_angle: "
                      f"{math.radians(15.0)!r}\n    seed: 3\n")
    assert main(["--scenario", "test1", "--namespace", "rig_b", "--params", str(params),
                 "--dry-run"]) == 0


def test_bringup_refuses_a_key_in_a_shared_section_that_no_node_declares(tmp_path, capsys):
    """Issue 30: a typo in a /** section was ignored by every node (each node checks only its
    own section: a shared key may be another node's). The bring-up knows all its nodes."""
    from flexlink_bringup.bringup import main
    params = tmp_path / "p.yaml"
    params.write_text("'/**':\n  ros__parameters:\n    watchdog_timout: 0.02\n"
                      "    r_weight: 20.0\n    seed: 3\n")
    assert main(["--scenario", "test1", "--params", str(params), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "[/**] sets 'watchdog_timout', which none of the nodes" in err, err
    assert "r_weight" not in err and "'seed'" not in err, err     # the MPC's, the sim's
    params.write_text("'/**':\n  ros__parameters:\n    r_weight: 20.0\n    seed: 3\n")
    assert main(["--scenario", "test1", "--params", str(params), "--dry-run"]) == 0


def test_bringup_marks_only_estimator_and_controllers_restartable(capsys):
    from flexlink_bringup import bringup, node_roles
    assert bringup.main(["--restart-policy", "restart", "--dry-run"]) == 0
    assert "restart policy restart (at most 3 per node)" in capsys.readouterr().out
    assert set(node_roles.RESTARTABLE) == {"estimator_node", "mpc_node", "lq_node", "controller_node"}


def test_bringup_gives_the_real_time_set_up_to_the_loop_nodes_and_a_lower_priority_to_the_recorder(
        capsys, monkeypatch):
    """The plant, estimator and controller get the environment that node_main applies
    (test_realtime.py checks that a node does); the recorder gets SCHED_FIFO priority 10 below
    theirs and nothing else (a loaded machine must not starve it past the writers' history, and
    it must never preempt a loop thread); the scenario player stays a normal process. Every
    child runs its BLAS in one thread (OPENBLAS_NUM_THREADS=1), unless the caller set it."""
    from flexlink_bringup import bringup, node_roles
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    assert bringup.main(["--rt-priority", "40", "--cpu-dma-latency", "0", "--record", "/tmp/x",
                         "--dry-run"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines()
             if any(w.endswith("_node") for w in line.split())]
    by_node = {next(w for w in line.split() if w.endswith("_node")).rsplit("/", 1)[-1]: line
               for line in lines}
    assert set(by_node) == {"scenario_node", "estimator_node", "mpc_node", "sim_node",
                            "recorder_node"}
    for name, line in by_node.items():
        assert line.startswith("OPENBLAS_NUM_THREADS=1 "), line
        env = [w for w in line.split() if w.startswith("FLEXLINK_")]
        if name in node_roles.LOOP_NODES:
            assert env == ["FLEXLINK_RT_PRIORITY=40", "FLEXLINK_CPU_DMA_LATENCY_US=0"], line
        elif name == "recorder_node":
            assert env == ["FLEXLINK_RT_PRIORITY=30"], line
        else:
            assert env == [], line
    # Without --rt-priority nobody gets a priority, the recorder included.
    assert bringup.main(["--record", "/tmp/x", "--dry-run"]) == 0
    assert "FLEXLINK_" not in capsys.readouterr().out
    # The caller's own setting is the children's (inherited), not overridden.
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    assert bringup.main(["--record", "/tmp/x", "--dry-run"]) == 0
    assert "OPENBLAS_NUM_THREADS" not in capsys.readouterr().out


# ------------------------------------------------------------------------- the real system
SCENARIO = "steps:\n  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.1, q_ref_deg: 3.0}\nduration_s: %s\n"


def _bringup(tmp_path, duration="0.6", extra=(), env=None):
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SCENARIO % duration)
    return NodeProcess(["flexlink-bringup", "--controller", "lq", "--lockstep",
                        "--scenario", str(scenario), "--record", str(tmp_path / "runs"),
                        "--timeout", "240", *extra], env=env)


def _kill_estimator_at_first_sample(run, result):
    result["first_sample"] = run.wait_for_output("publishing the first sample", 120)
    if result["first_sample"]:
        pid = int(re.search(r"started estimator_node \(pid (\d+)\)", run.output).group(1))
        os.kill(pid, signal.SIGKILL)


@pytest.fixture(scope="module")
def concurrent_runs(tmp_path_factory):
    """Three lock-step bring-ups at once: the short run (namespace /rig_a), the composed run,
    and a 60 s run whose estimator is SIGKILLed once the plant publishes its first sample.
    Each runs in a ROS domain of its own, so they never see each other's nodes. They are
    lock-step, so the load each puts on the machine changes when things happen, never what
    happens (every sample waits for its command; docs/testing.md). Returns, per run, its exit
    status and output (the killed run also whether its first sample came), and, made
    meanwhile, the interrupted run (:func:`_interrupted_run`)."""
    from support.ros_process import spare_domain_id
    # rig1 and rig2: two namespaced rigs side by side in one domain (issue 30), each the same
    # run as "lockstep" (rig_a), which runs alone in its own.
    two_rigs = str(spare_domain_id())
    plans = {"lockstep": dict(extra=("--namespace", "/rig_a", "--visualize")),
             # no report: test_composed_run_in_one_process reads only the bag
             "composed": dict(duration="0.3", extra=("--composed", "--no-report")),
             "killed": dict(duration="60.0", extra=("--no-report",)),
             "rig1": dict(extra=("--namespace", "rig1", "--visualize", "--no-report"),
                          domain=two_rigs),
             "rig2": dict(extra=("--namespace", "rig2", "--visualize", "--no-report"),
                          domain=two_rigs)}
    runs, result = {}, {}
    try:
        for name, plan in plans.items():
            folder = tmp_path_factory.mktemp(name)
            domain = plan.pop("domain", None) or str(spare_domain_id())
            runs[name] = _bringup(folder, env={"ROS_DOMAIN_ID": domain}, **plan)
        killer = threading.Thread(target=_kill_estimator_at_first_sample,
                                  args=(runs["killed"], result), daemon=True)
        killer.start()
        # Meanwhile the interrupted run, in this session's domain (its probes are in this
        # process); a failure there is reported by the tests that read it.
        try:
            result["interrupted"] = _interrupted_run(tmp_path_factory)
        except AssertionError as exc:
            result["interrupted"] = exc
        killer.join(240)
        for name, run in runs.items():
            result[name] = (run.wait(240), run.output)
    finally:
        for run in runs.values():
            if run.poll() is None:
                run.stop()
    return result


def _bag_dir(output):
    return re.search(r"\[bringup\] bag: (\S+)", output).group(1)


def _joint_state_stamps(bag):
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("joint_states")]
        return [(m.header.stamp.sec, m.header.stamp.nanosec)
                for m in (ts.deserialize_cdr(raw, c.msgtype)
                          for c, _t, raw in reader.messages(connections=conns))]


def _diagnostics_with_stamps(bag, topic="/diagnostics"):
    """(header stamp [s], status) of every status on the bag's ``topic``."""
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            out.extend((stamp, status) for status in msg.status)
    return out


def _counts(bag):
    with Reader(bag) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_short_lockstep_run_records_a_consistent_bag_and_report(concurrent_runs):
    from flexlink_control.metrics import METRIC_FIELDS
    ns = "/rig_a"
    code, output = concurrent_runs["lockstep"]
    assert code == 0, output[-4000:]
    bag = _bag_dir(output)
    counts = _counts(bag)
    # Lock-step: every sample is answered by exactly one estimate and one command, except the
    # last sample (published when the run stopped). At 1 ms, 0.6 s is about 600 samples.
    # A sample the sim re-publishes (no command within lockstep_timeout, e.g. a start-up race
    # on a loaded machine) repeats its stamp: it is answered by a repeated estimate, never by
    # a second command. So commands are counted against the distinct sample stamps.
    stamps = _joint_state_stamps(bag)
    n = len(set(stamps))
    assert len(stamps) == counts[ns + "/joint_states"]
    assert n >= 600, counts
    assert counts[ns + "/strain"] == len(stamps)
    assert counts[ns + "/estimated_state"] == counts[ns + "/estimated_strain"]
    assert n - 1 <= counts[ns + "/torque_command"] <= n, (counts, len(stamps) - n)
    assert counts[ns + "/torque_command"] <= counts[ns + "/estimated_state"] <= len(stamps)
    assert counts[ns + "/reference_trajectory"] == 1 and counts[ns + "/clock"] >= n
    report = os.path.join(os.path.dirname(bag), "report")
    metrics = json.loads(open(os.path.join(report, "metrics.json")).read())
    assert set(METRIC_FIELDS) <= set(metrics)
    assert metrics["steps"][0]["step_to_deg"] == pytest.approx(3.0)
    assert os.path.getsize(os.path.join(report, "response.png")) > 10_000
    assert "[bringup] report:" in output
    # Diagnostics: on the rig's namespace's diagnostics, named by node and namespace, each
    # with what it is about, and in lock-step every node stamps with sim time: no later than
    # the last sample (+ one 1 ms period: the simulator's current sample may not be out yet);
    # a wall-clock stamp would be ~1.8e9 s.
    last_sample = max(sec + 1e-9 * nsec for sec, nsec in stamps)
    statuses = _diagnostics_with_stamps(bag, ns + "/diagnostics")
    assert counts[ns + "/diagnostics"] >= 4 and "/diagnostics" not in counts, counts
    hardware = {}
    for stamp, status in statuses:
        assert status.name.startswith(ns + "/"), status.name
        assert 0.0 <= stamp <= last_sample + 1e-3, (status.name, stamp, last_sample)
        hardware[status.name] = status.hardware_id
    assert hardware[ns + "/sim_node"] == "simulated rig"
    assert hardware[ns + "/lq_node"].endswith(" controller"), hardware
    assert hardware[ns + "/estimator_node"].endswith(" observer"), hardware


#: The loop's topics, bit for bit the same in every lock-step run of one scenario.
LOOP_TOPICS = ("joint_states", "strain", "torque_command", "estimated_state", "estimated_strain")


def _raw_messages(bag) -> dict:
    """``{topic: [raw CDR bytes, ...]}`` of a bag, in recorded order."""
    out = {}
    with Reader(bag) as reader:
        for conn, _t, raw in reader.messages():
            out.setdefault(conn.topic, []).append(bytes(raw))
    return out


def _without_repeats(messages: list) -> list:
    """The messages without exact repeats of the one before: a lock-step sim whose command did
    not come within ``lockstep_timeout`` of wall time (a start-up race, a loaded machine)
    publishes the same sample again, unchanged, and the estimator answers it with its previous
    estimate, unchanged (sim_node's docstring); when that happens depends on the machine, what
    the loop computes does not."""
    return [m for i, m in enumerate(messages) if i == 0 or m != messages[i - 1]]


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_two_namespaced_rigs_in_one_domain_each_record_their_own_run(concurrent_runs):
    """Issue 30: flexlink-bringup --namespace rig1 and rig2 at once in one ROS domain, lock-step
    with --visualize. Each bag equals the same run alone (rig_a, alone in its domain) bit for
    bit on the loop's topics (lock-step: the other rig's load changes when things happen,
    never what), its /clock is its own (a shared clock would have mixed the two rigs' sim
    times, or deadlocked the second), and it holds only its own rig's frames (the URDF's link
    names, /tf, /tf_static, markers: prefix ``rigN/``) and statuses (``/rigN/diagnostics``,
    every status named ``/rigN/...``). Shares the fixture's concurrent runs: two bring-ups
    more beside the three, about 20 s more of the fixture at load 20."""
    from rosbags.typesys import Stores, get_typestore
    from flexlink_bringup.robot_description import urdf_joints
    ts = get_typestore(Stores.ROS2_JAZZY)
    code, output = concurrent_runs["lockstep"]
    assert code == 0, output[-3000:]
    alone = _raw_messages(_bag_dir(output))
    for rig in ("rig1", "rig2"):
        code, output = concurrent_runs[rig]
        assert code == 0, output[-3000:]
        ns, prefix = f"/{rig}", f"{rig}/"
        bag = _raw_messages(_bag_dir(output))
        for topic in LOOP_TOPICS:
            # The scenario ends at 0.6 s of sim time; the plant stops once the bring-up has
            # seen that, a wall-clock matter: the runs' last few samples are a tail of
            # different lengths. Everything both hold is compared, at least the scenario.
            ours, theirs = bag[f"{ns}/{topic}"], alone[f"/rig_a/{topic}"]
            assert min(len(ours), len(theirs)) >= 600, (rig, topic, len(ours), len(theirs))
            ours, theirs = _without_repeats(ours), _without_repeats(theirs)
            n = min(len(ours), len(theirs))
            assert ours[:n] == theirs[:n], (rig, topic)
        assert f"{ns}/clock" in bag and "/clock" not in bag, sorted(bag)
        assert "/diagnostics" not in bag, sorted(bag)
        for raw in bag[f"{ns}/diagnostics"]:
            for status in ts.deserialize_cdr(raw, "diagnostic_msgs/msg/DiagnosticArray").status:
                assert status.name.startswith(ns + "/"), (rig, status.name)
        frames = []
        for topic in ("/tf", "/tf_static"):
            assert bag.get(topic), (rig, topic, sorted(bag))
            for raw in bag[topic]:
                for t in ts.deserialize_cdr(raw, "tf2_msgs/msg/TFMessage").transforms:
                    frames += [t.header.frame_id, t.child_frame_id]
        assert {f"{prefix}base", f"{prefix}link", f"{prefix}gauge"} == set(frames), (rig, frames)
        (urdf,) = [ts.deserialize_cdr(raw, "std_msgs/msg/String").data
                   for raw in bag[f"{ns}/robot_description"]]
        links = {j.parent for j in urdf_joints(urdf).values()} | {
            j.child for j in urdf_joints(urdf).values()}
        assert links == {f"{prefix}base", f"{prefix}link", f"{prefix}gauge"}, links
        markers = [m for raw in bag[f"{ns}/link_markers"]
                   for m in ts.deserialize_cdr(raw, "visualization_msgs/msg/MarkerArray").markers]
        assert markers and {m.header.frame_id for m in markers} == {f"{prefix}base"}


READY_NODES = ("recorder_node", "scenario_node", "estimator_node", "lq_node", "sim_node")


def _interrupted_run(tmp_path_factory):
    """One lock-step run with a 60 s scenario, interrupted with SIGINT mid-run (after the
    scenario's step at t = 0.1 s, 3 deg = 0.05236 rad), shared by the readiness test and the
    SIGINT test: they read different things from the same run (the statuses received by two
    probes; the exit and the bag). A probe subscribed before any node ran ("early") spins from
    the start until the bring-up has exited, so a second readiness status from any node, sent
    at start, mid-run or while stopping, would be in ``early``; one subscribed once the run is
    up ("late") must still get each node's status (latched)."""
    from support.ros_process import RosProbe, loaded_numba
    tmp_path = tmp_path_factory.mktemp("interrupted")
    ns = "rig_ready"
    with RosProbe("readiness_early") as early:
        got = {n: early.readiness(n, ns) for n in READY_NODES}
        with _bringup(tmp_path, duration="60.0", extra=("--namespace", ns)) as run:
            assert early.spin_until(lambda: all(got.values()) or run.poll() is not None, 240), \
                run.output[-4000:]
            assert run.poll() is None, run.output[-4000:]
            pids = {n: re.search(rf"started {n} \(pid (\d+)\)", run.output).group(1)
                    for n in READY_NODES}
            with RosProbe("readiness_late") as late:
                got_late = {n: late.readiness(n, ns) for n in READY_NODES}
                assert late.spin_until(lambda: all(got_late.values()), START_TIMEOUT_S), got_late
            assert run.wait_for_output("publishing the first sample", 120), run.output[-4000:]
            # mid-run: after the scenario's step (the early probe spins meanwhile)
            assert early.spin_until(lambda: "reference +0.05236 rad" in run.output
                                    or run.poll() is not None, 120), run.output[-4000:]
            assert run.poll() is None, run.output[-4000:]
            # mid-run, every node alive: which loaded numba's compiler (seen from outside)
            numba_loaded = {n: loaded_numba(int(pid)) for n, pid in pids.items()}
            run.send_signal(signal.SIGINT)
            # Spin on while the run stops, so a second status from any node would arrive.
            assert early.spin_until(lambda: run.poll() is not None, 120), run.output[-4000:]
        code = run.wait(120)
    return {"namespace": ns, "got": got, "got_late": got_late, "pids": pids, "code": code,
            "output": run.output, "numba_loaded": numba_loaded}


@pytest.fixture(scope="module")
def interrupted_run(concurrent_runs):
    """The interrupted run (:func:`_interrupted_run`), made while the concurrent runs ran."""
    if isinstance(concurrent_runs["interrupted"], AssertionError):
        raise concurrent_runs["interrupted"]
    return concurrent_runs["interrupted"]


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_each_node_announces_ready_once_and_the_plant_starts_on_those_statuses(interrupted_run):
    """Every node of a run publishes its readiness exactly once, from the process the bring-up
    started; a subscriber that comes later still gets it (latched); and the plant is started
    only after the supervisor received the statuses it waits for (recorder, controller)."""
    got, got_late, pids = (interrupted_run[k] for k in ("got", "got_late", "pids"))
    out = interrupted_run["output"]
    assert interrupted_run["code"] == 130, out[-4000:]
    for n in READY_NODES:
        assert [v["pid"] for v in got[n]] == [pids[n]], (n, got[n], pids[n])
        assert got_late[n] == got[n]
    assert got["lq_node"][0]["controller"] == "LQIntegral"
    plant_started = out.index("[bringup] started sim_node")
    for n in ("recorder_node", "lq_node"):
        assert out.index(f"[bringup] {n} ready (pid {pids[n]})") < plant_started, out[-4000:]


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_no_node_of_a_run_loads_numba_its_kernels_run_ahead_of_time(interrupted_run):
    """Mid-run, after the set-point step (the simulator and the observer have run their
    kernels on every sample since the start), no node process has numba's compiler loaded, seen
    from outside it: the kernels ran ahead of time (flexlink_common.kernels; loading numba is
    most of a loop node's start-up)."""
    assert not any(interrupted_run["numba_loaded"].values()), interrupted_run["numba_loaded"]
    assert set(interrupted_run["numba_loaded"]) == set(READY_NODES)


def test_sigint_mid_run_stops_cleanly_with_readable_bag_marked_interrupted(interrupted_run):
    """SIGINT: every node stopped in order, exit 130, and the run is marked interrupted in its
    run folder (status.json), in the bag's metadata (custom_data) and in the report
    (metrics.json 'run', and printed)."""
    out, ns = interrupted_run["output"], interrupted_run["namespace"]
    assert interrupted_run["code"] == 130, out[-4000:]
    assert "stopped (interrupted)" in out
    codes = re.search(r"exit codes (\{.*\})", out).group(1)
    assert codes.count(": 0") == len(READY_NODES), codes      # each stopped cleanly
    # SIGINT came after the step, long before the scenario's end (60 s)
    assert out.index("reference +0.05236 rad") < out.index("stopped (interrupted)")
    bag = Path(_bag_dir(out))
    counts = _counts(bag)
    assert counts[f"/{ns}/joint_states"] >= 1 and counts[f"/{ns}/torque_command"] >= 1
    status = json.loads((bag.parent / "status.json").read_text())
    assert (status["state"], status["valid"], status["exit_status"]) == ("interrupted", False, 130)
    assert "SIGINT" in status["reason"]
    import yaml
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["custom_data"]["flexlink.state"] == "interrupted"
    metrics = json.loads((bag.parent / "report" / "metrics.json").read_text())
    assert metrics["run"]["state"] == "interrupted" and metrics["run"]["valid"] is False
    assert "[bringup] run INTERRUPTED (not a valid run): interrupted by SIGINT" in out


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_killing_one_node_stops_the_rest_and_fails(concurrent_runs):
    code, output = concurrent_runs["killed"]
    assert concurrent_runs["first_sample"], output[-4000:]
    assert code == 1, output[-4000:]
    assert "estimator_node exited with code -9" in output
    codes = re.search(r"exit codes (\{.*\})", output).group(1)
    for node in ("sim_node", "mpc_node", "lq_node", "recorder_node", "scenario_node"):
        if node in codes:
            assert f"'{node}': 0" in codes, codes     # the others stopped in order, cleanly
    # the bag of the failed run is still complete and readable
    assert _counts(_bag_dir(output))["/joint_states"] >= 1


def _log_stamp(line: str) -> float:
    """The stamp [s, system clock] of a forwarded rclpy log line (``[node] [INFO] [t] ...``),
    0 for a line without one."""
    found = re.search(r"\] \[(?:DEBUG|INFO|WARN|ERROR|FATAL)\] \[(\d+\.\d+)\]", line)
    return float(found.group(1)) if found else 0.0


def _efforts(bag):
    """(stamp, applied torque) of every joint_states sample in the bag."""
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("joint_states")]
        rows = [(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.effort[0])
                for m in (ts.deserialize_cdr(raw, c.msgtype)
                          for c, _t, raw in reader.messages(connections=conns))]
    return rows


#: Loop rate of the restart test [Hz]: the watchdog (50 ms) is still 10 periods.
RESTART_RATE_HZ = 200
#: The restart test's scenario length [s]: only a bound. The test ends the scenario itself
#: (scenario_node's run-time ``duration``) once the restarted controller's torque is on the
#: plant, so the run lasts as long as the restart takes, whatever the load.
RESTART_RUN_S = 200.0
#: How long the restart may take [s]: a process start-up, 2.0 s quiet, more than 9 s beside
#: another test worker at load 5-9 (2026-12-23); this only bounds a failing test.
RESTART_BOUND_S = 120.0


@pytest.mark.ros
@pytest.mark.timeout(300)
@pytest.mark.realtime
def test_restart_policy_restarts_a_killed_controller_and_the_bag_shows_the_gap(tmp_path):
    """Real time (the plant's watchdog acts only there), with the real-time set-up and at
    RESTART_RATE_HZ (docs/testing.md, rule 5: the test is about the restart and the watchdog,
    not 1 kHz timing). On two loaded cores a 1 kHz plant at normal priority cannot keep its
    period (the restarted controller's period check would rightly refuse it), and a 1 kHz
    SCHED_FIFO loop leaves the restarted controller too little CPU to start within the run.
    LQ controller. The controller is SIGKILLed as soon as
    its torque has reached the plant (a probe sees it on joint_states), early in the run;
    the bring-up starts it again, the run completes (exit 0), and the bag holds the whole run:
    torque applied, then exactly zero while no controller ran (the watchdog), then applied
    again. The run ends when the restart has happened, not at a time: once the plant has
    logged that its watchdog lets the restarted controller's commands through, the test ends
    the scenario through its run-time ``duration`` parameter (as an operator would), so the
    bring-up finishes the run as at a scenario's end. A fixed length would have to cover the
    slowest restart and cost it every time: the restarted node starts at normal priority, and a
    loaded machine stretches its start-up to tens of seconds."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from sensor_msgs.msg import JointState

    from flexlink_ros import qos
    from flexlink_common import topics
    from flexlink_ros.qos import publisher_profile
    from support.ros_process import RosProbe, throttled
    scenario = tmp_path / "restart.yaml"
    scenario.write_text(SCENARIO % RESTART_RUN_S)
    with NodeProcess(["flexlink-bringup", "--controller", "lq", "--scenario", str(scenario),
                      "--record", str(tmp_path / "runs"), "--no-report", "--timeout", "240",
                      "--restart-policy", "restart", "--max-restarts", "1",
                      "--rate", str(RESTART_RATE_HZ), "--rt-priority", "50"]) as run:
        assert run.wait_for_output("commands arriving", 120), run.output[-4000:]
        # Subscribed only now: the plant's start gate counts joint_states readers, and this
        # probe must not stand in for one of the system's. The kill comes once a sample with
        # the controller's torque was published (so the bag has one before the kill).
        with RosProbe("restart_probe") as probe:
            applied_before = []
            samples = probe.node.create_subscription(
                JointState, topics.JOINT_STATES,
                lambda m: applied_before.append(m.effort[0] != 0.0), publisher_profile(qos.SAMPLES))
            assert probe.spin_until(throttled(lambda: any(applied_before)
                                              or run.poll() is not None), 60), run.output[-4000:]
            assert run.poll() is None, run.output[-4000:]
            probe.node.destroy_subscription(samples)
            # made now, so that its services are discovered while the controller restarts
            client = AsyncParameterClient(probe.node, "scenario_node")
            pid = int(re.search(r"started lq_node \(pid (\d+)\)", run.output).group(1))
            kill_time = time.time()   # the real-time sim stamps samples with the system clock
            os.kill(pid, signal.SIGKILL)
            # The restart is over when the plant itself says its watchdog let commands through
            # again ("commands arriving", logged as the watchdog clears). Its log stamp must be
            # more than 0.5 s after the kill, which no process start-up beats (rclpy and the
            # model take ~1 s), so the line cannot be the killed controller's last command. Not
            # a probe on joint_states: a probe in this (normal-priority) process starved by the
            # machine falls more than the writer's 1000-sample history behind and loses the
            # watchdog's zeros it would wait for; the bag is checked for them below.
            resumed_line = run.wait_for_line(
                lambda line: "[sim_node]" in line and "commands arriving" in line
                and _log_stamp(line) > kill_time + 0.5, RESTART_BOUND_S)
            assert resumed_line is not None, run.output[-4000:]
            assert run.poll() is None, run.output[-4000:]
            assert client.wait_for_services(timeout_sec=START_TIMEOUT_S), run.output[-4000:]
            future = client.set_parameters([Parameter("duration", value=0.0)])
            # The reply may never come: scenario_node ends the run as it takes the parameter,
            # and its process can exit before the middleware has delivered the reply (a fresh
            # clone beside two CPU-bound processes: the run finished, the reply was lost). The
            # run's own end is the condition; a reply that did come must say it was taken.
            assert probe.spin_until(lambda: future.done() or run.poll() is not None,
                                    START_TIMEOUT_S), run.output[-4000:]
            if future.done():
                assert future.result().results[0].successful, future.result().results[0].reason
        assert run.wait(120) == 0, run.output[-4000:]
    assert "lq_node exited with code -9; restarted it" in run.output
    assert "stopped (finished)" in run.output
    assert "restarted: lq_node 1x (exit codes [-9])" in run.output
    codes = re.search(r"exit codes (\{.*?\})", run.output).group(1)
    assert "failed" not in run.output.split("stopped (finished)")[1].splitlines()[0], codes
    samples = np.asarray(_efforts(_bag_dir(run.output)))
    stamps, applied = samples[:, 0], samples[:, 1]
    after = stamps >= kill_time
    # Before the kill the controller's torque is applied (the hold at 3 deg needs ~0.45 N m).
    assert np.any(applied[~after] != 0.0)
    # After it: a stretch of exactly zero torque (no controller: the watchdog) ...
    zero = after & (applied == 0.0)
    assert zero.any(), "no watchdog gap in the bag"
    gap_start = stamps[np.flatnonzero(zero)[0]]
    resumed = after & (stamps > gap_start) & (applied != 0.0)
    assert resumed.any(), ("the restarted controller's torque never reached the plant",
                           run.output[-4000:])
    gap_end = stamps[np.flatnonzero(resumed)[0]]
    # ... as long as the restart took: more than 0.5 s (a node process cannot start faster:
    # rclpy and the model take ~1 s), and no torque in it at all ...
    assert gap_end - gap_start > 0.5, (gap_start - kill_time, gap_end - gap_start)
    assert np.all(applied[(stamps >= gap_start) & (stamps < gap_end)] == 0.0)
    # ... and the samples kept coming through it (the plant ran on), every one recorded.
    # Checked against the plant's own count, not against a bound on the stamps' gaps: a loaded
    # machine can hold even a SCHED_FIFO plant off for a second (the plant reports it as missed
    # deadlines), and a gap the plant made is not a sample the bag lost. Between two
    # of its recorded statuses the plant published B - A samples; the bag must hold exactly
    # as many stamped in between, up to the one sample at each status that was stamped before
    # the status and published after it.
    counted = [(stamp, int(dict((kv.key, kv.value) for kv in status.values)["samples_published"]))
               for stamp, status in _diagnostics_with_stamps(_bag_dir(run.output))
               if status.name.endswith("sim_node")
               and "samples_published" in {kv.key for kv in status.values}]
    assert len(counted) >= 2, len(counted)
    (t_a, n_a), (t_b, n_b) = counted[0], counted[-1]
    in_bag = np.count_nonzero((stamps > t_a) & (stamps <= t_b))
    assert abs(in_bag - (n_b - n_a)) <= 2, (in_bag, n_b - n_a, t_b - t_a)
    print(f"watchdog gap in the bag: from {gap_start - kill_time:.3f} s after the kill, "
          f"{gap_end - gap_start:.2f} s long; {int(resumed.sum())} samples with torque after it; "
          f"{in_bag} samples in the bag where the plant counted {n_b - n_a}; longest gap "
          f"{np.max(np.diff(stamps)):.3f} s")


@pytest.mark.ros
@pytest.mark.timeout(300)
def test_composed_run_in_one_process(concurrent_runs):
    code, output = concurrent_runs["composed"]
    assert code == 0, output[-4000:]
    assert "[bringup] started" not in output          # no child processes
    counts = _counts(_bag_dir(output))
    # Commands against the distinct sample stamps: a sample the sim re-publishes (no command
    # within lockstep_timeout on a loaded machine) repeats its stamp and gets no second command
    # (as in the short lock-step run's test).
    n = len(set(_joint_state_stamps(_bag_dir(output))))
    assert n >= 300 and n - 1 <= counts["/torque_command"] <= n, (n, counts)


def test_a_preset_tuned_at_1_khz_run_at_another_rate_is_warned_about_in_seconds(capsys):
    """Horizons count samples: at 500 Hz the MPC preset's 400-sample prediction horizon is
    400 / 500 = 0.8 s instead of 400 / 1000 = 0.4 s; the bring-up says so. At the tuned rate,
    or without --rate, nothing is said."""
    from flexlink_bringup.bringup import main
    assert main(["--rate", "500", "--dry-run"]) == 0
    err = capsys.readouterr().err
    assert "tuned at 1000 Hz and runs at 500 Hz" in err
    assert "prediction horizon 400 samples = 0.8 s (tuned: 0.4 s)" in err
    for argv in ([], ["--rate", "1000"]):
        assert main([*argv, "--dry-run"]) == 0
        assert "tuned at" not in capsys.readouterr().err


def test_a_child_that_exits_while_another_is_awaited_fails_the_start_at_once(tmp_path):
    """The plant waits for a 'recorder' that never gets ready (it idles); meanwhile another
    child exits with code 2 and its message: the start stops at once, naming that child and
    quoting its words, not after the recorder's idle timeout (60 s here)."""
    out = _Out()
    idle = ChildSpec("recorder", [sys.executable, "-c", "import time; time.sleep(600)"],
                     ready=lambda pid: None, ready_timeout=60.0)
    bad = ChildSpec("estimator", [sys.executable, "-c",
                                  "import sys; print('EstimatorNode: configuration error: bad "
                                  "link file', flush=True); sys.exit(2)"])
    plant = ChildSpec("plant", [sys.executable, "-c", "pass"], start_after=("recorder",))
    started = time.monotonic()
    result = Supervisor([idle, bad, plant], out=out, sigint_timeout=2.0).run()
    assert time.monotonic() - started < 60.0, out.text
    assert result.reason == "child-exited" and not result.started, out.text
    assert result.first_exit == ("estimator", 2)
    assert result.message == ("estimator exited with code 2 (configuration error) while the "
                              "system was starting: EstimatorNode: configuration error: bad "
                              "link file")
    assert "started plant" not in out.text


def test_a_plant_out_of_its_deadline_budget_makes_the_run_invalid_whatever_ended_it_first():
    """The scenario may end in the same poll in which the plant stopped on its budget (exit
    code 3): the run is still invalid (exit 1), not finished and not a plain failure."""
    from flexlink_bringup.runner import status_of
    from flexlink_bringup.supervisor import SupervisedRun
    from flexlink_plant.deadline_budget import DEADLINE_EXIT
    run = SupervisedRun("finished", {"scenario_node": 0, "hw_bridge_node": DEADLINE_EXIT},
                        ["hw_bridge_node"], [])
    status = status_of(run, {"plant": "hw"})
    assert (status.state, status.valid, status.exit_status) == ("invalid", False, 1)
    assert "hw_bridge_node" in status.reason and "did not keep up" in status.reason
    # The same exit code from a node that is not a plant is a plain failure.
    other = status_of(SupervisedRun("child-exited", {"lq_node": DEADLINE_EXIT}, ["lq_node"], [],
                                    first_exit=("lq_node", DEADLINE_EXIT)), {})
    assert other.state == "failed"


def test_a_composed_run_is_judged_by_the_signals_it_got_and_its_exit_code():
    """--composed has one exit code for all its nodes (the largest a node set) and a list of
    the signals the bring-up received: a signal makes it interrupted (128 + the signal, even
    though the executor's orderly stop returns 0), the plant's deadline code 3 invalid, any
    other non-zero code failed."""
    import signal

    from flexlink_bringup.runner import _composed_status
    from flexlink_plant.deadline_budget import DEADLINE_EXIT
    info = {"plant": "sim"}
    interrupted = _composed_status(0, [signal.SIGTERM], info)
    assert (interrupted.state, interrupted.exit_status) == ("interrupted", 143)
    assert interrupted.reason == "interrupted by SIGTERM"
    assert _composed_status(0, [], info).state == "finished"
    invalid = _composed_status(DEADLINE_EXIT, [], info)
    assert (invalid.state, invalid.exit_status) == ("invalid", 1)
    assert "did not keep up" in invalid.reason
    assert _composed_status(1, [], info).state == "failed"
