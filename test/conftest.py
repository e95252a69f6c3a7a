"""Session-wide test set-up.

Every test session gets its own ROS 2 domain and localhost-only discovery, so parallel sessions
(and other users of this machine) never see each other's nodes. The variables are set at import
time, before any test starts a node process, and child processes inherit them.

No test is re-run automatically: a test that fails on a loaded machine has a timing assumption
to fix (docs/testing.md says how to write one that does not).
"""
import os
import random

# Domain IDs 0-101 are safe for Fast DDS on Linux; draw one per session from the pid and time so
# two concurrent sessions on one machine are unlikely to collide.
_rng = random.Random(os.getpid() ^ int.from_bytes(os.urandom(4), "little"))
os.environ.setdefault("ROS_DOMAIN_ID", str(_rng.randint(1, 100)))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ.setdefault("MPLBACKEND", "Agg")
