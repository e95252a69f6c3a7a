#!/usr/bin/env python3
"""Start-up cost of each flexlink executable: CPU seconds and wall seconds of a fresh process.

Every system test, and every bring-up, starts several node processes; each pays its imports
(rclpy, numpy, scipy, numba and the kernels' cache, the model, the message types) before it does
any work. This bench runs, per executable, a fresh interpreter that

- ``import``: imports the module that holds the executable's ``main`` and exits;
- ``help``: runs the executable with ``--help``: imports, ``rclpy.init`` (discovery off), builds
  the node up to its ``declare_parameters`` call, prints the parameters and exits 0 (for the
  commands, ``flexlink-bringup``, argparse's help): the start-up without the peers a node waits
  for before it says it is ready.

CPU is the child's user + system time (``getrusage(RUSAGE_CHILDREN)`` around one
``subprocess.run``), wall the time to its exit. A floor is measured in the same run: ``python
-c pass`` and ``import rclpy.node`` (what any rclpy node pays).

``--baseline-tree DIR`` measures a second source tree (for example ``git archive main | tar -x
-C DIR``) in the same run, interleaved with this one, run by run, in a random order per round, so
both see the same machine load; the report gives the ratio of the medians. Both trees run
with ``PYTHONPATH=<tree>`` from a neutral directory, in this venv. ``--baseline-env KEY=VALUE``
instead measures this tree twice the same way: with ``KEY`` unset ("baseline") and set
("this"), e.g. ``OPENBLAS_NUM_THREADS=1``, which ``flexlink-bringup`` gives its children.

Example
-------
    .venv/bin/python bench/bench_node_startup.py --runs 7
    .venv/bin/python bench/bench_node_startup.py --runs 7 --baseline-tree /tmp/main-tree \\
        --json bench/results/node_startup.json
    .venv/bin/python bench/bench_node_startup.py --runs 9 --baseline-env OPENBLAS_NUM_THREADS=1 \\
        --json bench/results/node_startup_single_threaded_blas.json
    .venv/bin/python bench/bench_node_startup.py --runs 9 --modes loop \\
        --baseline-env FLEXLINK_KERNELS=jit --json bench/results/node_startup_kernels_ahead_of_time.json
"""
from __future__ import annotations

import argparse
import json
import os
import random
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import bench_env, emit_json, machine_info, summarize  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

#: executable -> "module:function" (the node-role table's entry points plus the bring-up command).
EXECUTABLES = {
    "sim_node": "flexlink_ros.sim_node:main",
    "estimator_node": "flexlink_ros.estimator_node:main",
    "mpc_node": "flexlink_ros.mpc_node:main",
    "lq_node": "flexlink_ros.lq_node:main",
    "scenario_node": "flexlink_bringup.scenario_node:main",
    "recorder_node": "flexlink_bringup.recorder_node:main",
    "description_node": "flexlink_bringup.description_node:main",
    "flexlink-bringup": "flexlink_bringup.bringup:main",
}
FLOORS = {"python": "pass", "rclpy.node": "import rclpy.node"}
#: The ``loop`` mode's case: the loop nodes' parts, built and run for their first samples.
LOOP = ("import flexlink; flexlink.simulate('test1', controller='mpc', estimator='kalman', "
        "duration_s=0.6, progress=False)")


def _code(target: str, mode: str) -> str:
    module, function = target.split(":")
    if mode == "import":
        return f"import {module}"
    return (f"import sys; sys.argv = ['{module}', '--help']; from {module} import {function}; "
            f"sys.exit({function}())")


