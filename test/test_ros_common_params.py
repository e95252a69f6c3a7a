"""Parameter range rejection in a real node process: at start-up (params file) and at run time
(a real set_parameters service call from another process)."""
import math

import pytest

from ros_process import NodeProcess, RosProbe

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


def test_run_time_out_of_range_rejected_and_node_keeps_running(tmp_path):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    with NodeProcess(["recorder_node", str(tmp_path / "b")]) as node, RosProbe() as probe:
        assert node.wait_for_output("recording"), node.output
        client = probe.node.create_client(SetParameters, "/recorder_node/set_parameters")
        assert probe.spin_until(lambda: client.service_is_ready())

        def set_param(name, value):
            kind = (ParameterType.PARAMETER_DOUBLE if isinstance(value, float)
                    else ParameterType.PARAMETER_STRING)
            pv = (ParameterValue(type=kind, double_value=value) if isinstance(value, float)
                  else ParameterValue(type=kind, string_value=value))
            future = client.call_async(SetParameters.Request(
                parameters=[Parameter(name=name, value=pv)]))
            assert probe.spin_until(future.done)
            return future.result().results[0]

        too_small = set_param("commit_period", 0.001)
        assert not too_small.successful
        assert "commit_period" in too_small.reason and "0.05" in too_small.reason
        nan = set_param("commit_period", math.nan)
        assert not nan.successful and "commit_period" in nan.reason
        choice = set_param("storage", "tape")
        assert not choice.successful and "one of 'sqlite3', 'mcap'" in choice.reason
        assert set_param("commit_period", 2.0).successful
        assert node.proc.poll() is None                # still running after the rejections
        assert node.stop() == 0
