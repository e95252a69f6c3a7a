"""The plants' ``deadline.*`` parameters (sim_node, hw_bridge_node) and the
:class:`~flexlink_plant.deadline_budget.DeadlineBudget` they ask for."""
from __future__ import annotations

from flexlink_plant.deadline_budget import DeadlineBudget

from .params import ParameterSpec

__all__ = ["DEADLINE_PARAMETERS", "budget_from_parameters"]


#: The plants' parameters (sim_node, hw_bridge_node). Off by default, so a node started by hand
#: or by a test that stalls its controller on purpose runs on; the bring-up sets both for every
#: real-time run (``--deadline-share``, ``--deadline-gap``).
DEADLINE_PARAMETERS = [
    ParameterSpec("deadline.max_missed_share", 1.0,
                  "real time: stop the run (zero torque, exit code 3) once more than this share "
                  "of the periods went without a command in time; 1 = off",
                  min_value=0.0, max_value=1.0, read_only=True),
    ParameterSpec("deadline.max_gap", 0.0,
                  "real time: stop the run (zero torque, exit code 3) after this long without a "
                  "fresh command [s]; 0 = off", min_value=0.0, max_value=60.0, read_only=True),
]


def budget_from_parameters(p, period: float) -> DeadlineBudget:
    """The budget the ``deadline.*`` parameters ask for. With both off it still keeps the
    account (the ``deadline.*`` diagnostics values: the overrun share of every real-time run)."""
    return DeadlineBudget(period, p["deadline.max_missed_share"], p["deadline.max_gap"])
