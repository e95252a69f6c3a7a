"""Parameter range rejection in a real node process: at start-up (params file) and at run time
(a real set_parameters service call from another process)."""
import math

import pytest

from support.ros_process import NodeProcess, RosProbe

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]


def test_out_of_range_params_file_stops_node_with_clear_message(tmp_path):
    params = tmp_path / "bad.yaml"
    params.write_text("scenario_node:\n  ros__parameters:\n    duration: 1.0e9\n")
    with NodeProcess(["scenario_node", "--ros-args", "--params-file", str(params)]) as node:
        assert node.wait() == 2
    assert "parameter 'duration' = 1000000000.0 is out of range" in node.output
    assert "[-1.0, 86400.0]" in node.output


def test_bad_choice_at_start_up(tmp_path):
    with NodeProcess(["recorder_node", str(tmp_path / "b"), "--ros-args",
                      "-p", "storage:=tape"]) as node:
        assert node.wait() == 2
    assert "parameter 'storage' = 'tape' is not allowed: must be one of 'sqlite3', 'mcap'" \
        in node.output


def _param_setter(probe, node_name):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    client = probe.node.create_client(SetParameters, f"/{node_name}/set_parameters")
    assert probe.spin_until(lambda: client.service_is_ready())

    def set_param(name, value, ends=None):
        """The result of setting ``name``; with ``ends`` (the node's process), None when the
        process ended before its reply came (it may: the change ends it, and the reply can
        still be in flight when the process exits)."""
        if isinstance(value, bool):
            pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
        elif isinstance(value, float):
            pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        else:
            pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
        future = client.call_async(SetParameters.Request(
            parameters=[Parameter(name=name, value=pv)]))
        assert probe.spin_until(lambda: future.done()
                                or (ends is not None and ends.poll() is not None))
        return future.result().results[0] if future.done() else None
    return set_param


LONG_SCENARIO = "steps:\n  - {t: 0.0, q_ref_deg: 0.0}\n  - {t: 500.0, q_ref_deg: 5.0}\nduration_s: 600.0\n"


def test_run_time_out_of_range_rejected_and_node_keeps_running(tmp_path):
    scenario = tmp_path / "long.yaml"
    scenario.write_text(LONG_SCENARIO)
    with NodeProcess(["scenario_node", "--ros-args", "-p", f"scenario:={scenario}"]) as node, \
            RosProbe() as probe:
        assert node.wait_for_output("set-points over"), node.output
        set_param = _param_setter(probe, "scenario_node")
        too_small = set_param("duration", -5.0)
        assert not too_small.successful
        assert "duration" in too_small.reason and "-1.0" in too_small.reason
        nan = set_param("duration", math.nan)
        assert not nan.successful and "duration" in nan.reason
        read_only = set_param("scenario", "test2")   # cannot take effect mid-run: refused
        assert not read_only.successful and "read-only" in read_only.reason
        assert node.proc.poll() is None                # still running after the rejections
        assert node.stop() == 0


def test_scenario_player_parameters_take_effect_at_run_time(tmp_path):
    """The schedule is published once; set_point publishes a new one at once (replacing the
    rest); exit_at_end and duration change when the node ends."""
    from trajectory_msgs.msg import JointTrajectory

    from flexlink_ros import qos, reference_msg
    from flexlink_common import topics
    scenario = tmp_path / "long.yaml"
    scenario.write_text(LONG_SCENARIO)
    with NodeProcess(["scenario_node", "--ros-args", "-p", f"scenario:={scenario}",
                      "-p", "exit_at_end:=false"]) as node, RosProbe() as probe:
        schedules = []       # set-points of each reference_trajectory message
        probe.node.create_subscription(
            JointTrajectory, topics.REFERENCE_TRAJECTORY,
            lambda m: schedules.append(reference_msg.decode_schedule(m)[2]),
            qos.REFERENCE_TRAJECTORY)
        assert probe.spin_until(lambda: len(schedules) == 1), schedules
        assert schedules[0] == [0.0, pytest.approx(math.radians(5.0))], schedules
        set_param = _param_setter(probe, "scenario_node")
        assert not set_param("set_point", 4.0).successful      # outside [-pi, pi]
        assert set_param("set_point", 0.1).successful
        assert probe.spin_until(lambda: len(schedules) == 2), schedules
        assert schedules[1] == [0.1]
        assert set_param("duration", 0.0).successful           # the end moves to now
        assert node.wait_for_output("ended at"), node.output
        assert node.proc.poll() is None                         # exit_at_end is false
        # After the end: exit now. The process can end before its reply has reached us (the
        # reply is then lost with it), so the exit is the condition; a reply that did come must
        # say the change was taken.
        result = set_param("exit_at_end", True, ends=node.proc)
        assert result is None or result.successful, result
        assert node.wait(30) == 0, node.output
    assert len(schedules) == 2                                  # nothing else was published


def test_diagnostics_period_sets_the_status_rate_and_is_fixed_at_start_up():
    """``diagnostic_updater.period`` (every node; the name diagnostic_updater uses) sets how
    often the node's status comes. Judged on the statuses' own header stamps (the node's wall
    clock when each was made): rclpy keeps a timer on its schedule when a callback runs late,
    so the median gap stays at the period on a loaded machine; the default (1 s) would put it
    at 1 s, beyond the 0.3 s bound. A change at run time cannot re-make the timer: refused."""
    import numpy as np
    from diagnostic_msgs.msg import DiagnosticArray

    from flexlink_ros import qos
    from flexlink_common import topics
    stamps = []

    def on_diag(msg):
        if any(s.name.rstrip("/").endswith("estimator_node") for s in msg.status):
            stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    with NodeProcess(["estimator_node", "--ros-args", "-p", "diagnostic_updater.period:=0.1"]) \
            as node, RosProbe() as probe:
        probe.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag,
                                       qos.DIAGNOSTICS)
        assert probe.spin_until(lambda: len(stamps) >= 11, 60.0), (stamps, node.output)
        gap = float(np.median(np.diff(stamps[-11:])))
        assert 0.05 <= gap <= 0.3, stamps
        result = _param_setter(probe, "estimator_node")("diagnostic_updater.period", 0.5)
        assert not result.successful and "read-only" in result.reason.lower(), result.reason
