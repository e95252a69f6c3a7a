#!/usr/bin/env python3
"""CPU of reading a recorded run back: opening the bag, its run status, and the whole series.

What a report, a test or a notebook pays each time it opens a flexlink bag:

- ``open``: ``rosbags.rosbag2.Reader`` opened and closed (it parses ``metadata.yaml`` and, from
  the sqlite3 file, each topic's QoS, both with ruamel.yaml);
- ``status``: :func:`flexlink_bringup.run_status.read_bag_status` (PyYAML on ``metadata.yaml``);
- ``read_bag``: :func:`flexlink_bringup.bag_series.read_bag`, every sample deserialised.

Each case runs in a fresh interpreter per run, with the YAML parsers in C ("this": ruamel.yaml.clib
and PyYAML's libyaml, as ``make venv`` installs them) or with both forced to their pure-Python
parsers ("baseline": ``_ruamel_yaml`` and ``yaml._yaml`` blocked before import), interleaved in
a random order per round so both see the same load. CPU is the child's own user + system time
around the step (imports excluded), the median over ``--runs``.

The bag: ``--bag DIR``, or by default the README's main job (``flexlink-bringup --scenario test1
--lockstep``, MPC and Kalman) recorded into a temporary folder first.

Example
-------
    .venv/bin/python bench/bench_bag_read.py --runs 9 --json bench/results/bag_read_c_yaml.json
"""
from __future__ import annotations

import argparse
import json
import os
import random
import re
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import bench_env, emit_json, machine_info, summarize  # noqa: E402

_CHILD = r"""
import json, resource, sys
if sys.argv[2] == "baseline":
    sys.modules["_ruamel_yaml"] = None      # ruamel.yaml falls back to its pure parser
    sys.modules["yaml._yaml"] = None        # PyYAML has no CSafeLoader then
from rosbags.rosbag2 import Reader
from flexlink_bringup.bag_series import read_bag
from flexlink_bringup.run_status import read_bag_status
import ruamel.yaml.main, yaml
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
bag = sys.argv[1]
out = {"ruamel_c": ruamel.yaml.main.CParser is not None, "pyyaml_c": hasattr(yaml, "CSafeLoader")}
t = cpu()
with Reader(bag):
    pass
out["open"] = cpu() - t
t = cpu()
read_bag_status(bag)
out["status"] = cpu() - t
t = cpu()
read_bag(bag)
out["read_bag"] = cpu() - t
print(json.dumps(out))
"""


def _record(folder: str) -> str:
    """The README's main job, recorded into ``folder``: the bag's path."""
    bringup = os.path.join(os.path.dirname(sys.executable), "flexlink-bringup")
    out = subprocess.run([bringup, "--plant", "sim", "--controller", "mpc",
                          "--estimator", "kalman", "--scenario", "test1", "--lockstep",
                          "--no-report", "--record", folder], env=bench_env(),
                         capture_output=True, text=True, check=True).stdout
    return re.search(r"\[bringup\] bag: (\S+)", out).group(1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--bag", help="a recorded flexlink bag (default: record the main job)")
    p.add_argument("--runs", type=int, default=7, help="fresh interpreters per case")
    p.add_argument("--json", help="also write the result here")
    args = p.parse_args(argv)
    if args.runs < 1:
        p.error("--runs must be >= 1")
    with tempfile.TemporaryDirectory() as folder:
        bag = args.bag or _record(folder)
        samples = {"baseline": [], "this": []}
        for _ in range(args.runs):
            cases = list(samples)
            random.shuffle(cases)
            for case in cases:
                done = subprocess.run([sys.executable, "-c", _CHILD, bag, case], env=bench_env(),
                                      capture_output=True, text=True, check=True)
                samples[case].append(json.loads(done.stdout.strip().splitlines()[-1]))
    steps = ("open", "status", "read_bag")
    result = {"command": " ".join(["bench/bench_bag_read.py", *(argv or sys.argv[1:])]),
              "machine": machine_info(), "load_after": os.getloadavg(),
              "parsers": {case: {k: runs[0][k] for k in ("ruamel_c", "pyyaml_c")}
                          for case, runs in samples.items()},
              "cpu_s": {case: {s: summarize([r[s] for r in runs]) for s in steps}
                        for case, runs in samples.items()}}
    result["ratio_of_medians"] = {s: result["cpu_s"]["this"][s]["p50"]
                                  / result["cpu_s"]["baseline"][s]["p50"] for s in steps}
    for s in steps:
        print(f"{s:9s} baseline {result['cpu_s']['baseline'][s]['p50'] * 1e3:7.1f} ms  "
              f"this {result['cpu_s']['this'][s]['p50'] * 1e3:7.1f} ms  "
              f"ratio {result['ratio_of_medians'][s]:.2f}")
    print(f"load {os.getloadavg()[0]:.1f}; time {time.strftime('%Y-%m-%d %H:%M')}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
            f.write("\n")
    else:
        emit_json(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
