"""What the MPC and the LQ controller share about the torque they build on."""
from __future__ import annotations

import math

__all__ = ["ResyncsAppliedTorque"]


class ResyncsAppliedTorque:
    """Mixin for controllers whose next torque is built on the previous one (``_z_prev``)."""

    _z_prev: float

    def resync_torque(self, z_applied: float) -> None:
        """Continue from the torque the plant actually applied when it differs from ours (the
        plant's watchdog, limits or e-stop overrode the command), so the next increment and the
        rate bound start from it instead of from a torque that was never applied."""
        z_applied = float(z_applied)
        if not math.isfinite(z_applied):
            raise ValueError(f"z_applied: expected a finite torque, got {z_applied}")
        self._z_prev = z_applied
