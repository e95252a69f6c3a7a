"""What the loop needs of a controller, an estimator and a plant driver (``typing.Protocol``).

The controller and estimator nodes, the offline run (:func:`flexlink_sim.experiment.run_closed_loop`)
and the tuner call nothing else; anything with these methods runs in all of them
(``docs/extending.md``). :class:`ControllerBase` gives the optional parts a controller may leave
out.
"""
from __future__ import annotations

from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np

from .control_result import ControlResult

__all__ = ["Controller", "Estimator", "Driver", "ControllerBase"]


@runtime_checkable
class Controller(Protocol):
    """A torque controller, stepped once per sample with the estimate and the set-point."""

    def reset(self, z_prev: float, **carried: Any) -> None:
        """Start from the torque ``z_prev`` [N m] the plant applies now; ``carried`` is what a
        predecessor's :meth:`carry_over` handed on (empty at a start)."""

    def step(self, x_hat: np.ndarray, q_ref: float) -> ControlResult:
        """The torque to apply now, from the estimate ``x_hat`` (the model's state
        ``[u, q, du, dq]`` first, then what the estimator adds; the applied torque last) and the
        hub-angle set-point ``q_ref`` [rad]. Finite and inside the controller's limits."""

    def observe(self, x_hat: np.ndarray, q_ref: float) -> None:
        """A sample that gets no command (it came too late): keep internal state in step."""

    def resync_torque(self, torque: float) -> None:
        """The plant applied ``torque`` [N m], not our command (watchdog, limit, e-stop):
        continue from it."""

    def carry_over(self) -> Mapping[str, Any]:
        """Keyword arguments of :meth:`reset` for a successor built with new settings."""

    def run_metrics(self) -> Mapping[str, Any]:
        """Metrics of its own for the run's report (e.g. the MPC's ``qp_uncertified``)."""


@runtime_checkable
class Estimator(Protocol):
    """A state observer fed the measured hub angle and the torque applied."""

    def reset(self, x0: np.ndarray) -> Any:
        """Start from the state ``x0`` (shape ``(n_state,)``, absolute ``[u, q, du, dq]``)."""

    def update(self, position: float, torque_applied: float) -> np.ndarray:
        """Take one sample (hub angle [rad], torque applied over the last period [N m]);
        returns the estimate, the model's state first."""

    def strain_estimate(self) -> float:
        """The strain at the gauge of the current estimate [-] (absolute)."""


@runtime_checkable
class Driver(Protocol):
    """A plant device: :class:`flexlink_plant.driver.Driver` is the abstract base the drivers
    derive from; this is the same interface, for type checks."""

    name: str
    self_paced: bool
    free_running: bool

    def open(self) -> None: ...

    def read_sample(self) -> Any: ...

    def write_torque(self, torque_nm: float, enable: bool = True) -> None: ...

    def close(self) -> None: ...

    def statistics(self) -> dict: ...


class ControllerBase:
    """Defaults for the optional parts of :class:`Controller`: ``observe`` does nothing,
    ``resync_torque`` resets from the torque, nothing is carried over, no run metrics. A
    subclass writes ``reset`` and ``step``."""

    def reset(self, z_prev: float, **carried: Any) -> None:
        raise NotImplementedError

    def step(self, x_hat: np.ndarray, q_ref: float) -> ControlResult:
        raise NotImplementedError

    def observe(self, x_hat: np.ndarray, q_ref: float) -> None:
        pass

    def resync_torque(self, torque: float) -> None:
        self.reset(torque, **self.carry_over())

    def carry_over(self) -> Mapping[str, Any]:
        return {}

    def run_metrics(self) -> Mapping[str, Any]:
        return {}
