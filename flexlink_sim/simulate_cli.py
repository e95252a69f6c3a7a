"""`flexlink-simulate`: open-loop simulation of the rig from an initial angle under a torque profile.

    flexlink-simulate --q0-deg 15 --duration 2 --torque-pulse 2.0 0.1 --out run.csv --plot run.png

The link starts at rest in its gravity equilibrium at ``--q0-deg``. The torque is the one that
holds that equilibrium (unless ``--release``, which starts from zero torque so the link swings)
plus an optional pulse of ``AMPLITUDE`` N m lasting ``DURATION`` s from ``--pulse-start``. The
actuator saturates at the parameters' ``torque_limit``. One sample per control period ``--dt``
is written: time, true and measured hub angle, true and measured strain, applied torque.
Output is CSV or JSON by the ``--out`` extension; a summary is printed as JSON on stdout.

Exit status: 0 on success, 2 on bad arguments or parameter files, 1 if the simulation diverged.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from flexlink_model import FlexibleLinkModel, LinkParameters, ParameterError, link_parameters

from .rig import RigConfig, SimulatedRig, SimulationDiverged

__all__ = ["main", "simulate"]

COLUMNS = ("t", "q", "q_measured", "strain", "strain_measured", "torque")
MAX_DURATION_S = 3600.0


def _number(name: str, low: float, high: float, *, low_open: bool = True):
    """argparse type: a finite float in (low, high] (or [low, high])."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}")
        ok_low = value > low if low_open else value >= low
        if not (math.isfinite(value) and ok_low and value <= high):
            bracket = "(" if low_open else "["
            raise argparse.ArgumentTypeError(
                f"{name} must be in {bracket}{low:g}, {high:g}], got {text!r}")
        return value
    return parse


def _positive_int(name: str, high: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}")
        if not 1 <= value <= high:
            raise argparse.ArgumentTypeError(f"{name} must be an integer in 1..{high}, got {value}")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flexlink-simulate", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=("example: flexlink-simulate --q0-deg 15 --duration 2 --torque-pulse 2.0 0.1 "
                "--out run.csv --plot run.png"))
    parser.add_argument("--params", help="link parameter YAML file (default: Table I)")
    parser.add_argument("--elements", type=_positive_int("--elements", 64),
                        help="number of finite elements (overrides the parameter file)")
    parser.add_argument("--q0-deg", type=_number("--q0-deg", -90.0, 90.0, low_open=False),
                        default=0.0, help="initial hub angle [deg], -90..90 (default 0)")
    parser.add_argument("--duration", type=_number("--duration", 0.0, MAX_DURATION_S), default=2.0,
                        help=f"simulated time [s], 0 < duration <= {MAX_DURATION_S:g} (default 2)")
    parser.add_argument("--dt", type=_number("--dt", 0.0, 0.1), default=1e-3,
                        help="control (sample) period [s] (default 0.001)")
    parser.add_argument("--substeps", type=_positive_int("--substeps", 64), default=2,
                        help="integrator steps per period (default 2)")
    parser.add_argument("--torque-pulse", nargs=2, metavar=("AMPLITUDE", "DURATION"),
                        help="add AMPLITUDE [N m] for DURATION [s] to the holding torque")
    parser.add_argument("--pulse-start", type=_number("--pulse-start", 0.0, MAX_DURATION_S,
                                                      low_open=False),
                        default=0.0, help="start time of the pulse [s] (default 0)")
    parser.add_argument("--release", action="store_true",
                        help="start with zero torque instead of the holding torque (free swing)")
    parser.add_argument("--noise", action="store_true", help="add the strain channel noise")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    parser.add_argument("--out", help="write the samples to this .csv or .json file")
    parser.add_argument("--plot", help="write a PNG plot of q, strain and torque to this file")
    return parser


def _pulse(parser, values):
    if values is None:
        return 0.0, 0.0
    amplitude = _checked(parser, _number("--torque-pulse AMPLITUDE", -1e6, 1e6), values[0])
    duration = _checked(parser, _number("--torque-pulse DURATION", 0.0, MAX_DURATION_S), values[1])
    return amplitude, duration


def _checked(parser, parse, text):
    try:
        return parse(text)
    except argparse.ArgumentTypeError as exc:
        parser.error(str(exc))


