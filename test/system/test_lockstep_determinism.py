"""Lock-step is deterministic: identical inputs give the same numbers in every bag, on a loaded
machine too.

Two bring-up runs of the same scenario (a set-point change at 0.1 s, where a change taking
effect one sample late would show at once), at the same time, each in its own ROS domain (they
must not hear each other), with a CPU-bound process beside them: the two runs and the load
compete for the cores, so each run is slowed and interrupted at other moments than the other
(more so than two runs one after the other), which lock-step must not show. Every
distinct sample (joint_states: stamp, position, velocity, effort), every torque_command and
every distinct estimate must be the same doubles in both bags (a third run would add only
one more comparison of the same kind, and load to the machine). A re-published sample
(the simulator's answer to a command that took longer than ``lockstep_timeout``) repeats its
stamp and values: it is dropped before comparing, as it carries no new number. The runs are
compared over the scenario's duration: the bring-up stops the simulator when the scenario
player has finished, so how many samples follow depends on how fast processes stop.
"""
from __future__ import annotations

import multiprocessing
import re

import numpy as np
import pytest

from support.ros_process import NodeProcess, spare_domain_id

pytestmark = pytest.mark.ros

DURATION_S = 0.6
SCENARIO = ("steps:\n  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 0.1, q_ref_deg: 3.0}\n"
            f"duration_s: {DURATION_S}\n")
N_SAMPLES = int(round(DURATION_S / 1e-3))


def _spin(stop):
    while not stop.is_set():
        sum(i * i for i in range(10_000))


def _series(bag):
    from rosbags.rosbag2 import Reader
    from flexlink_bringup.bag_types import typestore
    ts = typestore()
    out = {"joint_states": [], "torque_command": [], "estimated_state": []}
    with Reader(bag) as reader:
        for conn, _t, raw in reader.messages():
            name = conn.topic.rsplit("/", 1)[-1]
            if name not in out:
                continue
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if name == "joint_states":
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                out[name].append((stamp, *msg.position, *msg.velocity, *msg.effort))
            elif name == "torque_command":
                out[name].append((msg.data,))
            else:
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                out[name].append((stamp, *msg.state, msg.applied_torque, msg.strain))
    samples = list(dict((row[0], row) for row in reversed(out["joint_states"])).values())
    estimates = list(dict((row[0], row) for row in reversed(out["estimated_state"])).values())
    return {"joint_states": np.array(sorted(samples))[:N_SAMPLES],
            "torque_command": np.array(out["torque_command"])[:N_SAMPLES],
            "estimated_state": np.array(sorted(estimates))[:N_SAMPLES]}


@pytest.mark.timeout(900)
def test_two_lockstep_runs_under_load_give_identical_bags(tmp_path):
    scenario = tmp_path / "step.yaml"
    scenario.write_text(SCENARIO)
    stop = multiprocessing.Event()
    load = multiprocessing.Process(target=_spin, args=(stop,), daemon=True)
    load.start()
    procs = []
    try:
        for i, domain in enumerate(spare_domain_id() for _ in range(2)):
            procs.append(NodeProcess(["flexlink-bringup", "--controller", "mpc", "--lockstep",
                                      "--scenario", str(scenario), "--record", str(tmp_path / f"r{i}"),
                                      "--no-report", "--timeout", "240"],
                                     env={"ROS_DOMAIN_ID": str(domain)}))
        for run in procs:
            assert run.wait(260) == 0, run.output[-3000:]
    finally:
        for run in procs:
            if run.proc.poll() is None:
                run.stop()
        stop.set()
        load.join(timeout=5)
    runs = [_series(re.search(r"\[bringup\] bag: (\S+)", run.output).group(1)) for run in procs]
    first = runs[0]
    for run in runs:
        assert all(run[topic].shape[0] == N_SAMPLES for topic in run), \
            {topic: run[topic].shape for topic in run}
    for other in runs[1:]:
        for topic in first:
            np.testing.assert_array_equal(other[topic], first[topic], err_msg=topic)
