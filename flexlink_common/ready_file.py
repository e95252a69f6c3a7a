"""Readiness of a process that is not a node (the UDP device emulator, the device edge): a
small JSON file, written to a temporary name and renamed, so a reader sees the whole file or
none (e.g. ``udp_emulator --ready-file PATH``). Nodes say it on ``~/ready`` instead
(:mod:`flexlink_ros.readiness`); both carry the key ``pid``, so a supervisor can tell its
child's file from one an earlier process left.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

__all__ = ["PID_KEY", "write_ready_file", "read_ready_file", "wait_for_ready_file"]

PID_KEY = "pid"


def write_ready_file(path: str | Path, **values) -> None:
    """Write ``values`` (and ``pid``) as JSON to ``path`` atomically (temporary file + rename).

    Raises ``OSError`` if the folder is not writable; the temporary file is then removed.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps({PID_KEY: os.getpid(), **values}))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_ready_file(path: str | Path, pid: int | None = None) -> dict | None:
    """The values of a ready file (written by process ``pid`` if given), or None if not there."""
    try:
        values = json.loads(Path(path).read_text())
    except FileNotFoundError:
        return None
    if pid is not None and values.get(PID_KEY) != pid:
        return None
    return values


def wait_for_ready_file(path: str | Path, timeout: float, pid: int | None = None,
                        alive=None, poll_s: float = 0.02) -> dict | None:
    """Wait until :func:`read_ready_file` finds the file; its values, or None on timeout or
    once ``alive()`` (e.g. "the writer still runs") is false."""
    deadline = time.monotonic() + timeout
    while True:
        values = read_ready_file(path, pid)
        if values is not None:
            return values
        if time.monotonic() > deadline or (alive is not None and not alive()):
            return None
        time.sleep(poll_s)
