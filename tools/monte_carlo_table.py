"""Markdown tables of `flexlink-experiment --monte-carlo` summaries, presets side by side.

Usage (from the repository root)::

    .venv/bin/python tools/monte_carlo_table.py \\
        bench/results/monte_carlo_model_error_mpc_robust_200.json \\
        bench/results/monte_carlo_model_error_mpc_test1_200.json

Prints, per summary file and controller: the runs, the failures (diverged / oscillating) and the
spread (median, 5th-95th percentile, max, and how many runs never reached it) of rise,
overshoot, settling and vibration time (measured and noise-free); then every failure with its
draw, as the summary names it.
"""
from __future__ import annotations

import argparse
import json
import sys

#: (metric key, column title, format) of the spread table.
COLUMNS = (("rise_time_s", "rise [s]", ".3f"), ("overshoot_pct", "overshoot [%]", ".2f"),
           ("settling_time_s", "settling [s]", ".3f"),
           ("vibration_settling_time_s", "vibration, measured [s]", ".3f"),
           ("vibration_settling_time_true_s", "vibration, noise-free [s]", ".3f"))


def _spread(s: dict, fmt: str) -> str:
    if s["median"] is None:
        return f"never ({s['unmet']} runs)"
    text = (f"{s['median']:{fmt}} ({s['p05']:{fmt}}-{s['p95']:{fmt}}) "
            f"max {s['max']:{fmt}}")
    return text + (f", {s['unmet']} never" if s["unmet"] else "")


def _label(report: dict, controller: str) -> str:
    settings = report.get("mpc_settings") if controller == "mpc" else None
    return f"`{settings}`" if settings else f"`{controller}`"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("summaries", nargs="+", help="--json files of flexlink-experiment "
                    "--monte-carlo")
    args = ap.parse_args(argv)
    rows, failures = [], []
    for path in args.summaries:
        with open(path) as f:
            report = json.load(f)
        for c in ("mpc", "lq"):
            if c not in report:
                continue
            r = report[c]
            name = _label(report, c)
            done = "" if not report.get("interrupted") else " (interrupted)"
            rows.append(f"| {name} | {r['runs']}{done} | {r['failure_count']} "
                        f"({r['failed_runs']} / {r['oscillating_runs']}) | "
                        + " | ".join(_spread(r[k], fmt) for k, _, fmt in COLUMNS) + " |")
            for fl in r["failures"]:
                draw = ", ".join(f"{k} {v:+.1%}" for k, v in fl["draw"].items())
                failures.append(f"- {name} sample {fl['sample']} ({draw}): {fl['reason']}")
    print("| preset | runs | failures (diverged / oscillating) | "
          + " | ".join(title for _, title, _ in COLUMNS) + " |")
    print("|" + "---|" * (3 + len(COLUMNS)))
    print("\n".join(rows))
    print()
    print("\n".join(failures) if failures else "No failures.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
