"""Controllers as ROS users expect them (real processes over the real middleware):

- every controller setting is a parameter, changed at run time, validated as a whole (an
  invalid change is refused with the reason), and in force between two steps without a torque
  jump beyond the rate bound;
- ``stale_after_periods`` takes effect when changed;
- a default-QoS publisher of ``reference`` reaches the controller, and a controller started after
  the scenario player still gets the current set-point (``reference_trajectory``).

The controller is driven by estimates from the test: the link at rest in the equilibrium of
0.05 rad, so what it commands is known from the physics (about the holding torque), stamped
like a 1 ms plant (consecutive stamps 1 ms apart, as the controller's plant-period check
requires) starting 100 s in the past, with ``stale_after_periods`` at its maximum (1000 s) so the
test's own pace never makes them stale.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from support.ros_process import START_TIMEOUT_S, NodeProcess, RosProbe

pytestmark = pytest.mark.ros

Q_REF = 0.05            # rad; holding torque ~0.43 N m (Table I link, mounted below)
RATE_BOUND = 0.5        # N m per sample: torque_rate_max of config/mpc_test1.yaml and lq.yaml
PERIOD = 1e-3           # s: the nodes' default control_period
# Estimates never stale (the probe stamps them ~100 s back), statuses every 0.1 s (default
# 1 s): the tests wait on the controller's status counters.
CONTROLLER_ARGS = ("-p", "stale_after_periods:=1000000.0", "-p", "diagnostic_updater.period:=0.1")


def _rest_estimate(q=Q_REF):
    from flexlink_model import FlexibleLinkModel, LinkParameters
    from flexlink_ros import state_msg

    model = FlexibleLinkModel(LinkParameters())
    names = state_msg.state_names(model.n_elastic, ("torque_offset",))
    return model, names, np.append(model.equilibrium(q).x, 0.0)


class _Harness:
    """The probe's side of one controller: estimates out, commands and diagnostics in."""

    def __init__(self, probe: RosProbe, node: str):
        from diagnostic_msgs.msg import DiagnosticArray
        from rcl_interfaces.srv import SetParameters
        from std_msgs.msg import Float64

        from flexlink_ros import qos, state_msg
        from flexlink_common import topics

        self.probe, self.node = probe, node
        self.commands: list[float] = []
        self.diag: dict = {}
        n = probe.node
        n.create_subscription(Float64, topics.TORQUE_COMMAND,
                              lambda m: self.commands.append(m.data), qos.COMMAND)

        def on_diag(msg):
            for status in msg.status:
                if status.name.rstrip("/").endswith(node):
                    self.diag = {kv.key: kv.value for kv in status.values}
                    self.diag["_message"] = status.message

        n.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.DIAGNOSTICS)
        self.estimates = n.create_publisher(state_msg.LinkState, topics.ESTIMATED_STATE,
                                            qos.ESTIMATE)
        # The ROS default profile (reliable, volatile, depth 10), as a user's own tool has it.
        self.reference = n.create_publisher(Float64, topics.REFERENCE, 10)
        self.set_client = n.create_client(SetParameters, f"/{node}/set_parameters")
        self.model, self.names, self.x_rest = _rest_estimate()
        self.next_stamp = time.time() - 100.0
        self.published = 0

    def _publish_estimate(self) -> None:
        from flexlink_ros import state_msg
        self.estimates.publish(state_msg.encode_state(self.next_stamp, self.x_rest, self.names))
        self.next_stamp += PERIOD
        self.published += 1

    def settled(self) -> bool:
        """Whether the node's last status accounts for every estimate published (answered,
        stale, repeated, or before any set-point) and the probe holds every command it sent."""
        d = self.diag
        if "steps" not in d:
            return False
        accounted = sum(int(d[k]) for k in ("steps", "stale_estimates", "duplicate_estimates",
                                            "waiting_for_reference"))
        return accounted == self.published and len(self.commands) == int(d["steps"])

    def wait_matched(self, proc: NodeProcess) -> None:
        assert self.probe.wait_for_subscribers(self.estimates, timeout=START_TIMEOUT_S), proc.output
        assert self.probe.wait_for_subscribers(self.reference, timeout=START_TIMEOUT_S), proc.output
        assert proc.wait_for_output("ready", START_TIMEOUT_S), proc.output
        assert self.set_client.wait_for_service(timeout_sec=START_TIMEOUT_S), proc.output

    def first_command(self) -> float:
        """Publish estimates until one is answered (the set-point and the estimate travel on
        different topics, so the first estimates may arrive before the set-point), then wait
        until every one published is decided and its command here: several may be out before
        the first answer comes back, and the rest of the answers still on the way, which a
        later count would take for answers to later estimates. Returns the first command."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.commands and time.monotonic() < deadline:
            self._publish_estimate()
            self.probe.spin_until(lambda: bool(self.commands), 0.05)
        assert self.commands, "no command within the start timeout"
        assert self.probe.spin_until(self.settled, START_TIMEOUT_S), \
            (self.diag, self.published, len(self.commands))
        return self.commands[0]

    def step(self) -> float:
        """Publish the next estimate and wait for its command."""
        before = len(self.commands)
        self._publish_estimate()
        assert self.probe.spin_until(lambda: len(self.commands) == before + 1, START_TIMEOUT_S)
        return self.commands[-1]

    def set(self, **values):
        """Set parameters through the node's set_parameters service; the results."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        request = SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        future = self.set_client.call_async(request)
        assert self.probe.spin_until(future.done, START_TIMEOUT_S)
        return future.result().results


