"""`flexlink-modes`: print the link's natural frequencies, hub clamped and hub free.

    flexlink-modes [--elements N] [--params FILE] [--json]

Each finite-element column has its Euler-Bernoulli value beside it: clamped-free for the clamped
hub, and for the free hub the beam pinned at a hub of the link's own hub inertia
(EJ w''(0) = -J_h omega^2 w'(0)). The frequencies the paper lists (section III) are printed only
for a link with the paper's Table I data, the only link they describe.
"""
from __future__ import annotations

import argparse
import json
import sys

from .analytic import CLAMPED_FREE_BETA_L, beam_frequencies_hz, pinned_hub_inertia_beta_l
from .dynamics import FlexibleLinkModel
from .modes import hub_clamped_modes, hub_free_modes
from .parameters import LinkParameters, ParameterError, link_parameters

#: The four modes the paper lists for its link (section III) [Hz].
PAPER_MODES_HZ = (23.0, 63.0, 124.0, 206.0)
#: The fields of the paper's Table I: a link that matches them all is the paper's rod.
TABLE_I_FIELDS = ("young_modulus", "flexural_stiffness", "width", "thickness", "mass_per_length",
                  "length", "sensor_position", "rayleigh_alpha", "rayleigh_beta")


def is_table_i(params: LinkParameters) -> bool:
    """True when ``params`` has the paper's Table I rod (relative 1e-9 on each field)."""
    ref = LinkParameters()
    return all(abs(getattr(params, f) - getattr(ref, f)) <= 1e-9 * abs(getattr(ref, f))
               for f in TABLE_I_FIELDS)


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
    count = max(args.count, 4)
    cf = beam_frequencies_hz(CLAMPED_FREE_BETA_L, params.length, params.flexural_stiffness,
                             params.mass_per_length)
    pf = beam_frequencies_hz(pinned_hub_inertia_beta_l(params.hub_inertia, params.length,
                                                       params.mass_per_length, count),
                             params.length, params.flexural_stiffness, params.mass_per_length)
    paper = PAPER_MODES_HZ if is_table_i(params) else None
    if args.json:
        print(json.dumps({
            "n_elements": params.n_elements,
            "hub_inertia": params.hub_inertia,
            "hub_clamped_hz": [round(float(f), 6) for f in clamped.bending_hz],
            "hub_free_hz": [round(float(f), 6) for f in free.bending_hz],
            "hub_clamped_axial_hz": [round(float(f), 6) for f in clamped.axial_hz],
            "hub_free_axial_hz": [round(float(f), 6) for f in free.axial_hz],
            "analytic_clamped_free_hz": [round(float(f), 6) for f in cf],
            "analytic_hub_inertia_hz": [round(float(f), 6) for f in pf],
            "paper_hz": list(paper) if paper else None,
        }))
        return 0
    print(f"flexible link, {params.n_elements} elements, hub inertia {params.hub_inertia} kg m^2")
    header = (f"{'mode':>4} {'clamped [Hz]':>13} {'analytic':>9} {'free [Hz]':>10} "
              f"{'analytic':>9}")
    print(header + (f" {'paper [Hz]':>10}" if paper else ""))
    for k in range(args.count):
        def cell(values, i, width):
            return f"{values[i]:{width}.2f}" if i < len(values) else " " * (width - 1) + "-"
        print(f"{k + 1:>4} {cell(clamped.bending_hz, k, 13)} {cell(cf, k, 9)} "
              f"{cell(free.bending_hz, k, 10)} {cell(pf, k, 9)}"
              + (f" {cell(paper, k, 10)}" if paper else ""))
    print(f"analytic: Euler-Bernoulli, clamped-free beside the clamped hub, pinned at a hub of "
          f"inertia {params.hub_inertia} kg m^2 beside the free hub"
          + ("; paper: the frequencies its section III lists for this (Table I) rod" if paper
             else "; no paper column: this link is not the paper's Table I rod"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
