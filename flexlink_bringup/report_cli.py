"""flexlink-report BAGDIR: metrics JSON and PNG plots of a recorded run.

Reads any flexlink bag (:mod:`flexlink_bringup.bag_series`), computes the same metrics as the
offline experiment with :func:`flexlink_control.metrics.step_metrics`, and writes

- ``metrics.json``: the ``step_metrics`` fields (times from the first sample, in lock-step and
  real-time bags alike), plus ``run`` (how the run ended, from the bag's metadata:
  :mod:`flexlink_bringup.run_status`; ``valid`` false for an interrupted, failed or invalid run,
  with the ``reason``), ``bag`` (path, namespace, message counts, samples, the first
  sample's absolute stamp ``start_time_s``) and ``controller_diagnostics`` (last solve-time statistics the controller reported),
- ``response.png``: hub angle and set-point, torque, strain (measured and estimated), titled
  with the scenario, controller, estimator and plant, and with the run's state if not finished,
- ``solve_time.png``: the controller's solve-time p50/p99/max over the run (if reported), with
  the control period as the target line (a solve must end within it).

Exit status: 0; 1 when the run ends in a sustained oscillation (the metrics' ``oscillating``,
:func:`flexlink_control.metrics.sustained_oscillation` on the measured strain: a limit cycle
that no QP failure or range check flags), said on stderr and in the plots' titles; 2 on a bag
that cannot be read.

Differences from the offline experiment, by necessity: the bag has what the rig publishes, so
the angle is the encoder's (quantised) and the strain the measured one (noisy); the offline run
can use the true values. ``estimation_error_rms`` compares the estimate with the *measured*
strain here. Solve times come from the 1 Hz diagnostics summaries (the median of the reported
p50s and the largest reported p99), not from every step.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from flexlink_control.metrics import oscillation_headline

from .bag_series import RunSeries, controller_diagnostics, read_bag, run_data
from .run_status import RunStatus, read_bag_status, report_title

__all__ = ["make_report", "compute_metrics", "response_figure",
           "solve_time_figure", "main"]


def compute_metrics(series: RunSeries, link_parameters=None) -> dict:
    """The metrics JSON content for ``series`` (see the module docstring): the metrics of the
    run as :class:`flexlink_control.run_data.RunData` has them, the offline experiment's path."""
    return dict(run_data(series, link_parameters).metrics)


#: ``metrics.json`` ``run`` of a bag without a run status (not recorded by flexlink-bringup).
_UNKNOWN_RUN = {"state": "unknown", "valid": None,
                "reason": "the bag holds no run status (not recorded by flexlink-bringup)"}


def _suptitle(fig, title: str, warning: str) -> None:
    fig.suptitle(title + (f"\n{warning}" if warning else ""),
                 color="firebrick" if warning else "black")


def _last_step(series: RunSeries) -> tuple[float, float] | None:
    """(from, to) of the last set-point change [rad], or None if the set-point never changed."""
    ref = series.reference
    changes = np.flatnonzero(np.diff(ref) != 0.0) if ref.size > 1 else np.empty(0, int)
    return None if changes.size == 0 else (float(ref[changes[-1]]), float(ref[changes[-1] + 1]))


def _title_and_warning(status: RunStatus | None, controller: str | None,
                       oscillation: str) -> tuple[str, str]:
    title, warning = report_title(status, controller)
    return title, "\n".join(w for w in (warning, oscillation) if w)


def response_figure(series: RunSeries, status: RunStatus | None = None, link=None,
                    oscillation: str = ""):
    """``response.png``'s figure: hub angle and set-point with the settling band of the last
    step, applied and commanded torque with the actuator limit, measured and estimated strain
    with the vibration band about the final mean (the bands ``step_metrics`` judges by);
    ``oscillation``: the metrics' oscillation headline, drawn in red under the title."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from flexlink_control.metrics import DETECTION_BAND_VOLTS, SETTLE_BAND, STEADY_WINDOW_S
    from flexlink_model import LinkParameters
    link = link if link is not None else LinkParameters()
    fig, ax = plt.subplots(3, 1, sharex=True, figsize=(9, 8))
    _suptitle(fig, *_title_and_warning(status, controller_diagnostics(series)[0], oscillation))
    ax[0].plot(series.t, np.degrees(series.position), label="hub angle q")
    if series.reference.size:
        ax[0].step(series.t, np.degrees(series.reference_at(series.t)), where="post",
                   label="set-point", linestyle="--")
        step = _last_step(series)
        if step is not None:
            half = np.degrees(SETTLE_BAND * abs(step[1] - step[0]))
            ax[0].axhspan(np.degrees(step[1]) - half, np.degrees(step[1]) + half, color="green",
                          alpha=0.15,
                          label=f"settling band (±{SETTLE_BAND * 100:g} % of the last step)")
    ax[0].set_ylabel("angle [deg]")
    ax[1].plot(series.t, series.effort, label="applied")
    if series.command.size:
        ax[1].plot(series.command_t, series.command, label="commanded", alpha=0.6)
    if np.isfinite(link.torque_limit):
        for sign in (1, -1):
            ax[1].axhline(sign * link.torque_limit, color="firebrick", linestyle=":",
                          label=f"torque limit ±{link.torque_limit:g} N m" if sign > 0 else None)
    ax[1].set_ylabel("torque [N m]")
    if series.strain.size:
        ax[2].plot(series.strain_t, series.strain * 1e6, label="measured", alpha=0.6)
        final = series.strain[series.strain_t >= series.strain_t[-1] - STEADY_WINDOW_S]
        band = DETECTION_BAND_VOLTS / link.strain_gauge_gain * 1e6
        ax[2].axhspan(final.mean() * 1e6 - band, final.mean() * 1e6 + band, color="green",
                      alpha=0.15, label=f"vibration band (±{DETECTION_BAND_VOLTS * 1e3:g} mV = "
                                        f"±{band:.1f} µε about the final mean)")
    if series.estimated_strain.size:
        ax[2].plot(series.estimated_strain_t, series.estimated_strain * 1e6, label="estimated")
    ax[2].set_ylabel("strain [µε]")
    ax[2].set_xlabel("time since the first sample [s]")
    for a in ax:
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def solve_time_figure(series: RunSeries, status: RunStatus | None = None, oscillation: str = ""):
    """``solve_time.png``'s figure (None if the controller reported no solve times): p50 / p99
    / max per 1 s diagnostics window, with the control period as the target line (a solve
    must end within it)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    controller, name, diag = controller_diagnostics(series)
    keys = [k for k in ("solve_time.p50", "solve_time.p99", "solve_time.max") if diag.get(k)]
    if not keys:
        return None
    title, warning = _title_and_warning(status, controller, oscillation)
    fig, ax = plt.subplots(figsize=(9, 4))
    for k in keys:
        tt, vv = zip(*diag[k])
        ax.plot(tt, np.array(vv) * 1e3, marker=".", label=k.split(".")[1])
    target = [v for _, v in diag.get("solve_time.target", []) if math.isfinite(v)]
    if target:
        ax.axhline(target[-1] * 1e3, color="firebrick", linestyle="--",
                   label=f"control period {target[-1] * 1e3:g} ms (the deadline)")
    ax.set_ylabel("solve time [ms]")
    ax.set_xlabel("time since the first sample [s]")
    ax.set_title(f"{name}: solve time (1 s windows)", fontsize=10)
    _suptitle(fig, title, warning)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)   # off the curves
    fig.tight_layout()
    return fig