@pytest.mark.parametrize("node", ["mpc_node", "lq_node"])
def test_settings_change_at_run_time_within_the_rate_bound(node):
    from std_msgs.msg import Float64

    with NodeProcess([node, "--ros-args", *CONTROLLER_ARGS]) as proc, \
            RosProbe(f"{node}_tuning_probe") as probe:
        h = _Harness(probe, node)
        h.wait_matched(proc)
        h.reference.publish(Float64(data=Q_REF))
        h.first_command()
        holding = h.model.equilibrium(Q_REF).torque
        assert h.commands[-1] == pytest.approx(holding, abs=0.5)

        # Refused as a whole, with the reason; the node keeps its settings.
        (bad,) = h.set(torque_min=20.0)
        assert not bad.successful and "torque_min" in bad.reason, bad.reason
        (bad_type,) = h.set(q_weights=[1.0, 2.0, 3.0])
        assert not bad_type.successful and "q_weights" in bad_type.reason, bad_type.reason

        # A bound below the holding torque: visible in the very next commands once in force.
        limit = 0.2
        assert holding > limit + RATE_BOUND / 10
        (ok,) = h.set(torque_max=limit)
        assert ok.successful, ok.reason
        previous = h.commands[-1]
        steps = []
        deadline = time.monotonic() + START_TIMEOUT_S
        while int(h.diag.get("settings_changes", "0")) < 1 and time.monotonic() < deadline:
            steps.append(h.step())
        assert int(h.diag.get("settings_changes", "0")) == 1, h.diag
        steps += [h.step() for _ in range(5)]
        torques = np.array([previous] + steps)
        # Never a jump beyond the rate bound (QP tolerance 1e-5 N m on the MPC's increments).
        assert np.max(np.abs(np.diff(torques))) <= RATE_BOUND + 1e-5, torques
        assert torques[-1] <= limit + 1e-5, torques
        assert int(h.diag.get("settings_refused", "0")) == 2, h.diag


def test_stale_after_periods_takes_effect_when_changed():
    with NodeProcess(["lq_node", "--ros-args", *CONTROLLER_ARGS]) as proc, \
            RosProbe("lq_stale_change_probe") as probe:
        from std_msgs.msg import Float64
        h = _Harness(probe, "lq_node")
        h.wait_matched(proc)
        h.reference.publish(Float64(data=Q_REF))
        h.first_command()
        h.step()                 # about 100 s old: fresh within 1e6 periods
        (ok,) = h.set(stale_after_periods=10.0)
        assert ok.successful, ok.reason
        before = len(h.commands)
        h._publish_estimate()    # as old, now beyond 10 periods
        assert probe.spin_until(lambda: h.settled() and int(h.diag["stale_estimates"]) == 1,
                                START_TIMEOUT_S), (h.diag, h.published, len(h.commands))
        assert len(h.commands) == before, "a 100 s old estimate is stale at 10 periods"


