"""``flexlink-device-check`` against the emulator (and the C reference device when it is built):
a conforming device passes every check, and each deliberate defect is caught by the check made
for it (and only the expected checks fail). Real processes, real UDP on loopback; the checker
starts the device itself (``--spawn``) so it can restart it."""
import os
import subprocess
from pathlib import Path

import pytest

from flexlink_hw.key_file import write_key_file
from flexlink_hw.udp_device import DEFECTS
from test_hw_support import BIN, key_file, run_device_check

# realtime: the devices run under the real-time set-up (test_hw_support.run_device_check), so
# never beside another real-time test (docs/testing.md)
pytestmark = [pytest.mark.timeout(180), pytest.mark.realtime]

ALL_CHECKS = 24
C_DEVICE = Path(__file__).resolve().parents[2] / "build" / "firmware" / "flexlink_device"


def check(tmp_path, *program):
    out = run_device_check(list(program), tmp_path)
    failed = {line.split("  ")[2].strip() for line in out.stdout.splitlines()
              if line.strip().startswith("FAIL")}
    return out, failed


def test_the_emulator_passes_every_check(tmp_path):
    out, failed = check(tmp_path, str(BIN / "udp_emulator"))
    assert out.returncode == 0 and not failed, out.stdout + out.stderr
    assert f"{ALL_CHECKS} of {ALL_CHECKS} checks passed" in out.stdout


@pytest.mark.skipif(not os.access(C_DEVICE, os.X_OK),
                    reason="the C reference device is not built (make firmware)")
def test_the_c_reference_device_passes_every_check(tmp_path):
    out, failed = check(tmp_path, str(C_DEVICE))
    assert out.returncode == 0 and not failed, out.stdout + out.stderr


#: Each defect of the emulator, and the checks that must fail for it: its own check first.
EXPECTED = {
    "no-clamp": {"torque clamp"},
    "any-address": {"foreign address"},
    "replay-after-restart": {"replay after restart", "restart behaviour"},
    "no-restart-detection": {"restart behaviour"},
    "no-timeout": {"device timeout"},
    "accept-replay": {"replayed command", "seq jump of 2^31"},
    # Not checking MACs also takes commands of sessions it does not hold (under the active key),
    # and lets a forged command from another port redirect the stream.
    "accept-bad-mac": {"forged MAC", "wrong key", "unknown session", "earlier session",
                       "stream destination"},
    # Samples follow any sender: the foreign address and the second port get them.
    "stream-to-sender": {"stream destination", "foreign address"},
}


def test_every_defect_has_its_expectation():
    assert set(EXPECTED) == set(DEFECTS)


@pytest.mark.parametrize("defect", sorted(EXPECTED))
def test_each_deliberate_defect_is_caught(tmp_path, defect):
    out, failed = check(tmp_path, str(BIN / "udp_emulator"), "--defect", defect)
    assert out.returncode == 1, out.stdout + out.stderr
    assert failed == EXPECTED[defect], out.stdout


def test_a_device_timeout_of_0_is_the_no_timeout_defect(tmp_path):
    """Like ``no-timeout``, but the device says so: its challenge reports a 0 ms timeout."""
    out, failed = check(tmp_path, str(BIN / "udp_emulator"), "--device-timeout", "0")
    assert out.returncode == 1 and failed == {"handshake", "device timeout"}, out.stdout


def test_without_a_way_to_restart_the_restart_checks_fail_as_not_run(tmp_path):
    """A device given by address only: every other check runs, the two restart checks say they
    did not run, and the exit status says not every rule was checked."""
    from test_hw_support import give_realtime_priority, start_emulator, stop
    emulator, port = start_emulator(tmp_path / "emulator.jsonl")
    give_realtime_priority(emulator)      # its device-timeout check runs too (run_device_check)
    try:
        out = subprocess.run([str(BIN / "flexlink-device-check"), f"127.0.0.1:{port}",
                              "--key-file", str(key_file(tmp_path))],
                             capture_output=True, text=True, timeout=150)
    finally:
        stop(emulator)
    assert out.returncode == 1, out.stdout + out.stderr
    failing = [line for line in out.stdout.splitlines() if line.strip().startswith("FAIL")]
    assert len(failing) == 2 and all("not run: give --restart-command" in f for f in failing)


def test_bad_arguments_and_key_files_exit_2(tmp_path):
    def run(*args):
        return subprocess.run([str(BIN / "flexlink-device-check"), *args], capture_output=True,
                              text=True, timeout=60)
    good = key_file(tmp_path)
    out = run("localhost:47000", "--key-file", str(good))
    assert out.returncode == 2 and "IPV4:PORT" in out.stderr
    out = run("127.0.0.1:0", "--key-file", str(good))
    assert out.returncode == 2 and "[1, 65535]" in out.stderr
    out = run("127.0.0.1:47000", "--key-file", str(good), "--torque", "5")
    assert out.returncode == 2 and "--torque" in out.stderr
    out = run("--key-file", str(good))
    assert out.returncode == 2 and "HOST:PORT or as --spawn" in out.stderr
    out = run("127.0.0.1:47000", "--key-file", str(good), "--foreign-bind", "127.0.0.1")
    assert out.returncode == 2 and "--foreign-bind must differ" in out.stderr
    out = run("--spawn", "/nonexistent/device", "--key-file", str(good))
    assert out.returncode == 2 and "/nonexistent/device" in out.stderr
    shared = write_key_file(tmp_path / "shared.key")
    os.chmod(shared, 0o640)
    out = run("127.0.0.1:47000", "--key-file", str(shared))
    assert out.returncode == 2 and "group or others" in out.stderr
