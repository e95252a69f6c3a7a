"""Many offline closed loops at once: on a local process pool or a Dask distributed cluster.

A sweep is a list of :class:`RunSpec` (scenario, controller, link parameters, controller
settings, seed); each runs :func:`flexlink_sim.experiment.run_closed_loop` in a worker process
and comes back as a :class:`RunOutcome` (its metrics and a digest of its trajectories). Every
random choice (the sampled parameters, the sensor-noise seed) is made in the caller before the
runs are handed out, and a run is a deterministic function of its spec, so the outcome does not
depend on which engine ran it, on how many workers it had or on the order they finished: the
results are identical, bit for bit (tested).

Engines: ``scheduler=None`` runs on a local ``concurrent.futures.ProcessPoolExecutor``;
``scheduler="tcp://host:8786"`` (or a ``distributed.Client``) runs on a Dask cluster.

Monte Carlo robustness: :func:`load_uncertainty` reads relative intervals per link parameter,
:func:`sample_parameters` draws links from them with a seed, :func:`summarize` condenses the
outcomes.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import itertools
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import yaml

from flexlink_model import LinkParameters, ParameterError

__all__ = ["RunSpec", "RunOutcome", "SweepResult", "run_spec", "run_sweep", "read_mapping", "load_uncertainty",
           "sample_parameters", "corner_parameters", "relative_change", "relative_link", "summarize",
           "run_failure", "TIMING_METRICS"]

#: Metrics that measure the computer, not the loop: they differ from run to run and are left out
#: of the comparison of engines (and reported apart).
TIMING_METRICS = ("wall_time_s", "solve_time_us_median", "solve_time_us_p99")


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run, fully determined by its fields (picklable, so it can travel).

    Attributes
    ----------
    scenario : Scenario
    controller : str
        A key of :data:`flexlink_control.construction.CONTROLLERS`.
    link : dict
        Link parameters of the plant, the simulated rig (``LinkParameters.to_dict()``).
    model_link : dict or None
        Link parameters of the observer's and controller's model; None: the plant's ``link``
        (no model error). A Monte Carlo draws ``link`` and keeps this one fixed.
    settings : str or dict or None
        The controller's settings: a preset name / path, or a settings mapping (``to_dict()``);
        None: the scenario's for that controller, else its default.
    seed : int
        Seed of the rig's sensor noise.
    duration_s : float or None
        Override of the scenario's duration.
    tag : dict
        Free labels carried to the outcome (sample index, weights tried ...).
    """

    scenario: Any
    controller: str = "mpc"
    link: Mapping[str, Any] = field(default_factory=lambda: LinkParameters().to_dict())
    settings: Any = None
    seed: int = 0
    duration_s: float | None = None
    tag: Mapping[str, Any] = field(default_factory=dict)
    model_link: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class RunOutcome:
    """What comes back from one run: its metrics, a digest of its recorded signals, or the error
    that stopped it (a run that diverges is a result of the sweep, not a crash of it)."""

    index: int
    metrics: dict[str, Any]
    digest: str
    error: str | None
    tag: Mapping[str, Any]

    def comparable(self) -> tuple:
        """Everything that must not depend on the engine (timing metrics left out)."""
        return (self.index, self.digest, self.error,
                tuple(sorted((k, v) for k, v in self.metrics.items() if k not in TIMING_METRICS)))


@dataclass
class SweepResult:
    outcomes: list[RunOutcome]
    wall_time_s: float
    engine: str

    @property
    def runs_per_second(self) -> float:
        return len(self.outcomes) / self.wall_time_s if self.wall_time_s > 0 else math.inf


