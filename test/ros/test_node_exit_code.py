"""A node process's exit code survives the stop signals that come while it exits.

A plant that runs out of its deadline budget stops by itself with exit code 3 (the run is
invalid), and a supervisor that sees the scenario end at the same time sends every child SIGINT.
A SIGINT in the process's last milliseconds, once ``node_main`` had put the previous handlers
back, raised KeyboardInterrupt there: the process ended killed by SIGINT (-2), and the bring-up
reported a failure instead of an invalid run.

A SIGINT in the interpreter's finalization did the same: Python puts the default handler back
before it frees the modules, and the kernel then ends the process.

Checked on a real process: a node that sets its exit code gets a SIGINT in its shutdown hook,
another once ``run`` has returned, before the process exits (where the supervisor's can land),
and a third from an object freed in the finalization, after the signal handlers. On the
node_main before ``keep_stop_handlers`` the second ended it -2; on the one before ``run``
ignores SIGINT once it has its code, the third did.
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


class SignalsInFinalization:
    # Its names are bound now: the module's globals may be gone when it is freed.
    def __del__(self, kill=os.kill, pid=os.getpid(), sleep=time.sleep, say=sys.stderr.write):
        kill(pid, signal.SIGINT)
        sleep(0.2)   # a SIGINT not blocked ends the process here
        say("survived the SIGINT in the finalization\\n")


# Finalization drops sys.modules' entries after it has put the default signal handlers back.
# (A global of __main__ would not do: node_main freezes the start-up objects, and frozen ones
# are not freed at exit.)
sys.modules["signals_in_the_finalization"] = SignalsInFinalization()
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
    assert "survived the SIGINT in the finalization" in out.stderr, out.stderr[-3000:]