def test_a_controller_started_after_the_scenario_player_gets_the_set_point():
    """The scenario player publishes its schedule transient-local; a controller that starts
    later answers the first estimate with the start set-point's holding torque."""
    import textwrap
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        scenario = Path(tmp) / "hold.yaml"
        scenario.write_text(textwrap.dedent(f"""\
            duration_s: 600
            steps:
              - {{t: 0.0, q_ref_deg: {math.degrees(Q_REF)}}}
            """))
        with NodeProcess(["scenario_node", "--ros-args", "-p", f"scenario:={scenario}",
                          "-p", "exit_at_end:=false"]) as player:
            assert player.wait_for_output("set-points over", START_TIMEOUT_S), player.output
            with NodeProcess(["lq_node", "--ros-args", *CONTROLLER_ARGS]) as proc, \
                    RosProbe("late_controller_probe") as probe:
                h = _Harness(probe, "lq_node")
                h.wait_matched(proc)
                assert proc.wait_for_output("reference trajectory", START_TIMEOUT_S), proc.output
                torque = h.first_command()
                holding = h.model.equilibrium(Q_REF).torque
                # The LQ's first answer at rest in the set-point's equilibrium is the holding
                # torque within its rate bound from the start torque (the equilibrium torque at
                # the estimated angle, the same one here).
                assert torque == pytest.approx(holding, abs=1e-6)


def _call(probe, node_name: str, srv_type, service: str, request):
    client = probe.node.create_client(srv_type, f"/{node_name}/{service}")
    assert client.wait_for_service(timeout_sec=START_TIMEOUT_S)
    future = client.call_async(request)
    assert probe.spin_until(future.done, START_TIMEOUT_S)
    return future.result()


def test_a_request_with_several_values_is_applied_all_or_nothing_and_ranges_are_described():
    """Issue 30: both torque bounds in one SetParameters request were half applied (the first
    in force, the second refused while the first was being built in, leaving [-10, 1]). Both
    services now apply a request as a whole: a valid pair is in force together, a pair with one
    bad value changes nothing. The settings' ranges are in the descriptors (a plain rclpy
    client, what `ros2 param describe` calls). lq_node: the same base class as mpc_node."""
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParametersAtomically
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64

    node = "lq_node"
    with NodeProcess([node, "--ros-args", *CONTROLLER_ARGS]) as proc, \
            RosProbe("all_or_nothing_probe") as probe:
        h = _Harness(probe, node)
        h.wait_matched(proc)
        h.reference.publish(Float64(data=Q_REF))
        h.first_command()

        def bounds():
            reply = _call(probe, node, GetParameters, "get_parameters",
                          GetParameters.Request(names=["torque_min", "torque_max"]))
            return [v.double_value for v in reply.values]

        def set_atomically(**values):
            request = SetParametersAtomically.Request(parameters=[
                Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
            return _call(probe, node, SetParametersAtomically, "set_parameters_atomically",
                         request).result

        # One request, two values: both in force, one settings change.
        results = h.set(torque_min=-1.0, torque_max=1.0)
        assert [r.successful for r in results] == [True, True], [r.reason for r in results]
        assert bounds() == [-1.0, 1.0]
        deadline = time.monotonic() + START_TIMEOUT_S
        while int(h.diag.get("settings_changes", "0")) < 1 and time.monotonic() < deadline:
            h.step()
        assert int(h.diag.get("settings_changes", "0")) == 1, h.diag

        # One bad value (torque_max below the new torque_min): nothing applied, both refused
        # with the reason; the same through SetParametersAtomically.
        results = h.set(torque_min=-0.5, torque_max=-2.0)
        assert not any(r.successful for r in results), [r.reason for r in results]
        assert all("nothing applied" in r.reason and "torque_min" in r.reason
                   for r in results), [r.reason for r in results]
        assert bounds() == [-1.0, 1.0]
        atomic = set_atomically(torque_min=-0.5, torque_max=-2.0)
        assert not atomic.successful and "torque_min" in atomic.reason, atomic.reason
        assert bounds() == [-1.0, 1.0]
        atomic = set_atomically(torque_min=-2.0, torque_max=2.0)
        assert atomic.successful, atomic.reason
        assert bounds() == [-2.0, 2.0]
        # An unknown name in the request: nothing applied either.
        results = h.set(torque_min=-3.0, torque_maxx=3.0)
        assert not any(r.successful for r in results), [r.reason for r in results]
        assert bounds() == [-2.0, 2.0]

        described = _call(probe, node, DescribeParameters, "describe_parameters",
                          DescribeParameters.Request(names=["r_weight", "torque_rate_max"]))
        for d in described.descriptors:
            assert d.type == ParameterType.PARAMETER_DOUBLE
            (rng,) = d.floating_point_range
            assert rng.from_value == 0.0 and math.isinf(rng.to_value), (d.name, rng)