def _run_once(code: str, tree: Path, env: dict, cwd: str) -> tuple[float, float]:
    """One fresh interpreter running ``code`` with ``tree`` first on the path: (cpu s, wall s)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-c", code], cwd=cwd, env={**env, "PYTHONPATH": str(tree)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if result.returncode != 0:
        raise RuntimeError(f"{code!r} in {tree} exited {result.returncode}: {result.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, wall


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=7, help="fresh processes per case and tree (>= 5)")
    parser.add_argument("--modes", nargs="+", choices=("import", "help", "loop"),
                        default=["import", "help"])
    parser.add_argument("--executables", nargs="+", choices=sorted(EXECUTABLES), default=list(EXECUTABLES))
    parser.add_argument("--baseline-tree", type=Path, help="a second source tree to measure alongside")
    parser.add_argument("--baseline-env", metavar="KEY=VALUE",
                        help="measure this tree with KEY set (this) and unset (baseline)")
    parser.add_argument("--json", type=Path, help="also write the results to this file")
    args = parser.parse_args(argv)
    if args.runs < 5:
        parser.error(f"--runs {args.runs}: a median needs at least 5 runs")
    env = bench_env()
    trees = {"this": ROOT}
    envs = {"this": env}
    if args.baseline_tree is not None and args.baseline_env is not None:
        parser.error("--baseline-tree and --baseline-env: one baseline at a time")
    if args.baseline_tree is not None:
        if not (args.baseline_tree / "flexlink_ros" / "__init__.py").is_file():
            parser.error(f"--baseline-tree {args.baseline_tree}: no flexlink source tree there")
        trees["baseline"], envs["baseline"] = args.baseline_tree.resolve(), env
    if args.baseline_env is not None:
        key, sep, value = args.baseline_env.partition("=")
        if not sep or not key:
            parser.error(f"--baseline-env {args.baseline_env!r}: expected KEY=VALUE")
        without = {k: v for k, v in env.items() if k != key}
        trees["baseline"], envs = ROOT, {"this": {**without, key: value}, "baseline": without}

    cases = {f"floor:{name}": code for name, code in FLOORS.items()}
    for mode in args.modes:
        if mode == "loop":
            cases["loop:sim+kalman+mpc"] = LOOP
            continue
        for exe in args.executables:
            cases[f"{mode}:{exe}"] = _code(EXECUTABLES[exe], mode)
    samples = {(case, tree): ([], []) for case in cases for tree in trees}
    rng = random.Random(31)
    info = machine_info()
    with tempfile.TemporaryDirectory() as cwd:
        for _ in range(args.runs):
            order = [(case, tree) for case in cases for tree in trees]
            rng.shuffle(order)
            for case, tree in order:
                if case.startswith("floor:") and tree != "this" and args.baseline_env is None:
                    continue  # the floor does not depend on the tree (it may on the environment)
                cpu, wall = _run_once(cases[case], trees[tree], envs[tree], cwd)
                samples[case, tree][0].append(cpu)
                samples[case, tree][1].append(wall)

    rows = []
    for case in cases:
        for tree in trees:
            cpu, wall = samples[case, tree]
            if not cpu:
                continue
            row = {"case": case, "tree": tree, **summarize(cpu, prefix="cpu_s_"),
                   **summarize(wall, prefix="wall_s_")}
            rows.append(row)
            print(f"{case:28s} {tree:8s} cpu p50 {row['cpu_s_p50']:.3f} p90 {row['cpu_s_p90']:.3f}  "
                  f"wall p50 {row['wall_s_p50']:.3f} p90 {row['wall_s_p90']:.3f}", file=sys.stderr)
    ratios = {}
    if "baseline" in trees:
        by = {(r["case"], r["tree"]): r for r in rows}
        for case in cases:
            if (case, "baseline") in by:
                ratios[case] = {key: by[case, "this"][f"{key}_p50"] / by[case, "baseline"][f"{key}_p50"]
                                for key in ("cpu_s", "wall_s")}
                print(f"{case:28s} this/baseline cpu {ratios[case]['cpu_s']:.2f} "
                      f"wall {ratios[case]['wall_s']:.2f}", file=sys.stderr)
    command = " ".join([".venv/bin/python", "bench/bench_node_startup.py", *(argv if argv is not None else sys.argv[1:])])
    result = {"bench": "node_startup", "command": command, "runs": args.runs, "machine": info,
              "load_at_end": os.getloadavg(), "trees": {k: str(v) for k, v in trees.items()},
              "baseline_env": args.baseline_env,
              "rows": rows, "ratio_p50_this_over_baseline": ratios}
    emit_json(result)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
