"""flexlink-report on real rosbag2 files (written with rosbags, read back through the report):
the metrics must be exactly step_metrics of the signals that went into the bag."""
import json
import math

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from flexlink_bringup.report_cli import main as report_main
from flexlink_bringup.report_cli import make_report
from flexlink_control.metrics import step_metrics
from flexlink_control.run_data import link_vibration_dwell_s
from flexlink_model import LinkParameters

TS = get_typestore(Stores.ROS2_JAZZY)
DT = 1e-3
N = 2000


def _signals():
    t = np.arange(N) * DT
    q_ref = np.where(t >= 0.5, math.radians(5.0), 0.0)
    # second-order-like step response with a small overshoot
    tau = np.clip(t - 0.5, 0.0, None)
    q = math.radians(5.0) * (1 - np.exp(-tau / 0.1) * np.cos(8 * tau)) * (t >= 0.5)
    torque = 0.5 * np.gradient(q, DT)
    strain = 1e-5 * np.exp(-tau / 0.3) * np.sin(40 * tau)
    return t, q, q_ref, torque, strain


def _write_bag(path, ns="", storage=StoragePlugin.SQLITE3, t0_ns=0):
    t, q, q_ref, torque, strain = _signals()
    Time = TS.types["builtin_interfaces/msg/Time"]
    Header = TS.types["std_msgs/msg/Header"]
    JointState = TS.types["sensor_msgs/msg/JointState"]
    Float64 = TS.types["std_msgs/msg/Float64"]
    with Writer(path, version=9, storage_plugin=storage) as w:
        c = {name: w.add_connection(f"{ns}/{name}", typ, typestore=TS) for name, typ in (
            ("joint_states", "sensor_msgs/msg/JointState"), ("strain", "std_msgs/msg/Float64"),
            ("reference", "std_msgs/msg/Float64"), ("estimated_strain", "std_msgs/msg/Float64"))}
        w.write(c["reference"], 0, TS.serialize_cdr(Float64(data=0.0), "std_msgs/msg/Float64"))
        for k in range(N):
            ns_t = t0_ns + int(round(t[k] * 1e9))
            if k == 500:
                w.write(c["reference"], ns_t, TS.serialize_cdr(
                    Float64(data=float(q_ref[k])), "std_msgs/msg/Float64"))
            sec, nsec = divmod(ns_t, 10**9)
            js = JointState(header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=""),
                            name=["hub"], position=np.array([q[k]]), velocity=np.array([0.0]),
                            effort=np.array([torque[k]]))
            w.write(c["joint_states"], ns_t, TS.serialize_cdr(js, "sensor_msgs/msg/JointState"))
            w.write(c["strain"], ns_t, TS.serialize_cdr(Float64(data=float(strain[k])),
                                                        "std_msgs/msg/Float64"))


# A real-time bag is stamped in epoch time (the wall clock), a lock-step one in sim time from 0:
# the metrics count from the first sample in both.
EPOCH_NS = 1_797_453_444_780_000_000


@pytest.mark.parametrize("storage,t0_ns", [(StoragePlugin.SQLITE3, 0), (StoragePlugin.MCAP, 0),
                                           (StoragePlugin.SQLITE3, EPOCH_NS)])
def test_metrics_equal_step_metrics_of_the_recorded_signals(tmp_path, storage, t0_ns):
    bag = tmp_path / "bag"
    _write_bag(bag, ns="/rig2", storage=storage, t0_ns=t0_ns)
    files = make_report(bag, tmp_path / "report")
    assert [f.name for f in files] == ["metrics.json", "response.png"]
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    t, q, q_ref, torque, strain = _signals()
    p = LinkParameters()
    expected = step_metrics(t, q, q_ref, torque, strain, torque_limit=p.torque_limit,
                            strain_band=0.070 / p.strain_gauge_gain,
                            vibration_dwell_s=link_vibration_dwell_s(p))
    # Every step's fields too (one step here); the bag stores float64 and ns stamps: times
    # come back to 1 ns, values exactly.
    assert len(metrics["steps"]) == len(expected["steps"]) == 1
    pairs = [(metrics, expected)] + list(zip(metrics["steps"], expected["steps"]))
    for got, want in pairs:
        for key, value in want.items():
            if key == "steps":
                continue
            if value is None:
                assert got[key] is None, key
            elif isinstance(value, str):          # oscillation_judged_on: a signal's name
                assert got[key] == value, key
            else:
                assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
    assert metrics["overshoot_pct"] > 0 and metrics["rise_time_s"] > 0   # a real step was seen
    assert metrics["bag"]["namespace"] == "/rig2" and metrics["bag"]["samples"] == N
    assert metrics["bag"]["start_time_s"] == pytest.approx(t0_ns * 1e-9, abs=1e-6)


def test_cli_reports_bad_bags_clearly(tmp_path, capsys):
    assert report_main([str(tmp_path / "nothing")]) == 2
    assert "no metadata.yaml" in capsys.readouterr().err
    bag = tmp_path / "other"
    with Writer(bag, version=9) as w:
        w.add_connection("/chatter", "std_msgs/msg/String", typestore=TS)
    assert report_main([str(bag)]) == 2
    assert "no joint_states topic" in capsys.readouterr().err