def simulate(params: LinkParameters, *, q0: float, duration: float, dt: float = 1e-3,
             substeps: int = 2, pulse=(0.0, 0.0), pulse_start: float = 0.0, release: bool = False,
             noise: bool = False, seed: int = 0) -> dict[str, np.ndarray]:
    """Run the open-loop simulation; returns the columns of :data:`COLUMNS` as arrays.

    Raises :class:`SimulationDiverged` if the integration leaves the physical range.
    """
    model = FlexibleLinkModel(params)
    rig = SimulatedRig(model, RigConfig(dt=dt, substeps=substeps, seed=seed, strain_noise=noise))
    first = rig.reset(q0)
    base = 0.0 if release else rig.applied_torque
    amplitude, pulse_length = pulse
    n = int(round(duration / dt))
    out = {name: np.empty(n + 1) for name in COLUMNS}

    def record(k, s):
        out["t"][k], out["q"][k] = s.t, s.true_state[model.q_index]
        out["q_measured"][k], out["strain"][k] = s.position, s.true_strain
        out["strain_measured"][k], out["torque"][k] = s.strain, s.effort

    record(0, first)
    out["torque"][0] = base
    for k in range(n):
        t = k * dt
        # Half a period of slack so a pulse of whole periods is applied exactly that many times.
        in_pulse = pulse_start - 0.5 * dt <= t < pulse_start + pulse_length - 0.5 * dt
        record(k + 1, rig.step(base + (amplitude if in_pulse else 0.0)))
    return out


def _write(path: Path, data: dict[str, np.ndarray], meta: dict) -> None:
    if path.suffix == ".csv":
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(COLUMNS)
            writer.writerows(zip(*(data[c] for c in COLUMNS)))
    else:
        path.write_text(json.dumps({"meta": meta, **{c: data[c].tolist() for c in COLUMNS}}))


def _plot(path: Path, data: dict[str, np.ndarray], title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    axes[0].plot(data["t"], np.degrees(data["q"]), label="true")
    axes[0].plot(data["t"], np.degrees(data["q_measured"]), lw=0.8, label="encoder")
    axes[0].set_ylabel("hub angle q [deg]")
    axes[0].legend(loc="best")
    axes[1].plot(data["t"], data["strain"] * 1e6, label="true (absolute)")
    axes[1].plot(data["t"], data["strain_measured"] * 1e6, lw=0.6, label="measured (bias removed)")
    axes[1].set_ylabel("strain [microstrain]")
    axes[1].legend(loc="best")
    axes[2].plot(data["t"], data["torque"])
    axes[2].set_ylabel("torque [N m]")
    axes[2].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    pulse = _pulse(parser, args.torque_pulse)
    for option, value, allowed in (("--out", args.out, (".csv", ".json")), ("--plot", args.plot, (".png",))):
        if value is None:
            continue
        path = Path(value)
        if path.suffix not in allowed:
            parser.error(f"{option} must end in {' or '.join(allowed)}, got {value!r}")
        if not path.parent.is_dir():
            parser.error(f"{option}: directory {str(path.parent)!r} does not exist")
    if args.duration / args.dt < 1:
        parser.error(f"--duration ({args.duration:g} s) must be at least one period --dt "
                     f"({args.dt:g} s)")
    try:
        params = link_parameters(args.params, args.elements)
    except ParameterError as exc:
        print(f"flexlink-simulate: {exc}", file=sys.stderr)
        return 2
    try:
        data = simulate(params, q0=math.radians(args.q0_deg), duration=args.duration, dt=args.dt,
                        substeps=args.substeps, pulse=pulse, pulse_start=args.pulse_start,
                        release=args.release, noise=args.noise, seed=args.seed)
    except SimulationDiverged as exc:
        print(f"flexlink-simulate: the simulation diverged {exc}", file=sys.stderr)
        return 1
    meta = {"q0_deg": args.q0_deg, "duration_s": args.duration, "dt_s": args.dt,
            "substeps": args.substeps, "torque_pulse": list(pulse), "pulse_start_s": args.pulse_start,
            "release": args.release, "n_elements": params.n_elements,
            "torque_limit": params.torque_limit}
    if args.out:
        _write(Path(args.out), data, meta)
    if args.plot:
        _plot(Path(args.plot), data, f"open loop from {args.q0_deg:g} deg, pulse {pulse[0]:g} N m "
                                     f"for {pulse[1]:g} s")
    q_deg = np.degrees(data["q"])
    summary = {**meta, "samples": len(data["t"]), "q_final_deg": float(q_deg[-1]),
               "q_min_deg": float(q_deg.min()), "q_max_deg": float(q_deg.max()),
               "strain_peak": float(np.max(np.abs(data["strain"] - data["strain"][0]))),
               "out": args.out, "plot": args.plot}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
