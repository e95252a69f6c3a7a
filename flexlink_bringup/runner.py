"""``run_system(description)``: start a flexlink system from Python, as ``flexlink-bringup`` does.

One run (plant, estimator, controller, scenario, recorder), or with ``experiment`` the sequence
of identification experiments, one run each. For the whole call SIGINT and SIGTERM are caught
here: the running experiment stops (plant first: torque zero), no further one starts, and the
result's exit status is 130 / 143. How each run ended is written to its run folder, its bag and
its report (:mod:`flexlink_bringup.run_status`); a run that failed while starting gets no report
(there is nothing to evaluate), only its ``status.json`` naming the node and its message.

Example::

    >>> from flexlink_bringup.runner import run_system                  # doctest: +SKIP
    >>> from flexlink_bringup.system import SystemDescription
    >>> result = run_system(SystemDescription(controller="lq", lockstep=True, record="out"))
    >>> result.exit_status, result.status.state, result.run_dir
"""
from __future__ import annotations

import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from flexlink_plant.deadline_budget import DEADLINE_EXIT

from .launch import commands_for, dry_run_lines, run_composed_nodes, supervise
from .node_roles import role
from .planner import horizon_warning, plan_nodes, unknown_shared_keys, wiring_conflicts
from .run_status import RunStatus, mark_bag
from .supervisor import SupervisedRun
from .system import SystemDescription

__all__ = ["RunResult", "run_system", "status_of"]

#: Exit status of a description refused before anything started.
USAGE_EXIT = 2


@dataclass
class RunResult:
    """What :func:`run_system` did.

    Attributes
    ----------
    exit_status : int
        0 finished, 1 failed or invalid, 2 refused before starting, 130 / 143 interrupted.
    status : RunStatus or None
        How the (last) run ended; None if nothing was started.
    run_dir : Path or None
        The run folder (``record``), with ``status.json``, ``bag/`` (or one bag per experiment)
        and ``report/``.
    message : str
        Why it was refused, when ``exit_status`` is 2.
    runs : list of RunStatus
        Each experiment's status (a single run: one entry).
    report : list of Path
        The report files written.
    """

    exit_status: int
    status: RunStatus | None = None
    run_dir: Path | None = None
    message: str = ""
    runs: list = field(default_factory=list)
    report: list = field(default_factory=list)


def status_of(run: SupervisedRun, system_info: dict) -> RunStatus:
    """The :class:`RunStatus` of one supervised run."""
    if run.reason == "finished" and run.ok:
        return RunStatus("finished", "", 0, system_info)
    if run.reason == "interrupted":
        return RunStatus("interrupted", run.message, run.exit_status, system_info)
    # A plant that stopped on its deadline budget makes the run invalid, whichever exit the
    # supervisor saw first (the scenario may end in the same poll).
    out_of_budget = [n for n, c in run.exit_codes.items()
                     if c == DEADLINE_EXIT and role(n).kind == "plant"]
    if out_of_budget:
        name = out_of_budget[0]
        reason = (run.message if run.first_exit and run.first_exit[0] == name else
                  f"{name} exited with code {DEADLINE_EXIT}: the loop did not keep up "
                  f"(its deadline budget; its message is above and on its diagnostics)")
        return RunStatus("invalid", reason, 1, system_info)
    reason = run.message or f"stopped ({run.reason}); failed: {', '.join(run.failed)}"
    if run.failed and run.message:
        reason += f" (failed: {', '.join(run.failed)})"
    return RunStatus("failed", reason, 1, system_info)


