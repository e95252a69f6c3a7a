"""``flexlink-device-check`` against the emulator: a conforming device passes every check, and
each deliberate defect is caught by the check made for it (and only the expected checks fail).
Real processes, real UDP on loopback."""
import os
import subprocess

import pytest

from flexlink_hw.key_file import write_key_file
from test_hw_support import BIN, key_file, run_device_check, start_emulator

pytestmark = pytest.mark.timeout(180)


def check(tmp_path, *emulator_args):
    out = run_device_check(*start_emulator(tmp_path / "emulator.jsonl", *emulator_args), tmp_path)
    failed = {line.split("  ")[2].strip() for line in out.stdout.splitlines()
              if line.strip().startswith("FAIL")}
    return out, failed


def test_the_emulator_passes_every_check(tmp_path):
    out, failed = check(tmp_path)
    assert out.returncode == 0 and not failed, out.stdout + out.stderr
    assert "16 of 16 checks passed" in out.stdout


@pytest.mark.parametrize("defect, expected", [
    (("--device-timeout", "0"), {"device timeout"}),
    (("--defect", "accept-replay"), {"replayed command"}),
    # Accepting a bad MAC also lets a forged command from another port redirect the stream.
    (("--defect", "accept-bad-mac"), {"forged MAC", "wrong key", "stream destination"}),
    (("--defect", "stream-to-sender"), {"stream destination"}),
])
def test_each_deliberate_defect_is_caught(tmp_path, defect, expected):
    out, failed = check(tmp_path, *defect)
    assert out.returncode == 1, out.stdout + out.stderr
    # The defect's own checks fail. A defect that loses the stream (stream-to-sender sends the
    # samples elsewhere) may make later checks fail too; the others must still pass.
    assert expected <= failed, out.stdout
    if defect != ("--defect", "stream-to-sender"):
        assert failed == expected, out.stdout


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
    shared = write_key_file(tmp_path / "shared.key")
    os.chmod(shared, 0o640)
    out = run("127.0.0.1:47000", "--key-file", str(shared))
    assert out.returncode == 2 and "group or others" in out.stderr