def test_bag_without_a_required_topic_gets_a_clear_error(tmp_path, capsys):
    """No traceback: the message names the missing topic, what it is for, and what the bag has."""
    Float64 = TS.types["std_msgs/msg/Float64"]
    bag = tmp_path / "no_reference"
    with Writer(bag, version=9) as w:
        c = w.add_connection("/strain", "std_msgs/msg/Float64", typestore=TS)
        w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=TS)
        w.write(c, 0, TS.serialize_cdr(Float64(data=0.0), "std_msgs/msg/Float64"))
    assert report_main([str(bag)]) == 2
    err = capsys.readouterr().err
    assert "no messages on joint_states topic" in err and "/strain (1)" in err
    assert "Traceback" not in err
    bag2 = tmp_path / "no_ref"
    _write_bag(bag2)
    import sqlite3
    db = next(bag2.glob("*.db3"))
    # Remove the reference messages and topic from a complete bag (metadata too).
    with sqlite3.connect(db) as conn:
        conn.execute("DELETE FROM messages WHERE topic_id IN "
                     "(SELECT id FROM topics WHERE name='/reference')")
        conn.execute("DELETE FROM topics WHERE name='/reference'")
    meta = bag2 / "metadata.yaml"
    import yaml
    data = yaml.safe_load(meta.read_text())
    info = data["rosbag2_bagfile_information"]
    info["topics_with_message_count"] = [
        x for x in info["topics_with_message_count"]
        if x["topic_metadata"]["name"] != "/reference"]
    meta.write_text(yaml.safe_dump(data))
    assert report_main([str(bag2)]) == 2
    err = capsys.readouterr().err
    assert "no reference or reference_trajectory topic (the set-point" in err


# ------------------------------------------------------------------ the report's figures
def _series_with_solve_times(period_s=1e-3):
    """The signals of _signals as a RunSeries, with an LQ node's 1 Hz solve-time summaries."""
    from flexlink_bringup.bag_series import RunSeries
    t, q, q_ref, torque, strain = _signals()
    diag = {"/lq_node": {"solve_time.p50": [(1.0, 20e-6), (2.0, 21e-6)],
                         "solve_time.p99": [(1.0, 60e-6), (2.0, 70e-6)],
                         "solve_time.max": [(1.0, 90e-6), (2.0, 95e-6)],
                         "solve_time.target": [(1.0, period_s), (2.0, period_s)]}}
    return RunSeries(t, q, torque, strain, t, np.array([0.0, 0.5]), np.array([0.0, q_ref[-1]]),
                     t, torque, t, strain, t, diagnostics=diag)


def _legend(ax):
    return [text.get_text() for text in ax.get_legend().get_texts()]


def _span(patch) -> tuple[float, float]:
    """(lowest, highest) data y of an axhspan."""
    ys = patch.get_patch_transform().transform(patch.get_path().vertices)[:, 1]
    return float(ys.min()), float(ys.max())


def test_the_report_figures_name_the_run_and_draw_every_target_with_a_legend(tmp_path):
    """Both figures: the title names the scenario, controller, estimator and plant (and, in
    red, what cut the run short); every line and band has a legend entry; the targets are
    where the metrics put them: the settling band +-2 % of the last step (0 -> 5 deg: 4.9 to
    5.1 deg), the actuator limit +-L, the vibration band +-70 mV / gauge gain about the final
    mean, the control period as the solve-time deadline. Sizes read back from the PNGs."""
    import matplotlib.pyplot as plt
    from PIL import Image

    from flexlink_bringup.report_cli import response_figure, solve_time_figure
    from flexlink_bringup.run_status import RunStatus, mark_bag
    link = LinkParameters()
    series = _series_with_solve_times()
    status = RunStatus("interrupted", "interrupted by SIGINT", 130,
                       {"scenario": "test1", "controller": "lq", "estimator": "kalman",
                        "plant": "sim"})
    fig = response_figure(series, status, link)
    try:
        title = fig._suptitle.get_text()
        assert "scenario test1" in title and "controller lq" in title
        assert "estimator kalman" in title and "plant sim" in title
        assert "INTERRUPTED" in title and fig._suptitle.get_color() == "firebrick"
        angle, torque, strain = fig.axes
        assert _legend(angle) == ["hub angle q", "set-point", "settling band (±2 % of the last step)"]
        assert _span(angle.patches[0]) == pytest.approx((4.9, 5.1), abs=1e-9)
        assert _legend(torque) == ["applied", "commanded", f"torque limit ±{link.torque_limit:g} N m"]
        limits = sorted(line.get_ydata()[0] for line in torque.lines[2:])
        assert limits == [-link.torque_limit, link.torque_limit]
        assert _legend(strain)[0] == "measured" and _legend(strain)[2] == "estimated"
        assert _legend(strain)[1].startswith("vibration band (±70 mV")
        half = 0.070 / link.strain_gauge_gain * 1e6
        final = series.strain[series.t >= series.t[-1] - 0.5].mean() * 1e6
        assert _span(strain.patches[0]) == pytest.approx((final - half, final + half), rel=1e-9)
    finally:
        plt.close(fig)
    fig = solve_time_figure(series, status)
    try:
        assert "controller lq" in fig._suptitle.get_text()
        (ax,) = fig.axes
        assert _legend(ax) == ["p50", "p99", "max", "control period 1 ms (the deadline)"]
        assert list(ax.lines[-1].get_ydata()) == [1.0, 1.0]           # [ms]
    finally:
        plt.close(fig)
    # Through make_report: the bag's own status gives the title, and the PNGs have their size.
    bag = tmp_path / "bag"
    _write_bag(bag)
    mark_bag(bag, status)
    files = make_report(bag, tmp_path / "report")
    with Image.open(files[1]) as im:
        assert im.size == (900, 800)           # 9 x 8 in at 100 dpi


def test_a_bag_without_a_run_status_says_so_in_the_title():
    import matplotlib.pyplot as plt

    from flexlink_bringup.report_cli import response_figure
    fig = response_figure(_series_with_solve_times())
    try:
        assert fig._suptitle.get_text() == ("flexlink run: controller lq, plant unknown (the bag "
                                            "holds no run status)")
    finally:
        plt.close(fig)
