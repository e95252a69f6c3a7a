"""ROS 2 packaging: `colcon build` of the repository in a temporary folder installs the node
executables in install/flexlink/lib/flexlink (where `ros2 run` looks), registered in the ament
index; one of them is found through ament_index_python and started."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from support.ros_process import NodeProcess

REPO = Path(__file__).resolve().parents[2]
VENV_BIN = Path(sys.executable).parent
NODES = ("sim_node", "estimator_node", "mpc_node", "lq_node", "scenario_node", "recorder_node",
         "hw_bridge_node", "udp_emulator")

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("colcon")
    env = {**os.environ, "PATH": f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run(
        [str(VENV_BIN / "colcon"), "--log-base", str(tmp / "log"), "build",
         "--base-paths", str(REPO), "--build-base", str(tmp / "build"),
         "--install-base", str(tmp / "install")],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    # The repository root is the one package; colcon does not crawl below a package, so the
    # .venv, bench/, docs/ ... are never mistaken for packages.
    started = [line for line in proc.stdout.splitlines() if line.startswith("Starting >>>")]
    assert started == ["Starting >>> flexlink"], started
    assert "Finished <<< flexlink" in proc.stdout
    return tmp / "install"


def _ament_env(install):
    site = next((install / "flexlink" / "lib").glob("python3*/site-packages"))
    return {"AMENT_PREFIX_PATH": str(install / "flexlink"),
            "PYTHONPATH": f"{site}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}


def test_executables_installed_and_registered(colcon_install):
    lib = colcon_install / "flexlink" / "lib" / "flexlink"
    for name in NODES:
        assert (lib / name).is_file() and os.access(lib / name, os.X_OK), name
    index = colcon_install / "flexlink" / "share" / "ament_index" / "resource_index" / "packages"
    assert (index / "flexlink").is_file()
    assert (colcon_install / "flexlink" / "share" / "flexlink" / "package.xml").is_file()


def test_node_found_through_ament_index_and_started(colcon_install):
    env = _ament_env(colcon_install)
    # Look the executable up in the ament index the way `ros2 run flexlink scenario_node` does.
    lookup = subprocess.run(
        [sys.executable, "-c",
         "from flexlink_bringup.node_executables import find_executable;"
         "from ament_index_python.packages import get_package_prefix;"
         "print(get_package_prefix('flexlink')); print(find_executable('scenario_node'))"],
        env={**os.environ, **env}, capture_output=True, text=True, timeout=60)
    assert lookup.returncode == 0, lookup.stderr
    prefix, exe = lookup.stdout.split()
    assert prefix == str(colcon_install / "flexlink")
    assert exe == str(colcon_install / "flexlink" / "lib" / "flexlink" / "scenario_node")
    with NodeProcess([exe, "--ros-args", "-p", "duration:=0.3"], env=env) as node:
        assert node.wait(60) == 0, node.output
    assert "scenario 'test1' ended" in node.output


#: The file `colcon test` runs: ROS-free, 22 tests in under a second (test_report.py, before,
#: read bags for 15-35 s of the test's wall time).
REPORTED_FILE = "test/bringup/test_visualization.py"


def test_colcon_test_runs_the_pytest_suite(colcon_install):
    """`colcon test` picks pytest (setup.py's "test" extra) and reports its results; one ROS-free
    test file keeps this quick, `colcon test` without --pytest-args runs the whole suite."""
    build = colcon_install.parent / "build"
    env = {**os.environ, "PATH": f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run(
        [str(VENV_BIN / "colcon"), "--log-base", str(colcon_install.parent / "log"), "test",
         "--base-paths", str(REPO), "--build-base", str(build),
         "--install-base", str(colcon_install), "--pytest-args", REPORTED_FILE],
        cwd=colcon_install.parent, env=env, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = subprocess.run(
        [str(VENV_BIN / "colcon"), "test-result", "--test-result-base", str(build), "--all"],
        env=env, capture_output=True, text=True, timeout=60)
    summary = result.stdout.strip().splitlines()[-1]
    tests = int(summary.split("Summary: ")[1].split(" tests")[0])
    collected = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                                REPORTED_FILE], cwd=REPO, capture_output=True,
                               text=True, timeout=120)
    # The count colcon reports is the count pytest collects in the same file.
    assert f"{tests} tests collected" in collected.stdout, (summary, collected.stdout[-500:])
    assert tests > 0 and "0 errors, 0 failures" in summary, summary
