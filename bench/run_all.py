"""Run every benchmark once with its default settings (`make bench`).

Each benchmark prints its own settings and numbers; this only runs them in turn, so a full set
of results comes from one command. Benchmarks never pass or fail on time: a non-zero exit here
means a benchmark could not run at all.
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = [
    ["bench_model.py"],
    ["bench_mpc.py"],
    ["bench_cpu_gaps.py"],
    ["bench_transport.py"],
    ["bench_executors.py"],
    ["bench_loop.py", "--rate", "1000", "--duration", "20"],
    ["bench_loop.py", "--rate", "500", "--duration", "20"],
    ["bench_recorder.py"],
]


def main() -> int:
    failed = []
    for bench in BENCHES:
        print(f"\n=== {' '.join(bench)}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(HERE / bench[0]), *bench[1:]])
        print(f"=== {bench[0]} finished in {time.perf_counter() - t0:.0f} s (exit {rc})", flush=True)
        if rc != 0:
            failed.append(bench[0])
    if failed:
        print(f"could not run: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
