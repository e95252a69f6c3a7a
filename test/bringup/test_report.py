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
