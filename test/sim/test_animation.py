"""The run animation: frame count, magnification, and the tip drawn where the model puts it.

The tip's expected pixel comes from the ERLS kinematics written here (nodal values at the tip,
rotated by q, elastic part magnified) mapped through the axes' own data-to-pixel transform;
the drawn tip is found in the rendered image by its colour.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image
from rosbags.rosbag2 import Writer

from flexlink_bringup.bag_types import typestore
from flexlink_bringup.report_cli import main as report_main
from support.link_states import first_mode_state
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_model.deflection import LinkShape
from flexlink_sim.experiment_cli import main as experiment_main
from flexlink_sim.link_animation import (FRAME_SIZE_PX, TIP_COLOUR, AnimationInput, LinkFigure,
                                         choose_magnification, write_animation)

TS = typestore()


def _run(model, duration, dt=1e-3):
    """A swinging, vibrating link: q moves 10 -> -5 deg, the first mode decays."""
    t = np.arange(int(round(duration / dt)) + 1) * dt
    states = np.empty((t.size, model.n_state))
    for k, tk in enumerate(t):
        q = math.radians(10.0 - 15.0 * min(tk / duration, 1.0))
        states[k] = first_mode_state(model, q, 0.03 * math.exp(-tk) * math.cos(2 * math.pi * 4 * tk))
    return t, states


def test_gif_has_one_frame_every_20_ms(tmp_path):
    model = FlexibleLinkModel(LinkParameters())
    t, states = _run(model, 1.0)
    q = states[:, model.q_index]
    data = AnimationInput(t, states, t, q, np.array([0.0, 0.5]), np.radians([10.0, -5.0]))
    info = write_animation(tmp_path / "a.gif", model.params, data)
    with Image.open(tmp_path / "a.gif") as im:
        # frames at 0, 0.02, ..., 1.00 s: 51, each 1280 x 720 px
        assert im.n_frames == info["frames"] == 51
        assert im.info["duration"] == 20
        assert im.size == FRAME_SIZE_PX == (1280, 720)
    # About 10 MB at most for a 10 s run (500 frames): 20 kB a frame. Three panels move in
    # every frame (link, cursor, bending), so each frame stores most of the 0.9 Mpx picture;
    # the 64-colour LZW-coded frames of this run came out at 12-16 kB.
    assert info["bytes"] < 51 * 20_000


def test_magnification_draws_the_largest_deflection_at_a_quarter_of_the_length():
    p = LinkParameters()
    shape = LinkShape(p, 8)
    u = np.zeros(3 * p.n_elements)
    u[-2] = 0.0255          # tip transverse 25.5 mm (rotations zero: the tip is the largest)
    # 0.25 * 1.5 m / 25.5 mm = 14.7 -> rounded down to 10 (1, 2, 5 x 10^k)
    assert choose_magnification(shape, u[None, :]) == 10.0
    u[-2] = 0.0006          # 0.6 mm: 625 -> 500
    assert choose_magnification(shape, u[None, :]) == 500.0
    u[-2] = 0.5             # already visible (above 0.375 m)
    assert choose_magnification(shape, u[None, :]) == 1.0
    assert choose_magnification(shape, np.zeros((3, 12))) == 1.0


@pytest.mark.parametrize("mounting", ["below", "above"])
def test_one_frame_shows_the_tip_where_the_model_puts_it(mounting):
    model = FlexibleLinkModel(LinkParameters(mounting=mounting))
    x = first_mode_state(model, math.radians(20.0), 0.02)
    data = AnimationInput(np.array([0.0]), x[None, :], np.array([0.0]), np.array([x[12]]),
                          np.array([0.0]), np.array([x[12]]))
    mag = 10.0
    fig = LinkFigure(model.params, data, mag)
    try:
        fig.draw_state(0.0, x)
        fig.fig.canvas.draw()
        img = np.asarray(fig.fig.canvas.buffer_rgba())[..., :3].astype(int)
        # independent tip: R(q) [L + m u_ax, m u_tr], plane (x, y) -> base (x, z)
        u, q = x[:12], x[12]
        px = math.cos(q) * (1.5 + mag * u[-3]) - math.sin(q) * mag * u[-2]
        py = math.sin(q) * (1.5 + mag * u[-3]) + math.cos(q) * mag * u[-2]
        tip_xz = (py, -px) if mounting == "below" else (-py, px)
        col, row_up = fig.ax_link.transData.transform(tip_xz)
        h = img.shape[0]
        bbox = fig.ax_link.bbox
        x0, x1 = int(bbox.x0), int(bbox.x1)
        y0, y1 = h - int(bbox.y1), h - int(bbox.y0)
    finally:
        fig.close()
    red = np.array([int(TIP_COLOUR[i:i + 2], 16) for i in (1, 3, 5)])
    mask = np.zeros(img.shape[:2], bool)
    mask[y0:y1, x0:x1] = np.all(np.abs(img[y0:y1, x0:x1] - red) <= 10, axis=-1)
    rows, cols = np.nonzero(mask)
    assert rows.size > 10, "tip marker not found in the link panel"
    # The dot is ~11 px across at 100 dpi; its centroid is its centre to within anti-aliasing
    # (a fraction of a pixel). One pixel is 3-4 mm of link here, and the magnified elastic tip
    # displacement is ~0.2 m = ~50 px: a wrong sign or a missing term is far outside 1.5 px.
    assert abs(cols.mean() + 0.5 - col) < 1.5 and abs(rows.mean() + 0.5 - (h - row_up)) < 1.5


def _write_bag(path, model, t, states):
    Time = TS.types["builtin_interfaces/msg/Time"]
    Header = TS.types["std_msgs/msg/Header"]
    JointState = TS.types["sensor_msgs/msg/JointState"]
    Float64 = TS.types["std_msgs/msg/Float64"]
    LinkState = TS.types["flexlink_msgs/msg/LinkState"]
    from flexlink_ros.state_msg import state_names
    names = state_names(model.n_elastic)
    with Writer(path, version=9) as w:
        c_js = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=TS)
        c_ref = w.add_connection("/reference", "std_msgs/msg/Float64", typestore=TS)
        c_est = w.add_connection("/estimated_state", "flexlink_msgs/msg/LinkState", typestore=TS)
        w.write(c_ref, 0, TS.serialize_cdr(Float64(data=0.1), "std_msgs/msg/Float64"))
        for tk, x in zip(t, states):
            ns = int(round(tk * 1e9))
            sec, nsec = divmod(ns, 10**9)
            js = JointState(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""),
                            name=["hub"], position=np.array([x[model.q_index]]),
                            velocity=np.array([0.0]), effort=np.array([0.0]))
            w.write(c_js, ns, TS.serialize_cdr(js, "sensor_msgs/msg/JointState"))
            q, dq = x[model.q_index], x[-1]
            msg = LinkState(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""),
                            hub_angle=q, hub_velocity=dq, applied_torque=0.0, strain=np.nan,
                            state_names=names, state=np.asarray(x, dtype=float))
            w.write(c_est, ns, TS.serialize_cdr(msg, "flexlink_msgs/msg/LinkState"))


def test_report_animate_writes_the_animation_of_a_recorded_bag(tmp_path, capsys):
    from flexlink_bringup.animation import animation_input
    from flexlink_bringup.run_status import RunStatus, mark_bag
    model = FlexibleLinkModel(LinkParameters())
    t, states = _run(model, 0.4)
    _write_bag(tmp_path / "bag", model, t, states)
    mark_bag(tmp_path / "bag", RunStatus("interrupted", "interrupted by SIGINT", 130, {
        "scenario": "test1", "controller": "mpc", "estimator": "kalman", "plant": "sim"}))
    assert report_main([str(tmp_path / "bag"), "--out", str(tmp_path / "rep"), "--animate"]) == 0
    with Image.open(tmp_path / "rep" / "animation.gif") as im:
        assert im.n_frames == 21                       # 0 .. 0.40 s every 20 ms
        assert im.size == (1280, 720)
    assert "deflection x" in capsys.readouterr().err
    # Titled like the report's figures, from the bag's run status.
    data = animation_input(tmp_path / "bag", model.params)
    assert data.title == "scenario test1: controller mpc, estimator kalman, plant sim"
    assert data.warning.startswith("run INTERRUPTED")


@pytest.mark.parametrize("with_true", [False, True])
def test_the_animation_frame_is_legible_names_every_marker_and_keeps_the_legend_off_the_link(
        with_true):
    """One figure of a swinging, vibrating run: every text at 11 pt or more (15 px at 100 dpi,
    about the size of a browser's body text); the link panel's title states the magnification;
    its legend names every artist drawn on it and lies outside the panel (never over the link),
    while every frame's link lies inside the panel's limits; the bending panel draws the
    deflection across the link at true scale: at the tip, the tip node's transverse degree of
    freedom (the Hermite shape equals the nodal value at a node) in mm."""
    model = FlexibleLinkModel(LinkParameters())
    t, states = _run(model, 1.0)
    data = AnimationInput(t, states, t, states[:, model.q_index], np.array([0.0]),
                          np.array([math.radians(-5.0)]),
                          true_states=states * 0.9 if with_true else None,
                          title="scenario X: controller Y, plant Z")
    fig = LinkFigure(model.params, data, 20.0)
    try:
        fig.draw_state(float(t[500]), states[500], states[500] * 0.9 if with_true else None)
        fig.fig.canvas.draw()
        texts = [a for a in fig.fig.findobj(lambda a: hasattr(a, "get_fontsize"))
                 if getattr(a, "get_text", lambda: "")()]
        assert texts and min(a.get_fontsize() for a in texts) >= 11.0
        assert fig.fig._suptitle.get_text() == "scenario X: controller Y, plant Z"
        assert "deflection x20" in fig.ax_link.get_title()
        legend = fig.ax_link.get_legend()
        labels = [x.get_text() for x in legend.get_texts()]
        assert labels == (["hub", "rigid link, same angle", "true link", "estimated link", "tip"]
                          if with_true else ["hub", "rigid link, same angle", "link", "tip"])
        renderer = fig.fig.canvas.get_renderer()
        box, panel = legend.get_window_extent(renderer), fig.ax_link.get_window_extent(renderer)
        assert not box.overlaps(panel), (box, panel)
        (x0, x1), (z0, z1) = fig.ax_link.get_xlim(), fig.ax_link.get_ylim()
        for x in states[::10]:
            pts = fig.link_points(x)
            assert x0 <= pts[0].min() and pts[0].max() <= x1
            assert z0 <= pts[1].min() and pts[1].max() <= z1
        bend = fig.bend_line.get_ydata()
        assert bend[-1] == pytest.approx(states[500][3 * model.params.n_elements - 2] * 1e3,
                                         rel=1e-9)
        assert bend[0] == pytest.approx(0.0, abs=1e-12)        # clamped at the hub
        assert "true scale" in fig.ax_bend.get_ylabel()
    finally:
        fig.close()


def test_mp4_without_ffmpeg_is_refused_clearly(tmp_path):
    from matplotlib import animation
    if animation.writers.is_available("ffmpeg"):
        pytest.skip("ffmpeg is installed here")
    model = FlexibleLinkModel(LinkParameters())
    t, states = _run(model, 0.1)
    data = AnimationInput(t, states, t, states[:, 12], t[:1], states[:1, 12])
    with pytest.raises(ValueError, match="ffmpeg"):
        write_animation(tmp_path / "a.mp4", model.params, data)
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        write_animation(tmp_path / "a.avi", model.params, data)


def test_experiment_animate_writes_one_frame_every_20_ms(tmp_path):
    out = tmp_path / "run.gif"
    assert experiment_main(["--scenario", "test1", "--controllers", "lq", "--duration", "0.6",
                            "--no-progress", "--json", str(tmp_path / "m.json"),
                            "--animate", str(out)]) == 0
    with Image.open(out) as im:
        # 600 periods of 1 ms: samples at 0 .. 0.599 s -> frames at 0 .. 0.58 s: 30
        assert im.n_frames == 30
