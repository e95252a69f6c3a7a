"""A node process's exit code survives the stop signals that come while it exits.

A plant that runs out of its deadline budget stops by itself with exit code 3 (the run is
invalid), and a supervisor that sees the scenario end at the same time sends every child SIGINT.
A SIGINT in the process's last milliseconds, once ``node_main`` had put the previous handlers
back, raised KeyboardInterrupt there: the process ended killed by SIGINT (-2), and the bring-up
reported a failure instead of an invalid run.

Checked on a real process: a node that sets its exit code gets a SIGINT in its shutdown hook and
another once ``run`` has returned, before the process exits (where the supervisor's can land);
on the previous node_main the second ended it -2.
"""
from __future__ import annotations

import subprocess
import sys

#: The process starts rclpy and exits: 1-2 s of CPU; the bound only catches a hang.
EXIT_TIMEOUT_S = 120.0

CHILD = """
import os, signal, sys, time
from rclpy.node import Node
from flexlink_ros.node_main import run


class Finishes(Node):
    def __init__(self, **kwargs):
        super().__init__("finishes_with_a_code", **kwargs)
        self.exit_code = None
        self.create_timer(0.01, self._finish)

    def _finish(self):
        self.exit_code = 3

    def on_shutdown(self):
        os.kill(os.getpid(), signal.SIGINT)


code = run(Finishes, ["finishes_with_a_code"])
os.kill(os.getpid(), signal.SIGINT)
time.sleep(0.2)      # the signal is handled (or kills the process) before the exit
sys.exit(code)
"""


def test_a_node_that_stops_with_its_code_keeps_it_through_sigints_while_it_exits():
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                         timeout=EXIT_TIMEOUT_S)
    assert out.returncode == 3, (out.returncode, out.stderr[-3000:])
    assert "KeyboardInterrupt" not in out.stderr, out.stderr[-3000:]
