"""An animation of a run: the deflected link (magnified) beside the hub angle and its set-point.

ROS-free: matplotlib's animation module writes the file (Pillow: GIF, always available; ffmpeg:
MP4, where it is installed). The link is drawn in the vertical plane of the rig, as seen
looking along the hub axis (base x to the right, base z up; ``flexlink_model.deflection``),
with the model's shape functions between the nodes. The elastic part of the shape is magnified
by a factor chosen from the run (the largest elastic displacement is drawn as
``TARGET_FRACTION`` of the link length, rounded down to 1, 2 or 5 times a power of ten) and
printed on every frame.

Used by ``flexlink-experiment --animate`` (the true state of the offline simulation) and, through
:mod:`flexlink_bringup.animation`, by ``flexlink-report BAG --animate``. It lives here, below
``flexlink_bringup``, so the offline experiments can use it without importing upwards.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flexlink_model.deflection import LinkShape, to_base_frame
from flexlink_model.parameters import LinkParameters

__all__ = ["AnimationInput", "FRAME_PERIOD_S", "TARGET_FRACTION", "frame_times", "frame_indices",
           "choose_magnification", "LinkFigure", "write_animation"]

#: Time between frames [s] (50 frames per second of run).
FRAME_PERIOD_S = 0.02
#: The largest elastic displacement of the run is drawn at about this fraction of the length.
TARGET_FRACTION = 0.1
LINK_COLOUR = "#1f77b4"
TRUE_COLOUR = "#ff7f0e"
TIP_COLOUR = "#d62728"
WRITERS = {".gif": "pillow", ".mp4": "ffmpeg"}


@dataclass
class AnimationInput:
    """What an animation shows. Times [s], angles [rad].

    Attributes
    ----------
    t : (N,) increasing sample times of ``states``
    states : (N, 2 (n + 1)) states [u, q, du, dq] drawn as the link
    q_t, q : hub angle samples (the measured angle) for the time plot
    ref_t, ref : set-point changes (held between them)
    true_states : (N, 2 (n + 1)), optional, the true state at ``t`` (simulator), drawn dashed
    """

    t: np.ndarray
    states: np.ndarray
    q_t: np.ndarray
    q: np.ndarray
    ref_t: np.ndarray
    ref: np.ndarray
    true_states: np.ndarray | None = None

    def check(self, params: LinkParameters) -> None:
        n_state = 2 * (3 * params.n_elements + 1)
        if self.t.ndim != 1 or self.t.size < 1:
            raise ValueError("the run has no states to animate")
        if self.states.shape != (self.t.size, n_state):
            raise ValueError(f"states must have shape ({self.t.size}, {n_state}), got "
                             f"{self.states.shape}")
        if self.true_states is not None and self.true_states.shape != self.states.shape:
            raise ValueError(f"true_states must have shape {self.states.shape}, got "
                             f"{self.true_states.shape}")
        if np.any(np.diff(self.t) < 0):
            raise ValueError("state times must be non-decreasing")


def frame_times(t0: float, t1: float, period: float = FRAME_PERIOD_S) -> np.ndarray:
    """Frame times t0, t0 + period, ... up to t1 (inclusive within 1e-9 s)."""
    if not (period > 0 and math.isfinite(period)):
        raise ValueError(f"frame period must be > 0, got {period}")
    n = int(math.floor((t1 - t0) / period + 1e-9)) + 1
    return t0 + period * np.arange(max(n, 1))


def _nice_floor(value: float) -> float:
    """Largest 1, 2 or 5 x 10^k not above ``value`` (value >= 1)."""
    exp = math.floor(math.log10(value))
    for m in (5.0, 2.0, 1.0):
        if m * 10 ** exp <= value * (1 + 1e-12):
            return m * 10 ** exp
    return 10 ** exp


def choose_magnification(shape: LinkShape, elastic: np.ndarray) -> float:
    """Magnification for displacements ``elastic`` (M, n): 1 if they are already visible."""
    elastic = np.atleast_2d(elastic)
    largest = 0.0
    for u in elastic:
        local = shape.points(u, 0.0) - np.vstack([shape.abscissae, np.zeros(shape.n_points)])
        largest = max(largest, float(np.max(np.hypot(local[0], local[1]))))
    length = shape.params.length
    if largest <= 0.0 or largest >= TARGET_FRACTION * length:
        return 1.0
    return _nice_floor(TARGET_FRACTION * length / largest)


class LinkFigure:
    """The figure of one animation: link panel on the left, hub angle panel on the right."""

    def __init__(self, params: LinkParameters, data: AnimationInput, magnification: float,
                 points_per_element: int = 8, dpi: int = 70):
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.params = params
        self.data = data
        self.magnification = float(magnification)
        self.shape = LinkShape(params, points_per_element)
        self.n_elastic = 3 * params.n_elements
        self.fig, (self.ax_link, self.ax_q) = plt.subplots(
            1, 2, figsize=(8.0, 4.0), dpi=dpi, gridspec_kw={"width_ratios": [1, 1.3]})
        length = params.length
        ax = self.ax_link
        ax.set_aspect("equal")
        ax.set_xlim(-1.15 * length, 1.15 * length)
        ax.set_ylim(-1.15 * length, 1.15 * length)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]")
        ax.plot([0], [0], "ks", ms=8)
        (self.rigid_line,) = ax.plot([], [], color="0.6", lw=1, ls=":")
        (self.true_line,) = ax.plot([], [], color=TRUE_COLOUR, lw=1.5, ls="--",
                                    label="true" if data.true_states is not None else None)
        (self.link_line,) = ax.plot([], [], color=LINK_COLOUR, lw=2.5,
                                    label="estimate" if data.true_states is not None else None)
        (self.tip_dot,) = ax.plot([], [], "o", color=TIP_COLOUR, ms=6, mec="none")
        ax.set_title(f"deflection x{self.magnification:g}", fontsize=10)
        self.time_text = ax.text(0.03, 0.95, "", transform=ax.transAxes, va="top", fontsize=9)
        if data.true_states is not None:
            ax.legend(loc="lower right", fontsize=8)
        ax = self.ax_q
        ax.plot(data.q_t, np.degrees(data.q), color=LINK_COLOUR, lw=1, label="hub angle")
        if data.ref.size:
            ref_x = np.append(data.ref_t, max(data.t[-1], data.ref_t[-1]))
            ref_y = np.degrees(np.append(data.ref, data.ref[-1]))
            ax.step(ref_x, ref_y, where="post", color="k", lw=1, ls="--", label="set-point")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("[deg]")
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        self.cursor = ax.axvline(data.t[0], color=TIP_COLOUR, lw=1)
        self.fig.tight_layout()

    def link_points(self, x) -> np.ndarray:
        """Drawn points (2, P): base x and z of the link for state x, elastic part magnified."""
        u, q = np.asarray(x[:self.n_elastic]), float(x[self.n_elastic])
        base = to_base_frame(self.shape.points(self.magnification * u, q), self.params.mounting)
        return base[[0, 2]]

    def draw_state(self, time_s: float, x, x_true=None) -> tuple:
        pts = self.link_points(x)
        q = float(x[self.n_elastic])
        rigid = to_base_frame(np.array([[0.0, self.params.length * math.cos(q)],
                                        [0.0, self.params.length * math.sin(q)]]),
                              self.params.mounting)
        self.rigid_line.set_data(rigid[0], rigid[2])
        self.link_line.set_data(pts[0], pts[1])
        self.tip_dot.set_data([pts[0, -1]], [pts[1, -1]])
        if x_true is not None:
            tp = self.link_points(x_true)
            self.true_line.set_data(tp[0], tp[1])
        self.time_text.set_text(f"t = {time_s:5.2f} s")
        self.cursor.set_xdata([time_s, time_s])
        return (self.rigid_line, self.link_line, self.tip_dot, self.true_line, self.time_text,
                self.cursor)

    def close(self) -> None:
        import matplotlib.pyplot as plt
        plt.close(self.fig)


def _frames(figure: LinkFigure, times: np.ndarray, idx: np.ndarray):
    """RGB frames (H, W, 3) uint8: the static parts are drawn once, the moving ones blitted."""
    canvas = figure.fig.canvas
    moving = figure.draw_state(float(times[0]), figure.data.states[idx[0]])
    for artist in moving:
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(figure.fig.bbox)
    data = figure.data
    for k in range(len(times)):
        canvas.restore_region(background)
        x_true = None if data.true_states is None else data.true_states[idx[k]]
        for artist in figure.draw_state(float(times[k]), data.states[idx[k]], x_true):
            figure.fig.draw_artist(artist)
        yield np.asarray(canvas.buffer_rgba())[..., :3].copy()


def write_animation(path: str | Path, params: LinkParameters, data: AnimationInput,
                    frame_period: float = FRAME_PERIOD_S, dpi: int = 70) -> dict:
    """Write the animation to ``path`` (.gif with Pillow, .mp4 with matplotlib's ffmpeg writer).

    Frames are every ``frame_period`` seconds of the run, each showing the latest state at or
    before its time.

    Returns
    -------
    dict
        ``path``, ``frames``, ``magnification``, ``bytes``.

    Raises
    ------
    ValueError
        Unknown suffix, no writer for it (MP4 without ffmpeg), or inconsistent input.
    """
    from matplotlib import animation

    path = Path(path)
    writer_name = WRITERS.get(path.suffix.lower())
    if writer_name is None:
        raise ValueError(f"animation file must end in {' or '.join(WRITERS)}, got {path.name!r}")
    if not animation.writers.is_available(writer_name):
        raise ValueError(f"no {writer_name} writer here for {path.suffix} (install it, or write "
                         ".gif, which Pillow always writes)")
    data.check(params)
    times = frame_times(float(data.t[0]), float(data.t[-1]), frame_period)
    idx = frame_indices(data.t, times)
    shape = LinkShape(params, 8)
    elastic = data.states[idx, :3 * params.n_elements]
    if data.true_states is not None:
        elastic = np.vstack([elastic, data.true_states[idx, :3 * params.n_elements]])
    magnification = choose_magnification(shape, elastic)
    figure = LinkFigure(params, data, magnification, dpi=dpi)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        if writer_name == "pillow":
            from PIL import Image
            # One adaptive palette per frame (64 colours: lines, text, anti-aliasing).
            images = [Image.fromarray(f).quantize(colors=64) for f in _frames(figure, times, idx)]
            images[0].save(path, save_all=True, append_images=images[1:],
                           duration=int(round(frame_period * 1000)), loop=0)
        else:
            writer = animation.FFMpegWriter(fps=1.0 / frame_period, bitrate=800)
            with writer.saving(figure.fig, str(path), dpi):
                for k in range(len(times)):
                    x_true = None if data.true_states is None else data.true_states[idx[k]]
                    figure.draw_state(float(times[k]), data.states[idx[k]], x_true)
                    writer.grab_frame()
    finally:
        figure.close()
    return {"path": str(path), "frames": int(len(times)), "magnification": magnification,
            "bytes": path.stat().st_size}


def frame_indices(t: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the latest sample at or before each frame time (the first one before it)."""
    return np.clip(np.searchsorted(t, times + 1e-9, side="right") - 1, 0, t.size - 1)
