"""``RunData``: one closed-loop run, one row per plant sample, whether it ran offline
(:func:`flexlink_sim.experiment.run_closed_loop`) or was read back from a bag
(:func:`flexlink_bringup.bag_series.read_run`). Same field names from both, one metrics path (:attr:`RunData.metrics`).

A bag holds what the rig published: the measured angle and strain, the applied torque, the
commands and estimates; an offline run has, besides, the simulation's truth (``q_true``,
``strain_true``, ``states``) and every step's solve time. What a source lacks is None.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import DEFAULT_VIBRATION_DWELL_S, HUB_RANGE_DEG, step_metrics, vibration_dwell_s

__all__ = ["RunData", "link_vibration_dwell_s", "SOURCE_METRIC_KEYS"]

#: Metrics only one source can know; :attr:`RunData.metrics` has every one of them, None where
#: the run's source does not know it, so an offline run and a bag have the same keys:
#: the simulation's truth and the loop's wall time (offline only: a bag records the rig's
#: measurements, not the simulated truth), ``qp_uncertified`` (the MPC's count: offline from the
#: controller, from a bag as the controller node last reported it; None for a controller with no
#: QP), and what the bag itself says (``bag``, ``controller_diagnostics``: None offline).
SOURCE_METRIC_KEYS = ("steady_state_error_true_deg", "strain_rms_true",
                      "vibration_settling_time_true_s", "wall_time_s", "qp_uncertified", "bag",
                      "controller_diagnostics")
#: The per-step metrics of the simulated truth: in every entry of ``steps``, None from a bag.
TRUTH_STEP_KEYS = SOURCE_METRIC_KEYS[:3]


def link_vibration_dwell_s(link) -> float:
    """The vibration metric's dwell [s] for a link (`LinkParameters`, or a `FlexibleLinkModel`
    of them, used as it is: building one costs a few ms): a few periods of its first flexible
    mode with the hub clamped (`flexlink_control.metrics.vibration_dwell_s`)."""
    from flexlink_model import FlexibleLinkModel
    from flexlink_model.modes import hub_clamped_modes
    model = link if isinstance(link, FlexibleLinkModel) else FlexibleLinkModel(link)
    return vibration_dwell_s(float(hub_clamped_modes(model).bending_hz[0]))


@dataclass
class RunData:
    """Signals of one run, one row per distinct plant sample.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times from the first sample [s] (``t[0] == 0``).
    position : ndarray, shape (N,)
        Measured (encoder) hub angle [rad].
    q_ref : ndarray, shape (N,)
        Set-point in force at each sample [rad].
    torque : ndarray, shape (N,)
        Torque commanded in answer to each sample [N m] (NaN where none was recorded).
    effort : ndarray, shape (N,)
        Torque the plant applied over the period that ended at each sample [N m].
    strain : ndarray, shape (N,)
        Measured strain, bias removed [-] (NaN where none).
    strain_estimate : ndarray, shape (N,)
        The observer's strain, referred to the same zero [-] (NaN where none).
    torque_limit : float
        The actuator limit [N m] (``torque_limit_exceeded``).
    strain_band : float
        Half-width of the vibration detection band [-].
    vibration_dwell_s : float
        The vibration metric's dwell [s] (`link_vibration_dwell_s` of the link).
    controller : str or None
        Registry name of the controller, when known.
    source : str
        ``"offline"`` or the bag's path.
    q_true, strain_true : ndarray or None
        The simulation's true hub angle [rad] and noise-free strain [-] (offline only).
    states : ndarray or None, shape (N, n_state)
        True states (offline only; the animation).
    solve_time_s : ndarray or None
        Each controller step's time [s] (offline only).
    status_counts : dict
        How many steps ended with each controller status (``"solved"``, ...).
    wall_time_s : float or None
        Wall time of the loop (offline) [s].
    extra_metrics : dict
        Source-specific metrics added to :attr:`metrics` (e.g. ``qp_uncertified``, ``wall_time_s``,
        solve-time summaries from a bag's diagnostics).
    diagnostics : dict
        A bag's diagnostics: node name -> {key: [(t, value)]}.
    start_time_s : float
        Absolute stamp of the first sample (sim or epoch time) [s].
    """

    t: np.ndarray
    position: np.ndarray
    q_ref: np.ndarray
    torque: np.ndarray
    effort: np.ndarray
    strain: np.ndarray
    strain_estimate: np.ndarray
    torque_limit: float = math.inf
    strain_band: float = 1.4e-5
    vibration_dwell_s: float = DEFAULT_VIBRATION_DWELL_S
    controller: str | None = None
    source: str = "offline"
    q_true: np.ndarray | None = None
    strain_true: np.ndarray | None = None
    states: np.ndarray | None = None
    solve_time_s: np.ndarray | None = None
    status_counts: dict[str, int] = field(default_factory=dict)
    wall_time_s: float | None = None
    extra_metrics: dict[str, Any] = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    start_time_s: float = 0.0
    _metrics: dict | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = np.shape(self.t)[0]
        for name in ("position", "q_ref", "torque", "effort", "strain", "strain_estimate"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (n,):
                raise ValueError(f"RunData.{name}: expected shape ({n},) like t, got {value.shape}")
            setattr(self, name, value)

    @property
    def metrics(self) -> dict[str, Any]:
        """:func:`flexlink_control.metrics.step_metrics` of the run (the keys of
        ``flexlink-experiment --json``), plus :attr:`extra_metrics`, plus each of
        :data:`SOURCE_METRIC_KEYS` the source does not know, as None. The torque is the commanded
        one when every sample has its command, else the applied one."""
        if self._metrics is None:
            torque = self.torque if np.isfinite(self.torque).all() else self.effort
            finite = lambda a: None if a is None or np.isnan(a).all() else a   # noqa: E731
            estimate = self.strain_estimate
            self._metrics = step_metrics(
                self.t, self.position, self.q_ref, torque, finite(self.strain),
                strain_estimate=None if np.isnan(estimate).any() else estimate,
                q_true=self.q_true, strain_true=self.strain_true,
                solve_times_s=self.solve_time_s,
                qp_failures=sum(v for k, v in self.status_counts.items() if k != "solved"),
                torque_limit=self.torque_limit, strain_band=self.strain_band,
                vibration_dwell_s=self.vibration_dwell_s,
                hub_range_deg=HUB_RANGE_DEG)
            self._metrics.update(self.extra_metrics)
            for key in SOURCE_METRIC_KEYS:
                self._metrics.setdefault(key, None)
            for step in self._metrics.get("steps", ()):
                for key in TRUTH_STEP_KEYS:
                    step.setdefault(key, None)
        return self._metrics

    #: Columns of :meth:`to_pandas`, the per-sample signals present in every run.
    COLUMNS = ("position", "q_ref", "torque", "effort", "strain", "strain_estimate")

    def to_pandas(self):
        """The per-sample signals as a ``pandas.DataFrame`` indexed by ``t`` (plus ``q_true`` and
        ``strain_true`` when present). Needs pandas (``pip install flexlink[pandas]``)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("RunData.to_pandas needs pandas: pip install 'flexlink[pandas]' "
                              "(or pandas itself)") from None
        columns = {name: getattr(self, name) for name in self.COLUMNS}
        for name in ("q_true", "strain_true"):
            if getattr(self, name) is not None:
                columns[name] = getattr(self, name)
        return pd.DataFrame(columns, index=pd.Index(self.t, name="t"))

    def plot(self, path: str | Path | None = None, title: str | None = None):
        """Hub angle and set-point, torque, strain (measured and estimated) over time.

        Returns the matplotlib figure; with ``path`` it is also written there (PNG, ...).
        """
        import matplotlib
        if path is not None:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
        axes[0].plot(self.t, np.degrees(self.position), lw=0.9, label="measured")
        if self.q_true is not None:
            axes[0].plot(self.t, np.degrees(self.q_true), lw=0.7, ls=":", label="true")
        axes[0].step(self.t, np.degrees(self.q_ref), "k--", lw=0.8, where="post", label="set-point")
        axes[0].set_ylabel("hub angle [deg]")
        torque = self.torque if np.isfinite(self.torque).any() else self.effort
        axes[1].plot(self.t, torque, lw=0.8)
        axes[1].set_ylabel("torque [N m]")
        axes[2].plot(self.t, self.strain, lw=0.6, alpha=0.5, label="measured")
        axes[2].plot(self.t, self.strain_estimate, lw=0.9, label="estimated")
        axes[2].set_ylabel("strain [-]")
        axes[2].set_xlabel("t [s]")
        for ax in (axes[0], axes[2]):
            ax.legend(loc="upper right", fontsize=8)
        for ax in axes:
            ax.grid(alpha=0.3)
        axes[0].set_title(title or f"{self.controller or 'run'} ({self.source})")
        fig.tight_layout()
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(path, dpi=110)
        return fig