@contextmanager
def _stop_signals():
    """SIGINT / SIGTERM into a list for as long as the command runs (main thread only)."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received          # signals go to the main thread; nothing to catch here
        return
    previous = {s: signal.signal(s, lambda signum, _f: received.append(signum))
                for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _checked_commands(nodes: list, system: SystemDescription, params_files: list):
    """The planned nodes' commands, or the refusal (a :class:`RunResult`, exit 2): a
    ``--params`` file that sets what the bring-up wires, an unreadable one, a missing node."""
    try:
        conflicts = wiring_conflicts(nodes, params_files, system.namespace)
        unknown = unknown_shared_keys(nodes, params_files)
        commands = commands_for(nodes, system, params_files)
    except (OSError, ValueError) as exc:
        return RunResult(USAGE_EXIT, message=str(exc))
    if unknown:
        return RunResult(USAGE_EXIT, message=(
            "--params: unknown parameter(s) in a section for every node (a typo would silently "
            "leave the default in force):\n  " + "\n  ".join(unknown)))
    if conflicts:
        return RunResult(USAGE_EXIT, message=(
            "--params conflicts with the bring-up's own settings (from --scenario, --lockstep, "
            "--rate, --controller, --experiment, ...); remove these keys from the file or "
            "change the option:\n  " + "\n  ".join(conflicts)))
    return commands


def _say(out: TextIO, text: str, error: bool = False) -> None:
    print(text, file=sys.stderr if error else out, flush=True)


def run_system(system: SystemDescription, dry_run: bool = False,
               out: TextIO | None = None) -> RunResult:
    """Start the system ``system`` describes, wait for the end of its run, stop it in order.

    Parameters
    ----------
    system : SystemDescription
    dry_run : bool
        Print the commands instead of starting anything.
    out : text stream
        Where the bring-up's own lines go (default stdout); the nodes' output is on stdout.

    Returns
    -------
    RunResult
        Never raises on a node failure or an interruption (they are in the result).
    """
    out = out or sys.stdout
    problem = system.problem()
    if problem:
        return RunResult(USAGE_EXIT, message=problem)
    try:
        params_files = system.params_files()
    except FileNotFoundError as exc:
        return RunResult(USAGE_EXIT, message=str(exc))
    if system.experiment:
        return _run_experiments(system, params_files, dry_run, out)
    from flexlink_control.scenarios import get_scenario
    try:
        scenario = get_scenario(system.scenario)
    except (ValueError, OSError) as exc:
        return RunResult(USAGE_EXIT, message=str(exc))
    if Path(system.scenario).suffix in (".yaml", ".yml", ".json"):
        system.scenario = str(Path(system.scenario).resolve())
    run_dir = bag = None
    if system.record:
        run_dir = Path(system.record) / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario.name}"
        bag = run_dir / "bag"
    nodes = plan_nodes(system, scenario, bag)
    commands = _checked_commands(nodes, system, params_files)
    if isinstance(commands, RunResult):
        return commands
    restart = (f", restart policy restart (at most {system.max_restarts} per node)"
               if system.restart_policy == "restart" else "")
    _say(out, f"[bringup] scenario {scenario.name!r} ({scenario.duration_s:g} s), plant "
              f"{system.plant}, controller {system.controller}, estimator {system.estimator}"
              f"{', lock-step' if system.lockstep else ''}{restart}; params: "
              f"{', '.join(map(str, params_files)) or 'node defaults'}")
    warning = horizon_warning(system, scenario)
    if warning:
        _say(out, f"[bringup] warning: {warning}", error=True)
    if dry_run:
        for line in dry_run_lines(nodes, commands, system):
            _say(out, line)
        return RunResult(0)
    info = {"scenario": scenario.name, "controller": system.controller,
            "estimator": system.estimator, "plant": system.plant}
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=False)
    with _stop_signals() as received:
        if system.composed:
            code = run_composed_nodes(nodes, system, params_files, stop_signals=received)
            status, started = _composed_status(code, received, info), True
        else:
            run = supervise(nodes, commands, system, stop_signals=received)
            status, started = status_of(run, info), run.started
        result = _record(status, started, run_dir, bag, system, out)
        if received and status.state != "interrupted":
            # A signal while the report was written: the run itself had ended.
            result.exit_status = 128 + received[0]
    return result


def _composed_status(code: int, received: list, info: dict) -> RunStatus:
    """How a ``composed`` run ended: interrupted if a signal stopped it (its exit code is then
    0, an orderly stop), invalid if the plant ran out of its deadline budget (code 3, the
    largest of the nodes' codes: the scenario's 0 cannot hide it), else finished or failed."""
    if received:
        sig = signal.Signals(received[0]).name
        return RunStatus("interrupted", f"interrupted by {sig}", 128 + received[0], info)
    if code == 0:
        return RunStatus("finished", "", 0, info)
    if code == DEADLINE_EXIT:
        return RunStatus("invalid", f"a node exited with code {DEADLINE_EXIT}: the loop did not "
                         "keep up (the plant's deadline budget; its message is above and on its "
                         "diagnostics)", 1, info)
    return RunStatus("failed", f"composed run exited with code {code}", 1, info)


def _record(status: RunStatus, started: bool, run_dir: Path | None, bag: Path | None,
            system: SystemDescription, out: TextIO) -> RunResult:
    """Write the status into the run folder and the bag, the report if there is a run to
    evaluate, and say how it ended."""
    result = RunResult(status.exit_status, status, run_dir, runs=[status])
    if run_dir is not None:
        status.write(run_dir)
    if bag is not None:
        _say(out, f"[bringup] bag: {bag}")
        marked = mark_bag(bag, status)
        if not started:
            _say(out, f"[bringup] the system did not start; no report ({status.reason})",
                 error=True)
        elif system.report:
            if not marked:
                _say(out, f"[bringup] no complete bag at {bag}, no report", error=True)
                result.exit_status = result.exit_status or 1
            else:
                result.report = _write_report(bag, run_dir / "report", out)
                if not result.report:
                    result.exit_status = result.exit_status or 1
    _say(out, f"[bringup] {status.headline()}", error=not status.valid)
    return result


def _write_report(bag: Path, report_dir: Path, out: TextIO) -> list:
    from .report_cli import make_report
    try:
        files = make_report(bag, report_dir)
    except Exception as exc:  # the run is recorded; say why the report is missing
        _say(out, f"[bringup] report failed: {type(exc).__name__}: {exc}", error=True)
        return []
    _say(out, f"[bringup] report: {report_dir} ({', '.join(p.name for p in files)})")
    return files


def _run_experiments(system: SystemDescription, params_files: list, dry_run: bool,
                     out: TextIO) -> RunResult:
    """The experiment sequence: one supervised run each, stopped at the first that does not
    finish (a failure or a signal: no further experiment starts)."""
    from flexlink_sim.identification import experiments_from

    from .experiment_runs import check_experiment_options, plan_experiment_nodes
    try:
        experiments = experiments_from(system.experiment)
    except ValueError as exc:
        return RunResult(USAGE_EXIT, message=f"--experiment: {exc}")
    problem = check_experiment_options(system, experiments)
    if problem:
        return RunResult(USAGE_EXIT, message=problem)
    base = (Path(system.record) / f"{time.strftime('%Y%m%d-%H%M%S')}-experiment-"
            f"{Path(system.experiment).stem}" if system.record else None)
    plans = []
    for i, exp in enumerate(experiments):
        bag = base / f"{i:02d}-{exp.kind}" if base is not None else None
        nodes = plan_experiment_nodes(system, exp, bag)
        commands = _checked_commands(nodes, system, params_files)
        if isinstance(commands, RunResult):
            return commands
        plans.append((exp, bag, nodes, commands))
    if dry_run:
        for exp, _, nodes, commands in plans:
            _say(out, f"# {exp.kind} at {exp.q_op_deg:g} deg, {exp.duration_s:g} s")
            for line in dry_run_lines(nodes, commands, system):
                _say(out, line)
        return RunResult(0)
    if base is not None:
        base.mkdir(parents=True, exist_ok=False)
    result = RunResult(0, run_dir=base)
    with _stop_signals() as received:
        for i, (exp, bag, nodes, commands) in enumerate(plans):
            if received:
                break
            info = {"scenario": f"experiment {i:02d}-{exp.kind}", "controller": "excitation",
                    "estimator": "", "plant": system.plant}
            _say(out, f"[bringup] experiment {i + 1}/{len(plans)}: {exp.kind} at "
                      f"{exp.q_op_deg:g} deg for {exp.duration_s:g} s, plant {system.plant}"
                      f"{', lock-step' if system.lockstep else ''}")
            run = supervise(nodes, commands, system, stop_signals=received)
            status = status_of(run, info)
            result.runs.append(status)
            result.status = status
            if bag is not None:
                _say(out, f"[bringup] bag: {bag}")
                mark_bag(bag, status)
            if not status.valid:
                break
        skipped = len(plans) - len(result.runs)
        if received:
            sig = signal.Signals(received[0]).name
            result.exit_status = 128 + received[0]
            if result.status is None or result.status.valid:
                result.status = RunStatus("interrupted", f"interrupted by {sig} between "
                                          "experiments", result.exit_status)
        elif result.status is not None and not result.status.valid:
            result.exit_status = result.status.exit_status
        if base is not None and result.status is not None:
            summary = RunStatus(result.status.state, result.status.reason, result.exit_status,
                                {"experiment": str(system.experiment), "plant": system.plant,
                                 "experiments_run": str(len(result.runs)),
                                 "experiments_not_run": str(skipped)})
            summary.write(base)
        if result.status is not None and not result.status.valid:
            _say(out, f"[bringup] {result.status.headline()}; {skipped} later experiment(s) "
                      "not run", error=True)
    return result
