"""Concurrent pytest processes on one machine never draw the same ROS domain.

Each pytest process (a session, an xdist worker) takes its domains with a machine-wide claim: a
``flock`` on one lock file per domain in the temporary folder, held until the process ends
(support.ros_process). A domain's bound UDP ports show it in use only while a node runs, so two
sessions started in a gap between tests could otherwise pick the same domain and see each
other's nodes. The claims are checked here between real processes (the lock is per open file,
so claims inside one process would not show a collision), each in its own temporary folder so
the suite's own claims stay out of it; the domains 201-202 lie outside the suite's 1-100.
"""
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

TEST_DIR = Path(__file__).resolve().parents[1]

# A process that claims what it is told, prints the result, then waits for its stdin to close.
CLAIMER = textwrap.dedent("""
    import sys
    from support.ros_process import _draw_domain
    print(_draw_domain([int(d) for d in sys.argv[1:]]), flush=True)
    sys.stdin.read()
""")


def _start_claimer(tmp_path: Path, *domains: int) -> tuple[subprocess.Popen, str]:
    env = {**os.environ, "TMPDIR": str(tmp_path), "PYTHONPATH": str(TEST_DIR)}
    proc = subprocess.Popen([sys.executable, "-c", CLAIMER, *map(str, domains)], env=env,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    return proc, proc.stdout.readline().strip()


def test_a_claimed_domain_is_not_drawn_by_another_process_until_its_holder_dies(tmp_path):
    first, first_domain = _start_claimer(tmp_path, 201)
    second = third = None
    try:
        assert first_domain == "201"
        second, second_domain = _start_claimer(tmp_path, 201, 202)
        assert second_domain == "202", "a second process drew a domain the first holds"
        third, third_domain = _start_claimer(tmp_path, 201, 202)
        assert third_domain == "None", "a third process drew a domain that two others hold"
        third.stdin.close()
        third.wait(timeout=30)
        # The claim ends with its process however it ends: SIGKILL runs no clean-up.
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=30)
        after, after_domain = _start_claimer(tmp_path, 201, 202)
        after.stdin.close()
        after.wait(timeout=30)
        assert after_domain == "201", "a killed process's claim outlived it"
    finally:
        for proc in (first, second, third):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)
