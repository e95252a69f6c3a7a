"""scenario_node: plays timed hub-angle set-points on ``reference``.

Parameters: ``scenario`` (preset name ``test1`` | ``test2`` | ``lq-vs-mpc`` or a YAML/JSON file;
the definitions are those of the offline experiment, :mod:`flexlink_sim.scenarios`), ``duration`` (override, -1 = the scenario's own),
``exit_at_end``, ``start_on_first_sample``. The first set-point is published at once on a transient-local topic, so a
controller that starts later still gets it. Each later set-point is published when the node's
clock reaches its time: with ``use_sim_time`` that is the simulator's time (lock-step runs are
deterministic: the scenario's t = 0 is sim time 0); otherwise the wall-clock time since start,
or, with ``start_on_first_sample``, since the first ``joint_states`` sample arrived. That is what
a real-time plant needs: the hardware bridge publishes nothing while it measures the strain bias
(about 0.5 s) and the nodes take seconds to start, so a clock started with this node would play
the first step before the loop has run at all.

At the end of the scenario the node logs it and exits with code 0 (``exit_at_end``), which is
how ``flexlink-bringup`` knows the run is complete.

Run-time parameters, each of which takes effect at once:

- ``duration``: moves the end of the scenario (a value already passed ends it now);
- ``exit_at_end``: set it to true after the end and the node exits now; false keeps the node
  up after the last set-point, as a set-point server;
- ``set_point`` [rad]: a new value is published on ``reference`` at once, e.g.
  ``ros2 param set /scenario_node set_point 0.1``; the scenario's next step (if any) replaces it.
  The start-up value is not published (the scenario's first set-point is).

``scenario`` and ``start_on_first_sample`` are read-only: they decide the whole schedule at
start-up.
"""
from __future__ import annotations

import math
import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexlink_ros import qos, topics
from flexlink_ros.node_main import run
from flexlink_ros.params import ParameterSpec, declare_parameters

from flexlink_sim.scenarios import PRESETS, get_scenario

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
                  "(until the scenario's next step); the start-up value is not published",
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
        self._publisher = self.create_publisher(Float64, topics.REFERENCE, qos.REFERENCE)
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
            # The first set-point goes out at once (the controller needs it to answer the first
            # sample); the scenario's clock starts with that sample.
            points = self.scenario.steps
            while self._next < len(points) and points[self._next][0] <= 1e-9:
                self._publisher.publish(Float64(data=points[self._next][1]))
                self.get_logger().info(f"reference {points[self._next][1]:+.5f} rad "
                                       "(start set-point); waiting for the plant's first sample")
                self._next += 1
            self._sample_sub = self.create_subscription(
                JointState, topics.JOINT_STATES, self._on_first_sample, qos.SAMPLES)
        else:
            self._advance()

    def _on_parameters_changed(self, changed) -> None:
        if "set_point" in changed:
            q = float(changed["set_point"])
            self._publisher.publish(Float64(data=q))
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

    def _on_first_sample(self, _msg) -> None:
        if self._sample_sub is None:
            return                         # a sample already queued when we unsubscribed
        self.destroy_subscription(self._sample_sub)
        self._sample_sub = None
        self._t0 = self._now()
        self.get_logger().info("first plant sample: scenario clock started")
        self._advance()

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _advance(self) -> None:
        """Publish every set-point that is due, then wait (one-shot timer) for the next event."""
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        t = self._now() - self._t0
        points = self.scenario.steps
        # Same tolerance as the offline experiment (Scenario.reference): due at t + 1 ns >= ts.
        while self._next < len(points) and points[self._next][0] <= t + 1e-9:
            ts, q = points[self._next]
            self._publisher.publish(Float64(data=q))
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
