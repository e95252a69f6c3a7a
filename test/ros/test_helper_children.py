"""The test helpers' children die with a killed pytest: a SIGKILLed pytest (a CI job cancelled,
a timeout that killed the runner) must leave no node or emulator running, streaming on its
domain or port beside the next run.

NodeProcess and the emulator/device/bridge starters set ``PR_SET_PDEATHSIG`` (SIGTERM when the
thread that started them dies, SIGKILL of it included); this checks it on a child pytest that
starts a real node and a real emulator, then is SIGKILLed.
"""
import os
import signal
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from flexlink_ros.node_main import ORPHAN_EXIT_BOUND_S
from support.ros_process import NodeProcess, spare_domain_id

pytestmark = pytest.mark.ros

TEST_DIR = Path(__file__).resolve().parents[1]

# The child test: a node (active, so node_main's signal handling runs; its log line is enough
# here, the test is not about readiness) and an emulator (streaming), their pids in a file,
# then it waits to be killed.
HOLDER = textwrap.dedent("""
    import os, threading
    from pathlib import Path
    from support.ros_process import NodeProcess
    from test_hw_support import start_emulator

    def test_hold(tmp_path):
        emulator, _ = start_emulator(tmp_path / "emulator.jsonl")
        node = NodeProcess(["lq_node"])
        assert node.wait_for_output("lifecycle: activate done", timeout=120), node.output
        Path(os.environ["HOLDER_PIDS"]).write_text(f"{emulator.pid} {node.pid}")
        threading.Event().wait(600)      # until the outer test SIGKILLs this pytest
""")

# The node's orderly stop after the death signal is cut short by its own SIGKILL at
# ORPHAN_EXIT_BOUND_S (node_main); the emulator stops within one period of its loop. 10 s more
# for the scheduler at load 10-15 on two cores (a node's rclpy shutdown took 1-2 s of CPU).
GONE_BOUND_S = ORPHAN_EXIT_BOUND_S + 10.0


def _gone(proc: psutil.Process) -> bool:
    try:
        return proc.status() == psutil.STATUS_ZOMBIE     # exited, not yet reaped by its new parent
    except psutil.NoSuchProcess:
        return True


@pytest.mark.timeout(240)
def test_a_killed_pytest_leaves_no_node_or_emulator_running(tmp_path):
    (tmp_path / "test_holder.py").write_text(HOLDER)
    (tmp_path / "pytest.ini").write_text("[pytest]\n")     # not the project's ini: just this file
    pids_file = tmp_path / "pids"
    env = {"PYTHONPATH": os.pathsep.join([str(TEST_DIR), str(TEST_DIR / "system")]),
           "HOLDER_PIDS": str(pids_file), "ROS_DOMAIN_ID": str(spare_domain_id())}
    holder = NodeProcess([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "-p", "no:xdist", str(tmp_path / "test_holder.py")],
                         env=env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 180
        while not pids_file.exists() or not pids_file.read_text():
            assert holder.poll() is None, holder.output
            assert time.monotonic() < deadline, "the child pytest never started its node"
            time.sleep(0.1)
        children = [psutil.Process(int(pid)) for pid in pids_file.read_text().split()]
        os.kill(holder.pid, signal.SIGKILL)
        killed_at = time.monotonic()
        while not all(_gone(p) for p in children) and time.monotonic() - killed_at < GONE_BOUND_S:
            time.sleep(0.05)
        left = [p.pid for p in children if not _gone(p)]
        assert not left, f"still running {GONE_BOUND_S} s after their pytest was killed: {left}"
    finally:
        holder.kill_group()
        holder.wait(30)