def run_spec(spec: RunSpec, index: int = 0) -> RunOutcome:
    """Run one spec (in whatever process calls it) and condense it to a :class:`RunOutcome`."""
    from flexlink_model import FlexibleLinkModel

    from .experiment import run_closed_loop
    from .rig import RigConfig, SimulationDiverged
    try:
        model = FlexibleLinkModel(LinkParameters.from_dict(spec.link))
        controller_model = (None if spec.model_link is None
                            else FlexibleLinkModel(LinkParameters.from_dict(spec.model_link)))
        res = run_closed_loop(spec.scenario, spec.controller, model=model,
                              controller_model=controller_model, settings=spec.settings,
                              rig_config=RigConfig(seed=int(spec.seed)), duration_s=spec.duration_s)
    except (SimulationDiverged, ParameterError, ValueError, FloatingPointError) as exc:
        return RunOutcome(index, {}, "", f"{type(exc).__name__}: {exc}", dict(spec.tag))
    h = hashlib.sha256()
    for arr in (res.q_true, res.torque, res.strain_true, res.strain):
        h.update(np.ascontiguousarray(arr).tobytes())
    metrics = {k: (float(v) if isinstance(v, (np.floating, float)) else v)
               for k, v in res.metrics.items()}
    return RunOutcome(index, metrics, h.hexdigest(), None, dict(spec.tag))


def _indexed(args):
    index, spec = args
    return run_spec(spec, index)


def _progress_bar(total: int, enabled: bool, label: str):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=label, unit="run", file=sys.stderr, leave=False)


