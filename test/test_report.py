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


def _write_bag(path, ns="", storage=StoragePlugin.SQLITE3):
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
            ns_t = int(round(t[k] * 1e9))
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


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_metrics_equal_step_metrics_of_the_recorded_signals(tmp_path, storage):
    bag = tmp_path / "bag"
    _write_bag(bag, ns="/rig2", storage=storage)
    files = make_report(bag, tmp_path / "report")
    assert [f.name for f in files] == ["metrics.json", "response.png"]
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    t, q, q_ref, torque, strain = _signals()
    p = LinkParameters()
    expected = step_metrics(t, q, q_ref, torque, strain, torque_limit=p.torque_limit,
                            strain_band=0.070 / p.strain_gauge_gain)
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
            else:
                assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
    assert metrics["overshoot_pct"] > 0 and metrics["rise_time_s"] > 0   # a real step was seen
    assert metrics["bag"]["namespace"] == "/rig2" and metrics["bag"]["samples"] == N


def test_cli_reports_bad_bags_clearly(tmp_path, capsys):
    assert report_main([str(tmp_path / "nothing")]) == 2
    assert "no metadata.yaml" in capsys.readouterr().err
    bag = tmp_path / "other"
    with Writer(bag, version=9) as w:
        w.add_connection("/chatter", "std_msgs/msg/String", typestore=TS)
    assert report_main([str(bag)]) == 2
    assert "no joint_states topic" in capsys.readouterr().err
