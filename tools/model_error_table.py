"""The issue-28 table: Test 1 with the Table I model on plants that differ from it, per preset.

Usage (from the repository root)::

    .venv/bin/python tools/model_error_table.py --json bench/results/model_error_table.json

Prints a Markdown table (settling, noise-free strain back in the +-70 mV band, true steady-state
error, oscillation) and writes every run's metrics with the command to the JSON file.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from flexlink_control.scenarios import get_scenario
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_sim.experiment import run_closed_loop
from flexlink_sim.sweeps import relative_link

PLANTS = {
    "Table I (no error)": {},
    "EJ -5 %": {"flexural_stiffness": -0.05},
    "EJ +5 %": {"flexural_stiffness": 0.05},
    "Jh -10 %": {"hub_inertia": -0.1},
    "Jh +10 %": {"hub_inertia": 0.1},
    "alpha +20 %": {"rayleigh_alpha": 0.2},
    "beta -20 %": {"rayleigh_beta": -0.2},
    "beta +20 %": {"rayleigh_beta": 0.2},
    "EJ -5 % and Jh +10 %": {"flexural_stiffness": -0.05, "hub_inertia": 0.1},
    "EJ -5 % and beta -20 %": {"flexural_stiffness": -0.05, "rayleigh_beta": -0.2},
    "EJ -4.2 %, alpha +11.5 %, beta -10.4 %, Jh +6.7 %": {
        "flexural_stiffness": -0.042, "rayleigh_alpha": 0.115, "rayleigh_beta": -0.104,
        "hub_inertia": 0.067},
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["mpc_robust", "mpc_test1"])
    parser.add_argument("--json", dest="json_path")
    args = parser.parse_args(argv)
    scenario = get_scenario("test1")
    model = FlexibleLinkModel(LinkParameters())
    rows = []
    for name, rel in PLANTS.items():
        for preset in args.presets:
            m = run_closed_loop(scenario, "mpc", model=FlexibleLinkModel(relative_link(LinkParameters(), rel)),
                                controller_model=model, settings=preset).metrics
            rows.append({"plant": name, "relative": rel, "preset": preset, **{
                k: m[k] for k in ("rise_time_s", "overshoot_pct", "settling_time_s",
                                  "vibration_settling_time_true_s", "steady_state_error_true_deg",
                                  "oscillating", "oscillation_frequency_hz",
                                  "oscillation_torque_amplitude_nm", "qp_failures")}})
            print(rows[-1], file=sys.stderr, flush=True)
    print("| plant (relative to Table I) | " + " | ".join(
        f"{p}: settling / strain in band / true sse / oscillation" for p in args.presets) + " |")
    print("|---|" + "---|" * len(args.presets))
    for name in PLANTS:
        cells = []
        for preset in args.presets:
            r = next(r for r in rows if r["plant"] == name and r["preset"] == preset)

            def s(v):
                return "never" if v is None else f"{v:.2f} s"
            osc = (f"**{r['oscillation_frequency_hz']:.0f} Hz, +-{r['oscillation_torque_amplitude_nm']:.1f} N m**"
                   if r["oscillating"] else "none")
            cells.append(f"{s(r['settling_time_s'])} / {s(r['vibration_settling_time_true_s'])} / "
                         f"{r['steady_state_error_true_deg']:.3f} deg / {osc}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps({
            "command": ".venv/bin/python tools/model_error_table.py " + " ".join(
                sys.argv[1:] if argv is None else argv), "model": "Table I", "scenario": "test1",
            "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
