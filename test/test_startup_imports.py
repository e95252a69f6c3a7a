"""What a process imports at start-up: the executables that never compute with the model do not
import numba or scipy.linalg, and those of the loop do not import numba (their kernels run ahead
of time) (docs/performance.md, "Start-up"), and the packages' public names
still resolve, loaded on first use (flexlink_common.lazy_exports).

Checked in a fresh interpreter (``sys.modules`` of this one holds whatever earlier tests loaded).
"""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: module -> heavy modules it must not import: it only reads tables (presets, controller kinds),
#: or its kernels run ahead of time (flexlink_common.kernels).
LIGHT = {
    "flexlink_bringup.bringup": ("numba", "scipy.linalg"),
    "flexlink_bringup.scenario_node": ("numba", "scipy.linalg"),
    "flexlink_bringup.recorder_node": ("numba", "scipy.linalg"),
    "flexlink_ros.lq_node": ("numba",),
    "flexlink_ros.mpc_node": ("numba",),
    "flexlink_ros.sim_node": ("numba",),
    "flexlink_ros.estimator_node": ("numba",),
    "flexlink_sim.rig_pipe": ("numba",),
    "flexlink_hw.udp_emulator": ("numba",),
}


#: The bound only catches a hang: an import takes 1-2 CPU s, ~10 s of wall at load 30.
IMPORT_TIMEOUT_S = 120.0


def _imported(code: str) -> set[str]:
    """The modules a fresh interpreter holds after running ``code``."""
    out = subprocess.run([sys.executable, "-c", f"{code}\nimport sys, json; print(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, timeout=IMPORT_TIMEOUT_S)
    assert out.returncode == 0, out.stderr
    return set(json.loads(out.stdout.splitlines()[-1]))


@pytest.mark.parametrize("module", sorted(LIGHT))
def test_a_light_executable_does_not_import_the_numerics(module):
    loaded = _imported(f"import {module}")
    assert module in loaded
    assert not loaded & set(LIGHT[module]), sorted(loaded & set(LIGHT[module]))


def test_package_names_resolve_on_first_use_and_unknown_names_are_refused():
    loaded = _imported(
        "import flexlink_control, flexlink_model, flexlink_sim\n"
        "assert 'numba' not in __import__('sys').modules\n"
        "for m in (flexlink_control, flexlink_model, flexlink_sim):\n"
        "    assert set(m.__all__) <= set(dir(m)), m\n"
        "    for name in m.__all__:\n"
        "        getattr(m, name)\n"
        "from flexlink_control import KalmanObserver\n"
        "assert KalmanObserver is __import__('flexlink_control.kalman').kalman.KalmanObserver\n"
        "try:\n"
        "    flexlink_model.NoSuchName\n"
        "except AttributeError as exc:\n"
        "    assert 'NoSuchName' in str(exc)\n"
        "else:\n"
        "    raise AssertionError('an unknown name resolved')\n")
    assert {"flexlink_control.kalman", "flexlink_model.integrator", "flexlink_sim.rig"} <= loaded
