"""`flexlink-modes`: print the link's natural frequencies, hub clamped and hub free.

    flexlink-modes [--elements N] [--params FILE] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys

from .analytic import (CLAMPED_FREE_BETA_L, PINNED_FREE_BETA_L, beam_frequencies_hz)
from .dynamics import FlexibleLinkModel
from .modes import hub_clamped_modes, hub_free_modes
from .parameters import ParameterError, link_parameters


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--elements must be an integer >= 1, got {text!r}")
    if value < 1:
        raise argparse.ArgumentTypeError(f"--elements must be an integer >= 1, got {value}")
    return value


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="flexlink-modes", description=__doc__.splitlines()[0])
    parser.add_argument("--elements", type=_positive_int, default=None,
                        help="number of finite elements (default: from the parameters, 4)")
    parser.add_argument("--params", default=None, help="link parameter YAML file")
    parser.add_argument("--json", action="store_true",
                        help="print a JSON object with hub_clamped_hz and hub_free_hz")
    parser.add_argument("--count", type=_positive_int, default=4,
                        help="how many modes to print in the table (default 4)")
    args = parser.parse_args(argv)
    try:
        params = link_parameters(args.params, args.elements)
    except ParameterError as exc:
        print(f"flexlink-modes: {exc}", file=sys.stderr)
        return 2
    model = FlexibleLinkModel(params)
    clamped, free = hub_clamped_modes(model), hub_free_modes(model)
    if args.json:
        print(json.dumps({
            "n_elements": params.n_elements,
            "hub_inertia": params.hub_inertia,
            "hub_clamped_hz": [round(float(f), 6) for f in clamped.bending_hz],
            "hub_free_hz": [round(float(f), 6) for f in free.bending_hz],
            "hub_clamped_axial_hz": [round(float(f), 6) for f in clamped.axial_hz],
            "hub_free_axial_hz": [round(float(f), 6) for f in free.axial_hz],
        }))
        return 0
    cf = beam_frequencies_hz(CLAMPED_FREE_BETA_L, params.length, params.flexural_stiffness,
                             params.mass_per_length)
    pf = beam_frequencies_hz(PINNED_FREE_BETA_L, params.length, params.flexural_stiffness,
                             params.mass_per_length)
    print(f"flexible link, {params.n_elements} elements, hub inertia {params.hub_inertia} kg m^2")
    print(f"{'mode':>4} {'clamped [Hz]':>13} {'analytic':>9} {'free [Hz]':>10} "
          f"{'pinned-free':>12} {'paper [Hz]':>10}")
    paper = (23.0, 63.0, 124.0, 206.0)
    for k in range(args.count):
        def cell(values, i, width):
            return f"{values[i]:{width}.2f}" if i < len(values) else " " * (width - 1) + "-"
        print(f"{k + 1:>4} {cell(clamped.bending_hz, k, 13)} {cell(cf, k, 9)} "
              f"{cell(free.bending_hz, k, 10)} {cell(pf, k, 12)} {cell(paper, k, 10)}")
    print("analytic: Euler-Bernoulli clamped-free and pinned-free (zero hub inertia); "
          "paper: the frequencies listed in its section III")
    return 0


if __name__ == "__main__":
    sys.exit(main())
