"""Session-wide test set-up.

Every test session gets its own ROS 2 domain and localhost-only discovery, so parallel sessions
(and other users of this machine) never see each other's nodes. The variables are set at import
time, before any test starts a node process, and child processes inherit them.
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


def pytest_collection_modifyitems(config, items):
    """Tests that start node processes may be re-run up to twice (pytest-rerunfailures).

    Why: they depend on process start-up, DDS discovery and scheduling on a 2-core machine, and
    a few of them fail now and then for reasons that are not yet understood or fixed (listed in
    docs/reliability.md, "Known weaknesses"). A re-run is reported in the summary ("rerun"), so
    it stays visible; a test that fails three times fails. Pure, in-process tests are never
    re-run: their failures are deterministic.
    """
    import pytest

    for item in items:
        if item.get_closest_marker("ros") is not None and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