def _plots(series: RunSeries, out: Path, status: RunStatus | None = None,
           link=None, oscillation: str = "") -> list[Path]:
    figures = (("response.png", response_figure(series, status, link, oscillation)),
               ("solve_time.png", solve_time_figure(series, status, oscillation)))
    import matplotlib.pyplot as plt
    files = []
    for name, fig in figures:
        if fig is None:
            continue
        files.append(out / name)
        fig.savefig(files[-1], dpi=100)
        plt.close(fig)
    return files


def make_report(bag: str | Path, out: str | Path | None = None, namespace: str | None = None,
                link_parameters=None) -> list[Path]:
    """Write ``metrics.json`` and the plots for ``bag`` into ``out``; return the files."""
    bag = Path(bag)
    out = Path(out) if out is not None else bag.parent / "report"
    series = read_bag(bag, namespace)
    status = read_bag_status(bag)
    out.mkdir(parents=True, exist_ok=True)
    metrics = compute_metrics(series, link_parameters)
    metrics["bag"]["path"] = str(bag.resolve())
    metrics["run"] = status.as_dict() if status is not None else dict(_UNKNOWN_RUN)
    path = out / "metrics.json"
    path.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return [path, *_plots(series, out, status, link_parameters, oscillation_headline(metrics))]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="flexlink-report", description=__doc__.split("\n")[0])
    parser.add_argument("bag", help="rosbag2 directory written by recorder_node")
    parser.add_argument("--out", help="output folder (default: BAG/../report)")
    parser.add_argument("--namespace", help="rig namespace, if the bag holds several")
    parser.add_argument("--link-params", help="link parameters YAML (torque limit, gauge gain)")
    parser.add_argument("--animate", nargs="?", const="gif", choices=("gif", "mp4"),
                        help="also write animation.gif (or .mp4, needs ffmpeg): the deflected "
                             "link beside the hub angle (docs/visualization.md)")
    args = parser.parse_args(argv)
    link = None
    try:
        if args.link_params:
            from flexlink_model import load_parameters
            link = load_parameters(args.link_params)
        files = make_report(args.bag, args.out, args.namespace, link)
        status = read_bag_status(Path(args.bag))
        if status is not None and not status.valid:
            print(f"flexlink-report: {status.headline()}", file=sys.stderr)
        oscillation = oscillation_headline(json.loads(files[0].read_text()))
        if oscillation:
            print(f"flexlink-report: the run {oscillation}", file=sys.stderr)
        if args.animate:
            from flexlink_model import LinkParameters

            from .animation import animation_from_bag
            out = Path(args.out) if args.out else Path(args.bag).parent / "report"
            target = out / f"animation.{args.animate}"
            try:
                info = animation_from_bag(args.bag, target, link or LinkParameters(),
                                          args.namespace)
            except KeyboardInterrupt:   # Ctrl-C: keep the report, drop the half-written file
                target.unlink(missing_ok=True)
                for f in files:
                    print(f)
                print("flexlink-report: interrupted while writing the animation; the report "
                      "above is complete, the animation was not written", file=sys.stderr)
                return 130
            print(f"animation: {info['frames']} frames, deflection x{info['magnification']:g}, "
                  f"{info['bytes'] / 1e6:.1f} MB", file=sys.stderr)
            files.append(Path(info["path"]))
    except (OSError, ValueError) as exc:
        print(f"flexlink-report: {exc}", file=sys.stderr)
        return 2
    for f in files:
        print(f)
    return 1 if oscillation else 0


if __name__ == "__main__":
    sys.exit(main())
