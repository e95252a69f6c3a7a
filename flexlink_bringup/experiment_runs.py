"""``flexlink-bringup --experiment NAME``: identification experiments through the rig's nodes.

Each experiment of the sequence (preset ``identify``, or a YAML file, see
:func:`flexlink_sim.identification.experiments_from`) is one run of the system: the plant (sim
or hw, with the options it has in a normal run) starting at rest at the experiment's operating
angle, ``excitation_node`` in place of the estimator and controller, and, with ``--record DIR``,
the recorder: one bag per experiment, ``DIR/<time>-experiment-<name>/<i>-<kind>``, as
``flexlink-identify-runs`` writes them offline, so ``flexlink-identify`` reads either.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from flexlink_common import topics

from .bringup import (LOOP_NODES, STOP_ORDER, NodeLaunch, _command, _common_ros_args,
                      plan_nodes, realtime_environment, supervise, wiring_conflicts)
from .node_executables import find_executable

__all__ = ["plan_experiment_nodes", "run_experiments", "check_experiment_options"]

#: Nodes of a normal run that an experiment keeps (the plant side and the recorder).
_KEPT = ("recorder_node", "udp_emulator", "sim_node", "hw_bridge_node")
#: The plant stops first (it zeroes its torque), then the node that commanded it.
_STOP_ORDER = (*STOP_ORDER[:2], "excitation_node", *STOP_ORDER[2:])
#: The excitation node is on the sample's path as a controller is.
_LOOP_NODES = (*LOOP_NODES, "excitation_node")


@dataclass(frozen=True)
class _Start:
    """What :func:`flexlink_bringup.bringup.plan_nodes` reads of a scenario."""

    initial_angle: float
    mpc_preset: str = "mpc_test1"


def check_experiment_options(args, experiments=()) -> str | None:
    """What cannot go with ``--experiment`` (a message), or None."""
    if args.plant == "hw" and not args.emulate and len(experiments) > 1:
        # The bridge zeroes the incremental encoder at the start angle of each run, wherever
        # the link is, and between two runs nobody puts the real link back at rest there.
        return (f"--experiment on the rig: {len(experiments)} experiments, but each run zeroes "
                "the encoder at its operating angle, so the link must rest there when the run "
                "starts: run one experiment per bring-up (an experiment file with one entry), "
                "the link put at rest at its q_op_deg first")
    # The parser's defaults: anything else was asked for and would be silently ignored.
    ignored = [f"--{name} {getattr(args, name)}" for name, default in
               (("scenario", "test1"), ("controller", "mpc"), ("estimator", "kalman"))
               if getattr(args, name) != default]
    if ignored:
        return (f"--experiment runs excitation_node in place of the scenario, estimator and "
                f"controller: {', '.join(ignored)} would have no effect; leave it out")
    if args.composed:
        return "--experiment runs the nodes as separate processes: run without --composed"
    if args.restart_policy == "restart":
        return ("--experiment: --restart-policy restart does not apply (an experiment has no "
                "estimator or controller to restart)")
    if args.visualize:
        return "--experiment: --visualize is not supported (the markers need an estimate)"
    return None


def plan_experiment_nodes(args, exp, bag: Path | None) -> list[NodeLaunch]:
    """The nodes of one experiment, in start order: recorder, excitation, (emulator,) plant."""
    nodes = [n for n in plan_nodes(args, _Start(math.radians(exp.q_op_deg)), bag)
             if n.name in _KEPT]
    sim_time = {"use_sim_time": True} if args.lockstep else {}
    period = {"control_period": 1.0 / args.rate} if getattr(args, "rate", None) else {}
    excitation = {"kind": exp.kind, "q_op_deg": float(exp.q_op_deg),
                  "duration": float(exp.duration_s), "f0_hz": float(exp.f0_hz),
                  "f1_hz": float(exp.f1_hz), "pulse_s": float(exp.pulse_s),
                  "amplitude": -1.0 if exp.amplitude_nm is None else float(exp.amplitude_nm),
                  "seed": int(exp.seed), **sim_time, **period}
    first_plant_side = next(i for i, n in enumerate(nodes) if n.name != "recorder_node")
    nodes.insert(first_plant_side, NodeLaunch("excitation_node", [], excitation,
                                              finishes_run=True))
    # The plant starts when the excitation node listens and the recorder has matched its
    # commands' publisher: the bag then holds every sample and every command from the first.
    for n in nodes:
        if n.name == "recorder_node":
            n.parameters["ready_topics"] = topics.TORQUE_COMMAND
    plant = nodes[-1]
    plant.parameters["start_min_subscribers"] = 1 + (bag is not None)
    plant.start_after = (("recorder_node",) if bag is not None else ()) + ("excitation_node",)
    return nodes


def run_experiments(args, experiments, name: str, params_files: list[Path]) -> int:
    """Run ``experiments`` one after the other; 0 if every one finished, else the first
    failure's status (the later ones are not run)."""
    common = _common_ros_args(args, params_files)
    realtime_env = realtime_environment(args)
    base = (Path(args.record) / f"{time.strftime('%Y%m%d-%H%M%S')}-experiment-{Path(name).stem}"
            if args.record else None)
    plans = []
    for i, exp in enumerate(experiments):
        bag = base / f"{i:02d}-{exp.kind}" if base is not None else None
        nodes = plan_experiment_nodes(args, exp, bag)
        conflicts = wiring_conflicts(nodes, params_files, args.namespace)
        if conflicts:
            print("flexlink-bringup: --params conflicts with the experiment's own settings:\n  "
                  + "\n  ".join(conflicts), file=sys.stderr)
            return 2
        try:
            commands = {n.name: _command(n, find_executable(n.name), common) for n in nodes}
        except FileNotFoundError as exc:
            print(f"flexlink-bringup: {exc}", file=sys.stderr)
            return 2
        plans.append((exp, bag, nodes, commands))
    if args.dry_run:
        for exp, _, nodes, commands in plans:
            print(f"# {exp.kind} at {exp.q_op_deg:g} deg, {exp.duration_s:g} s")
            for n in nodes:
                cmd = commands[n.name]
                if callable(cmd):
                    cmd = cmd({}, dry_run=True)
                print(" ".join(cmd))
        return 0
    if base is not None:
        base.mkdir(parents=True, exist_ok=False)
    for i, (exp, bag, nodes, commands) in enumerate(plans):
        print(f"[bringup] experiment {i + 1}/{len(plans)}: {exp.kind} at {exp.q_op_deg:g} deg "
              f"for {exp.duration_s:g} s, plant {args.plant}"
              f"{', lock-step' if args.lockstep else ''}", flush=True)
        status = supervise(nodes, commands, args.namespace, realtime_env,
                           loop_nodes=_LOOP_NODES, stop_order=_STOP_ORDER,
                           max_duration=args.timeout)
        if bag is not None:
            print(f"[bringup] bag: {bag}", flush=True)
        if status != 0:
            print(f"[bringup] experiment {exp.kind} failed (status {status}); "
                  "the later ones were not run", file=sys.stderr)
            return status
    return 0
