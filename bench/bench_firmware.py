"""The C reference device's cost per sample period on this CPU (``build/firmware/fl_bench``).

Builds the firmware (``make firmware``), runs ``fl_bench ROUNDS`` and prints its table: the
median and p90 [ns per call] of one SHA-256 compression (the baseline, measured in the same run,
in turns with the others) and of what the device does per period (a tick with its sample MAC,
an accepted command), per command and per hello, each as a ratio to one compression. On a
board the ratio times its compression time gives the library's cost per period. ``--json``
also writes ``bench/results/firmware.json``. It does not pass or fail.

    .venv/bin/python bench/bench_firmware.py --rounds 51 [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=51, help="timing rounds (1..1001)")
    ap.add_argument("--json", action="store_true", help="also write bench/results/firmware.json")
    args = ap.parse_args(argv)
    if not 1 <= args.rounds <= 1001:
        ap.error(f"--rounds must be in 1..1001, got {args.rounds}")
    subprocess.run(["make", "firmware"], cwd=REPO, check=True, capture_output=True)
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    out = subprocess.run([str(REPO / "build" / "firmware" / "fl_bench"), str(args.rounds)],
                         check=True, capture_output=True, text=True).stdout
    print(out, end="")
    rows = {}
    for line in out.splitlines()[1:]:
        name, median, p90, ratio = line.split()
        rows[name] = {"median_ns": float(median), "p90_ns": float(p90),
                      "ratio_to_compress": float(ratio)}
    if args.json:
        result = {"bench": "firmware", "rounds": args.rounds, "cpu": platform.processor() or
                  platform.machine(), "load_average": os.getloadavg()[0], "ops": rows}
        path = REPO / "bench" / "results" / "firmware.json"
        path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {path.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
