"""The pre-shared key of the UDP protocol, kept in a private file.

The file holds the 32-byte key as 64 hexadecimal characters on one line (a trailing newline is
allowed). It must not be accessible by group or others (mode 0600 or 0400): a key others can read
authenticates nothing. Only the path is ever shown (parameters, logs, diagnostics); the key bytes
stay inside the driver, the emulator and the checker.
"""
from __future__ import annotations

import os
import secrets
import stat
import tempfile
from pathlib import Path

__all__ = ["KeyFileError", "load_key", "write_key_file", "write_run_key_file"]

_HEX = set("0123456789abcdefABCDEF")


class KeyFileError(ValueError):
    """The key file is missing, unreadable, not private, or does not hold 64 hex characters."""


def load_key(path: str | os.PathLike) -> bytes:
    """Read and check the key file; return the 32-byte key.

    Raises
    ------
    KeyFileError
        With a message naming the file and the problem (never the key).
    """
    if not os.fspath(path):
        raise KeyFileError("no key file given: protocol v3 authenticates every packet with a "
                           "pre-shared key; give the path of a file holding 64 hex characters, "
                           "mode 0600")
    path = Path(path)
    try:
        st = path.stat()
    except OSError as exc:
        raise KeyFileError(f"key file {path}: cannot read it ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"key file {path} is not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise KeyFileError(f"key file {path} is accessible by group or others (mode {mode:04o}); "
                           f"the key must be private: run `chmod 600 {path}`")
    try:
        text = path.read_text(encoding="ascii", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"key file {path}: cannot read it as ASCII text ({exc})") from None
    lines = text.splitlines()
    body = lines[0].strip() if len(lines) == 1 else ""
    if len(lines) != 1 or len(body) != 64 or not set(body) <= _HEX:
        raise KeyFileError(f"key file {path} must hold exactly one line of 64 hexadecimal "
                           f"characters (the 32-byte key); it has {len(lines)} line(s), "
                           f"the first {len(body)} characters long"
                           + ("" if set(body) <= _HEX else ", with non-hex characters"))
    return bytes.fromhex(body)


def write_key_file(path: str | os.PathLike, key: bytes | None = None) -> Path:
    """Create ``path`` (mode 0600, must not exist) holding ``key`` (default: a fresh random one)."""
    key = secrets.token_bytes(32) if key is None else bytes(key)
    if len(key) != 32:
        raise ValueError(f"the key must be 32 bytes, got {len(key)}")
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(key.hex() + "\n")
    return path


def write_run_key_file() -> Path:
    """A fresh key in a new private temporary folder (``flexlink-key-*``), for one emulated run."""
    folder = Path(tempfile.mkdtemp(prefix="flexlink-key-"))   # mode 0700
    return write_key_file(folder / "udp.key")
