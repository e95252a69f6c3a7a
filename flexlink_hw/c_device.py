"""Where the C reference device's host build is: ``build/firmware/flexlink_device``.

``make firmware`` builds it (docs/firmware.md) in the source tree's ``build/firmware``; the
bring-up's ``--emulate --device c`` starts it in place of ``udp_emulator`` (same flags, same
ready file), with this interpreter for its rig process (``flexlink_sim.rig_pipe``).
"""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["C_DEVICE_ENV", "c_device_path"]

#: Overrides the binary's path (a build elsewhere, e.g. ``make -C firmware O=DIR``).
C_DEVICE_ENV = "FLEXLINK_C_DEVICE"


def c_device_path() -> Path:
    """The built ``flexlink_device``.

    Raises
    ------
    FileNotFoundError
        It is not built, with the command that builds it.
    """
    path = Path(os.environ.get(C_DEVICE_ENV) or
                Path(__file__).resolve().parents[1] / "build" / "firmware" / "flexlink_device")
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f"the C reference device {path} is not built: run `make firmware` "
                                f"in the source tree (or set {C_DEVICE_ENV} to its path)")
    return path
