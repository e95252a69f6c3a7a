"""An animation of a run: the deflected link (magnified) beside the hub angle and its set-point.

ROS-free: matplotlib's animation module writes the file (Pillow: GIF, always available; ffmpeg:
MP4, where it is installed), :data:`FRAME_SIZE_PX` a frame. The link is drawn in the vertical
plane of the rig, as seen looking along the hub axis (base x to the right, base z up;
``flexlink_model.deflection``), with the model's shape functions between the nodes. The elastic
part of the shape is magnified by a factor chosen from the run (the largest elastic
displacement is drawn as ``TARGET_FRACTION`` of the link length, rounded down to 1, 2 or 5
times a power of ten) and printed on every frame; beside it the deflection across the link is
drawn at true scale, in mm along the link.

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

__all__ = ["AnimationInput", "FRAME_PERIOD_S", "TARGET_FRACTION", "FRAME_SIZE_PX", "frame_times",
           "frame_indices", "choose_magnification", "LinkFigure", "write_animation"]

#: Time between frames [s] (50 frames per second of run).
FRAME_PERIOD_S = 0.02
#: The largest elastic displacement of the run is drawn at about this fraction of the length
#: (after rounding the factor down to 1, 2 or 5 x 10^k: between 0.1 and 0.25), so the bending
#: shows at a glance.
TARGET_FRACTION = 0.25
#: Frame size [px] and the resolution fonts are drawn at: 12-13 pt text is 17-18 px high.
FRAME_SIZE_PX = (1280, 720)
DPI = 100
FONT_SIZE = 13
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
    title : what ran (scenario, controller, plant), above the panels
    warning : how a run that did not finish ended, in red under the title
    """

    t: np.ndarray
    states: np.ndarray
    q_t: np.ndarray
    q: np.ndarray
    ref_t: np.ndarray
    ref: np.ndarray
    true_states: np.ndarray | None = None
    title: str = ""
    warning: str = ""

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
    """The figure of one animation, :data:`FRAME_SIZE_PX` pixels: on the left the link in its
    plane (limits fitted to the run's drawn link, the magnification in its title, its legend
    below it: never over the link); on the right the hub angle with the set-point, and the
    bending itself: the deflection across the link along its length, at true scale in mm; the
    run's title (``data.title``) above all."""

    def __init__(self, params: LinkParameters, data: AnimationInput, magnification: float,
                 points_per_element: int = 8):
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.params = params
        self.data = data
        self.magnification = float(magnification)
        self.shape = LinkShape(params, points_per_element)
        self.n_elastic = 3 * params.n_elements
        true = data.true_states is not None
        with plt.rc_context({"font.size": FONT_SIZE}):
            self.fig = plt.figure(figsize=(FRAME_SIZE_PX[0] / DPI, FRAME_SIZE_PX[1] / DPI),
                                  dpi=DPI)
            grid = self.fig.add_gridspec(2, 2, width_ratios=[1, 1.3])
            self.ax_link = self.fig.add_subplot(grid[:, 0])
            self.ax_q = self.fig.add_subplot(grid[0, 1])
            self.ax_bend = self.fig.add_subplot(grid[1, 1])
            ax = self.ax_link
            ax.set_xlabel("x [m]")
            ax.set_ylabel("z [m]")
            ax.grid(alpha=0.3)
            ax.plot([0], [0], "ks", ms=9, label="hub")
            (self.rigid_line,) = ax.plot([], [], color="0.5", lw=1.5, ls=":",
                                         label="rigid link, same angle")
            (self.true_line,) = ax.plot([], [], color=TRUE_COLOUR, lw=2, ls="--",
                                        label="true link" if true else None)
            (self.link_line,) = ax.plot([], [], color=LINK_COLOUR, lw=3,
                                        label="estimated link" if true else "link")
            (self.tip_dot,) = ax.plot([], [], "o", color=TIP_COLOUR, ms=8, mec="none",
                                      label="tip")
            ax.set_title(f"elastic deflection x{self.magnification:g}\n(the hub angle at true "
                         "scale)", fontsize=FONT_SIZE + 1, fontweight="bold")
            self.time_text = ax.text(0.03, 0.97, "", transform=ax.transAxes, va="top")
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3,
                      fontsize=FONT_SIZE - 2, frameon=False, columnspacing=1.0,
                      handlelength=1.5)
            ax = self.ax_q
            ax.plot(data.q_t, np.degrees(data.q), color=LINK_COLOUR, lw=1.5,
                    label="hub angle (measured)")
            if data.ref.size:
                ref_x = np.append(data.ref_t, max(data.t[-1], data.ref_t[-1]))
                ref_y = np.degrees(np.append(data.ref, data.ref[-1]))
                ax.step(ref_x, ref_y, where="post", color="k", lw=1, ls="--", label="set-point")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("hub angle [deg]")
            self.cursor = ax.axvline(data.t[0], color=TIP_COLOUR, lw=1.5,
                                     label="time of this frame")
            ax = self.ax_bend
            (self.true_bend,) = ax.plot([], [], color=TRUE_COLOUR, lw=2, ls="--",
                                        label="true" if true else None)
            (self.bend_line,) = ax.plot([], [], color=LINK_COLOUR, lw=2.5,
                                        label="estimate" if true else "link")
            ax.axhline(0.0, color="0.5", lw=1.5, ls=":", label="rigid link")
            ax.set_xlim(0.0, params.length)
            largest = max(float(np.max(np.abs(self._bending(states)))) for states in
                          [data.states] + ([data.true_states] if true else []))
            ax.set_ylim(-1.15 * largest - 1e-3, 1.15 * largest + 1e-3)
            ax.set_xlabel("position along the link [m]")
            ax.set_ylabel("bending [mm]\n(true scale)")
            for ax in (self.ax_q, self.ax_bend):
                ax.grid(alpha=0.3)
                ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5),
                          fontsize=FONT_SIZE - 2, frameon=False)
            for ax in self.fig.axes:
                ax.tick_params(labelsize=FONT_SIZE - 1)
            if data.title:
                self.fig.suptitle(data.title + (f"\n{data.warning}" if data.warning else ""),
                                  color="firebrick" if data.warning else "black")
            self.fig.tight_layout()
            self._fit_link_panel()

    def _bending(self, states: np.ndarray) -> np.ndarray:
        """Deflection across the link [mm] at each drawn point for each of ``states``, shape
        (M, P); true scale (the link frame's transverse displacement)."""
        return np.array([self.shape.points(x[:self.n_elastic], 0.0)[1] for x in states]) * 1e3

    def _fit_link_panel(self) -> None:
        """Equal scales on the link panel, its limits holding the whole run's link: the range
        of the run's drawn points, the shorter side widened about its centre to the panel's
        own proportions (so the panel keeps its size and nothing of the link is cut off)."""
        (x0, x1), (z0, z1) = self._extent()
        box = self.ax_link.get_position()
        ratio = (box.width * FRAME_SIZE_PX[0]) / (box.height * FRAME_SIZE_PX[1])
        if (x1 - x0) / (z1 - z0) < ratio:
            half, mid = 0.5 * (z1 - z0) * ratio, 0.5 * (x0 + x1)
            x0, x1 = mid - half, mid + half
        else:
            half, mid = 0.5 * (x1 - x0) / ratio, 0.5 * (z0 + z1)
            z0, z1 = mid - half, mid + half
        self.ax_link.set_xlim(x0, x1)
        self.ax_link.set_ylim(z0, z1)
        self.ax_link.set_aspect("equal", adjustable="box")

    def _extent(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Limits (x, z) [m] holding the hub and every drawn link of the run, with a margin of
        8 % of the length."""
        states = [self.data.states]
        if self.data.true_states is not None:
            states.append(self.data.true_states)
        pts = np.hstack([np.zeros((2, 1))] + [self.link_points(x) for x in np.vstack(states)])
        margin = 0.08 * self.params.length
        return ((float(pts[0].min()) - margin, float(pts[0].max()) + margin),
                (float(pts[1].min()) - margin, float(pts[1].max()) + margin))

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
        along = self.shape.abscissae
        self.bend_line.set_data(along, self.shape.points(x[:self.n_elastic], 0.0)[1] * 1e3)
        if x_true is not None:
            tp = self.link_points(x_true)
            self.true_line.set_data(tp[0], tp[1])
            self.true_bend.set_data(along, self.shape.points(x_true[:self.n_elastic], 0.0)[1]
                                    * 1e3)
        self.time_text.set_text(f"t = {time_s:5.2f} s")
        self.cursor.set_xdata([time_s, time_s])
        return (self.rigid_line, self.link_line, self.tip_dot, self.true_line, self.time_text,
                self.cursor, self.bend_line, self.true_bend)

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
                    frame_period: float = FRAME_PERIOD_S) -> dict:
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
    figure = LinkFigure(params, data, magnification)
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
            with writer.saving(figure.fig, str(path), DPI):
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
