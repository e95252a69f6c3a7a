"""scenario_node: plays timed hub-angle set-points on ``reference_trajectory``.

Parameters: ``scenario`` (preset name ``test1`` | ``test2`` | ``lq-vs-mpc`` or a YAML/JSON file;
the definitions are those of the offline experiment, :mod:`flexlink_control.scenarios`), ``duration`` (override, -1 = the scenario's own),
``exit_at_end``, ``start_on_first_sample``. The whole schedule is published once, as a
``trajectory_msgs/JointTrajectory`` (:mod:`flexlink_ros.reference_msg`) on a transient-local
topic, so a controller that starts later still gets it; each set-point is in force from its
time on, by the stamps of the samples, so a lock-step run applies every change at the same
sample whatever order messages arrive in. The scenario's t = 0 is: with ``use_sim_time``, sim
time 0 (the simulator starts there); otherwise the start of this node or, with
``start_on_first_sample``, the stamp of the first ``joint_states`` sample. That is what a
real-time plant needs: the hardware bridge publishes nothing while it measures the strain bias
and the nodes take seconds to start, so a clock started with this node would play the first
step before the loop has run at all. Until that first sample, only the start set-point is
published (in force for every sample).

At the end of the scenario the node logs it and exits with code 0 (``exit_at_end``), which is
how ``flexlink-bringup`` knows the run is complete.

Run-time parameters, each of which takes effect at once:

- ``duration``: moves the end of the scenario (a value already passed ends it now);
- ``exit_at_end``: set it to true after the end and the node exits now; false keeps the node
  up after the last set-point, as a set-point server;
- ``set_point`` [rad]: a new value is published at once on ``reference_trajectory`` (in force
  from the next sample, transient-local like the schedule), e.g.
  ``ros2 param set /scenario_node set_point 0.1``; it replaces the scenario's remaining steps.
  The start-up value is not published (the scenario's first set-point is).

``scenario`` and ``start_on_first_sample`` are read-only: they decide the whole schedule at
start-up.
"""
from __future__ import annotations

import math
import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from flexlink_ros import qos, reference_msg
from flexlink_common import topics
from flexlink_ros.node_main import run
from flexlink_ros.readiness import announce_ready
from flexlink_ros.params import ParameterSpec, declare_parameters

from flexlink_control.scenarios import PRESETS, get_scenario

__all__ = ["ScenarioNode", "main"]

PARAMETERS = [
    ParameterSpec("scenario", "test1",
                  f"preset ({', '.join(PRESETS)}) or path of a scenario YAML file",
                  read_only=True),
    ParameterSpec("duration", -1.0, "scenario length override [s]; -1 uses the scenario's own; "
                  "at run time it moves the end", min_value=-1.0, max_value=86400.0),
    ParameterSpec("exit_at_end", True, "exit with code 0 when the scenario ends (set at run "
                  "time after the end: exit now)"),
    ParameterSpec("set_point", 0.0, "run time: publish this hub-angle set-point [rad] at once "
                  "(it replaces the scenario's remaining steps); the start-up value is not published",
                  min_value=-math.pi, max_value=math.pi),
    ParameterSpec("start_on_first_sample", False,
                  "wall-clock runs: the scenario's t = 0 is the arrival of the first joint_states "
                  "sample (the plant is running), not the start of this node", read_only=True),
]