def _leave_sigint_to_parent() -> None:
    """Pool workers ignore SIGINT: a terminal's Ctrl-C reaches the whole process group, and the
    parent alone decides (it stops submitting and keeps what completed)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


#: How long an interrupted local sweep waits for its pool's manager thread to end (it ends as
#: soon as it sees the terminated workers: milliseconds).
MANAGER_JOIN_TIMEOUT_S = 10.0


def run_sweep(specs: Sequence[RunSpec], *, scheduler: Any = None, workers: int | None = None,
              progress: bool = True, label: str = "sweep",
              on_outcome: Callable[[RunOutcome], None] | None = None) -> SweepResult:
    """Run every spec and return the outcomes in the order of ``specs``.

    Parameters
    ----------
    specs : sequence of RunSpec
    scheduler : str or distributed.Client, optional
        None: a local process pool. A string: the address of a Dask scheduler
        (``tcp://host:8786``); a ``distributed.Client``: that client.
    workers : int, optional
        Processes of the local pool (default: the CPU count). Refused with ``scheduler``: the
        cluster decides its own workers.
    progress : bool
        A tqdm progress bar on stderr.
    """
    specs = list(specs)
    if not specs:
        raise ValueError("run_sweep: no runs given (specs is empty)")
    for i, s in enumerate(specs):
        if not isinstance(s, RunSpec):
            raise TypeError(f"run_sweep: specs[{i}] is a {type(s).__name__}, expected a RunSpec")
    if workers is not None:
        if scheduler is not None:
            raise ValueError("run_sweep: workers applies to the local pool only; a Dask cluster "
                             "sets its own workers (leave workers unset with a scheduler)")
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"run_sweep: workers must be an integer >= 1, got {workers!r}")
    outcomes: list[RunOutcome | None] = [None] * len(specs)
    bar = _progress_bar(len(specs), progress, label)
    t0 = time.perf_counter()

    def collect(outcome: RunOutcome) -> None:
        outcomes[outcome.index] = outcome
        if bar is not None:
            bar.update(1)
        if on_outcome is not None:
            on_outcome(outcome)

    try:
        if scheduler is None:
            engine = "local"
            n = workers or min(len(specs), os.cpu_count() or 1)
            with concurrent.futures.ProcessPoolExecutor(max_workers=n,
                                                        initializer=_leave_sigint_to_parent) as pool:
                futures = [pool.submit(_indexed, (i, s)) for i, s in enumerate(specs)]
                try:
                    for fut in concurrent.futures.as_completed(futures):
                        collect(fut.result())
                except KeyboardInterrupt:   # Ctrl-C: run nothing more; the caller keeps
                    # what on_outcome got. The runs under way are dropped too: a worker would
                    # otherwise go on with the calls already queued to it and hold the exit.
                    manager = getattr(pool, "_executor_manager_thread", None)
                    for worker in list((getattr(pool, "_processes", None) or {}).values()):
                        worker.terminate()
                    pool.shutdown(wait=False, cancel_futures=True)
                    # With its workers gone the pool's manager thread ends at once; it is waited
                    # for (bounded). Left running, it closed its wake-up pipe while the
                    # interpreter's exit hook wrote to it, and the user's Ctrl-C ended in
                    # "OSError: [Errno 9] Bad file descriptor" (a race in concurrent.futures).
                    if manager is not None:
                        manager.join(MANAGER_JOIN_TIMEOUT_S)
                    raise
        else:
            from distributed import Client, as_completed
            engine = "dask"
            client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
            try:
                futures = client.map(_indexed, list(enumerate(specs)), pure=False)
                for fut in as_completed(futures):
                    collect(fut.result())
            finally:
                if client is not scheduler:
                    client.close()
    finally:
        if bar is not None:
            bar.close()
    return SweepResult([o for o in outcomes if o is not None], time.perf_counter() - t0, engine)


# -- Monte Carlo over an uncertainty set ---------------------------------------------------------
def _uncertain_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(LinkParameters)
            if f.type in ("float", float) and f.name not in ("young_modulus",)]


def read_mapping(source: str | Path | Mapping[str, Any], key: str,
                 contents: str) -> tuple[str, Mapping[str, Any]]:
    """``(where, mapping)`` of a settings file (YAML path) or a mapping given as it is.

    A mapping whose only key is ``key`` is unwrapped. ``where`` names the source for messages.

    Raises
    ------
    ValueError
        If the file cannot be read or is not YAML, or the result is not a non-empty mapping
        (the message says it should be one of ``contents``).
    """
    where = str(source) if isinstance(source, (str, Path)) else key
    if isinstance(source, (str, Path)):
        try:
            data = yaml.safe_load(Path(source).read_text())
        except OSError as exc:
            raise ValueError(f"cannot read {key} file {source}: {exc.strerror}") from exc
        except yaml.YAMLError as exc:
            raise ValueError(f"{source}: not valid YAML: {exc}") from exc
    else:
        data = source
    if isinstance(data, Mapping) and set(data) == {key}:
        data = data[key]
    if not isinstance(data, Mapping) or not data:
        raise ValueError(f"{where}: expected a non-empty mapping of {contents}")
    return where, data


def load_uncertainty(source: str | Path | Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    """Relative intervals per link parameter, from a YAML file or a mapping::

        uncertainty:                      # optional top-level key
          flexural_stiffness: [-0.05, 0.05]   # -5 % .. +5 % of the nominal value
          rayleigh_alpha: 0.2                 # shorthand for [-0.2, 0.2]

    Each bound is a fraction of the nominal value, low >= -0.9 (a parameter keeps its sign),
    low <= high <= 10. ``young_modulus`` is not listed: it follows ``flexural_stiffness`` (the
    section fixes their ratio). A parameter whose nominal value is 0 stays 0.
    """
    where, data = read_mapping(source, "uncertainty",
                               "link parameter names to relative intervals [low, high]")
    allowed = _uncertain_fields()
    out = {}
    for name, value in data.items():
        if name not in allowed:
            raise ValueError(f"{where}: {name!r} is not an uncertain link parameter; allowed: "
                             f"{allowed}")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            lo, hi = -abs(float(value)), abs(float(value))
        elif (isinstance(value, Sequence) and not isinstance(value, str) and len(value) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            lo, hi = float(value[0]), float(value[1])
        else:
            raise ValueError(f"{where}: {name}: expected [low, high] (fractions of the nominal "
                             f"value) or one number h for [-h, h], got {value!r}")
        if not (math.isfinite(lo) and math.isfinite(hi) and -0.9 <= lo <= hi <= 10.0):
            raise ValueError(f"{where}: {name}: interval [{lo}, {hi}] is not allowed: "
                             f"-0.9 <= low <= high <= 10")
        out[name] = (lo, hi)
    return out


def corner_parameters(nominal: LinkParameters,
                      uncertainty: Mapping[str, tuple[float, float]]) -> list[LinkParameters]:
    """The 2^k corners of the relative intervals around ``nominal`` (k uncertain parameters),
    in a fixed order (the last parameter, sorted by name, changes fastest)."""
    names = sorted(uncertainty)
    out = []
    for corner in itertools.product(*(uncertainty[name] for name in names)):
        out.append(relative_link(nominal, dict(zip(names, corner))))
    return out


def relative_change(nominal: LinkParameters, link: LinkParameters,
                    names: Sequence[str]) -> dict[str, float]:
    """``link``'s relative difference from ``nominal`` per parameter of ``names`` (a draw's name)."""
    a, b = nominal.to_dict(), link.to_dict()
    return {n: (b[n] / a[n] - 1.0 if a[n] else 0.0) for n in names}


def relative_link(nominal: LinkParameters, relative: Mapping[str, float]) -> LinkParameters:
    """``nominal`` with each parameter of ``relative`` changed by that fraction (E follows EJ:
    the section is unchanged)."""
    base = nominal.to_dict()
    changes = {name: base[name] * (1.0 + r) for name, r in relative.items()}
    if "flexural_stiffness" in changes:
        changes["young_modulus"] = (base["young_modulus"] * changes["flexural_stiffness"]
                                    / base["flexural_stiffness"])
    return nominal.replace(**changes)


def sample_parameters(nominal: LinkParameters, uncertainty: Mapping[str, tuple[float, float]],
                      n: int, seed: int = 0) -> list[LinkParameters]:
    """``n`` links drawn uniformly from the relative intervals around ``nominal`` (seeded).

    Raises
    ------
    ParameterError
        A drawn link is invalid (e.g. Coulomb friction reaching the torque limit): the interval
        is too wide for the nominal link.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"sample_parameters: n must be an integer >= 1, got {n!r}")
    rng = np.random.default_rng(seed)
    names = sorted(uncertainty)
    base = nominal.to_dict()
    out = []
    for _ in range(n):
        draw = rng.uniform(0.0, 1.0, len(names))
        changes = {}
        for u, name in zip(draw, names):
            lo, hi = uncertainty[name]
            changes[name] = base[name] * (1.0 + lo + (hi - lo) * u)
        if "flexural_stiffness" in changes:
            changes["young_modulus"] = (base["young_modulus"] * changes["flexural_stiffness"]
                                        / base["flexural_stiffness"])
        out.append(nominal.replace(**changes))
    return out


