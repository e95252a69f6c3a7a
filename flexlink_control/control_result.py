"""The value every controller step returns (`IncrementalMPC.step`, `LQIntegral.step`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["ControlResult"]


@dataclass(frozen=True, init=False)
class ControlResult:
    """Outcome of one controller step.

    Parameters
    ----------
    torque : float
        Torque to apply now [N m], already inside the torque and torque-rate limits.
    status : str
        How the torque was obtained. ``"solved"``: the optimiser's (or the control law's) own
        answer. The MPC failure policy adds ``"previous_plan"``, ``"hold"`` and ``"fallback"``
        (see ``docs/control.md``).
    solve_time_s : float
        Wall-clock time of the whole step [s] (gradient update + solve + policy).
    iterations : int
        Solver iterations (0 for closed-form laws).
    diagnostics : dict
        Controller-specific numbers (solver status, active constraints, slack, ...), plain Python
        scalars so they go straight into a DiagnosticArray or JSON.
    """

    torque: float
    status: str
    solve_time_s: float
    iterations: int = 0
    diagnostics: dict[str, Any] = field(default_factory=dict)

    # Written into __dict__, not through the frozen dataclass's __setattr__: built once per
    # step in the loop, where that halves its cost (still frozen to everyone else).
    def __init__(self, torque: float, status: str, solve_time_s: float, iterations: int = 0,
                 diagnostics: dict[str, Any] | None = None):
        d = self.__dict__
        d["torque"], d["status"], d["solve_time_s"], d["iterations"] = (
            torque, status, solve_time_s, iterations)
        d["diagnostics"] = {} if diagnostics is None else diagnostics

    @property
    def ok(self) -> bool:
        """True when the controller's own answer was applied (no failure policy involved)."""
        return self.status == "solved"