class ScenarioNode(Node):
    """Publishes the scenario's set-points at their times, then finishes."""

    def __init__(self, **node_kwargs):
        super().__init__("scenario_node", **node_kwargs)
        values = declare_parameters(self, PARAMETERS, on_change=self._on_parameters_changed)
        self.scenario = get_scenario(values["scenario"])
        self._ended = False
        self.duration = values["duration"] if values["duration"] >= 0 else self.scenario.duration_s
        self.exit_at_end = values["exit_at_end"]
        self.exit_code = None
        self._publisher = self.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY,
                                                qos.REFERENCE_TRAJECTORY)
        use_sim_time = self.get_parameter("use_sim_time").value
        # Sim time: scenario t = sim time (the simulator starts at 0). Wall clock: t = since now,
        # or since the first sample.
        self._t0 = 0.0 if use_sim_time else self._now()
        self._next = 0          # index of the next set-point to publish
        self._timer = None
        self._sample_sub = None
        wait_for_plant = values["start_on_first_sample"] and not use_sim_time
        self.get_logger().info(
            f"scenario {self.scenario.name!r}: {len(self.scenario.steps)} set-points over "
            f"{self.duration:g} s ({'sim' if use_sim_time else 'wall-clock'} time"
            f"{', from the first plant sample' if wait_for_plant else ''})")
        if wait_for_plant:
            # The start set-point goes out at once (the controller needs it to answer the first
            # sample); the schedule starts with that sample's stamp.
            q0 = self.scenario.steps[0][1]
            self._publisher.publish(reference_msg.constant_message(q0))
            self.get_logger().info(f"reference {q0:+.5f} rad (start set-point); waiting for the "
                                   "plant's first sample")
            self._sample_sub = self.create_subscription(
                JointState, topics.JOINT_STATES, self._on_first_sample, qos.SAMPLES)
        else:
            self._publish_schedule(self._t0)
            self._advance()
        announce_ready(self)

    def _publish_schedule(self, start: float) -> None:
        self._publisher.publish(reference_msg.schedule_message(start, self.scenario.steps))

    def _on_parameters_changed(self, changed) -> None:
        if "set_point" in changed:
            q = float(changed["set_point"])
            self._publisher.publish(reference_msg.constant_message(q))
            self.get_logger().info(f"reference {q:+.5f} rad (set_point parameter)")
        if "exit_at_end" in changed:
            self.exit_at_end = bool(changed["exit_at_end"])
            if self._ended and self.exit_at_end:
                self.exit_code = 0
        if "duration" in changed:
            value = float(changed["duration"])
            self.duration = value if value >= 0 else self.scenario.duration_s
            if not self._ended and self._sample_sub is None:
                self._advance()          # reschedule: the end may now come earlier or later

    def _on_first_sample(self, msg) -> None:
        if self._sample_sub is None:
            return                         # a sample already queued when we unsubscribed
        self.destroy_subscription(self._sample_sub)
        self._sample_sub = None
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self._publish_schedule(stamp)
        # The node's clock runs from now on; the schedule itself is in sample stamps.
        self._t0 = min(self._now(), stamp)
        self.get_logger().info("first plant sample: scenario clock started")
        self._advance()

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _advance(self) -> None:
        """Log every set-point that is due (the schedule itself is already out), then wait
        (one-shot timer) for the next event or the end."""
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        t = self._now() - self._t0
        points = self.scenario.steps
        # Same tolerance as the offline experiment (Scenario.reference): due at t + 1 ns >= ts.
        while self._next < len(points) and points[self._next][0] <= t + 1e-9:
            ts, q = points[self._next]
            self.get_logger().info(f"t = {t:.3f} s: reference {q:+.5f} rad (scheduled {ts:g} s)")
            self._next += 1
        if t >= self.duration:
            self._ended = True
            self.get_logger().info(f"scenario {self.scenario.name!r} ended at t = {t:.3f} s")
            if self.exit_at_end:
                self.exit_code = 0
            return
        due = points[self._next][0] if self._next < len(points) else self.duration
        self._timer = self.create_timer(max(due - t, 1e-6), self._advance)


def main(args=None) -> int:
    # The single-threaded executor: this node creates a one-shot timer per set-point at run
    # time, which the EventsExecutor is not trusted with (see flexlink_ros/node_main.py); it is
    # not on the loop's path.
    return run(ScenarioNode, args, default_executor="single")


if __name__ == "__main__":
    sys.exit(main())