def run_failure(outcome: RunOutcome) -> str | None:
    """Why a run failed (it diverged or stopped with an error, or it ends in a sustained
    oscillation: an instability the torque limits hold to a limit cycle), or None."""
    if outcome.error is not None:
        return outcome.error
    if outcome.metrics.get("oscillating"):
        m = outcome.metrics
        return (f"sustained oscillation at {m['oscillation_frequency_hz']:.1f} Hz, torque "
                f"+-{m['oscillation_torque_amplitude_nm']:.2g} N m")
    return None


def summarize(outcomes: Sequence[RunOutcome], keys: Sequence[str] = (
        "rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_deg",
        "steady_state_error_true_deg", "vibration_settling_time_s",
        "vibration_settling_time_true_s", "qp_failures", "peak_torque_nm")) -> dict[str, Any]:
    """Spread (min, 5th percentile, median, 95th percentile, max) of each metric over the runs
    that finished, and how many did not (a metric that is None, e.g. never settled, counts in
    ``unmet``). ``failures`` lists every run that diverged or oscillates (`run_failure`) with
    its tag (the draw), and counts them in ``failure_count``."""
    done = [o for o in outcomes if o.error is None]
    failures = [{**dict(o.tag), "reason": run_failure(o)} for o in outcomes if run_failure(o)]
    out: dict[str, Any] = {"runs": len(outcomes), "failed_runs": len(outcomes) - len(done),
                           "errors": sorted({o.error for o in outcomes if o.error}),
                           "oscillating_runs": sum(bool(o.metrics.get("oscillating"))
                                                   for o in done),
                           "failure_count": len(failures), "failures": failures}
    for key in keys:
        vals = [o.metrics.get(key) for o in done]
        nums = [float(v) for v in vals if isinstance(v, (int, float)) and math.isfinite(v)]
        out[key] = {"min": min(nums) if nums else None,
                    "p05": float(np.percentile(nums, 5)) if nums else None,
                    "median": float(np.median(nums)) if nums else None,
                    "p95": float(np.percentile(nums, 95)) if nums else None,
                    "max": max(nums) if nums else None, "unmet": len(vals) - len(nums)}
    return out
