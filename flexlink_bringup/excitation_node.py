"""excitation_node: runs one identification experiment in place of the estimator and controller.

It answers each ``joint_states`` sample of the plant (sim or hw) with a ``torque_command``: the
hold around the operating angle plus the experiment's excitation
(:class:`flexlink_sim.identification.ExcitationPolicy`, the policy the offline experiment runs),
so a recorded run commands what the offline one would for the same samples. The plant paces
the run (lock-step or real time); this node is event-driven by its samples. Sample k is the
one stamped k control periods after the first sample this node sees.

- A sample whose stamp was answered already (the lock-step simulator re-publishes a sample it
  got no command for in time) is answered with the same command again, never a new one; an
  older stamp is ignored.
- A hub angle beyond +-``HUB_LIMIT_DEG`` ends the experiment with an error (exit code 1): no
  further command, so the plant's watchdog (hardware, real-time simulator) applies zero torque.
- After the last sample of the experiment the node logs it, stops commanding and exits with
  code 0 (``exit_at_end``), which is how ``flexlink-bringup --experiment`` knows the run is done.

The bridge's limits stay in force: the plant checks and clamps every command as it does a
controller's.
"""
from __future__ import annotations

import math
import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexlink_ros import qos
from flexlink_common import topics
from flexlink_ros.node_main import run
from flexlink_ros.readiness import announce_ready
from flexlink_ros.params import (LINK_PARAMETERS_FILE, ParameterConfigError, ParameterSpec,
                                 declare_parameters)

from flexlink_sim.identification import HUB_LIMIT_DEG, KINDS, ExcitationPolicy, Experiment

__all__ = ["ExcitationNode", "main"]

PARAMETERS = [
    LINK_PARAMETERS_FILE,
    ParameterSpec("control_period", 1.0e-3, "sample period [s] (same as the plant's)",
                  min_value=1.0e-4, max_value=0.1, read_only=True),
    ParameterSpec("kind", "chirp", "experiment: decay (a tap, then the hold alone), chirp "
                  "(log sine sweep f0_hz..f1_hz), prbs (bit rate f1_hz) or ramps (the hold's set-point "
                  "at two speeds each way)", choices=KINDS,
                  read_only=True),
    ParameterSpec("q_op_deg", 0.0, "operating angle the hold keeps [deg]",
                  min_value=-HUB_LIMIT_DEG, max_value=HUB_LIMIT_DEG, read_only=True),
    ParameterSpec("duration", 6.0, "experiment length [s]", min_value=0.5, max_value=600.0,
                  read_only=True),
    ParameterSpec("f0_hz", 0.3, "chirp start frequency [Hz]", min_value=1e-3, max_value=500.0,
                  read_only=True),
    ParameterSpec("f1_hz", 60.0, "chirp end frequency / PRBS bit rate [Hz]", min_value=1e-3,
                  max_value=500.0, read_only=True),
    ParameterSpec("pulse_s", 0.01, "decay: length of the tap [s]", min_value=1e-4,
                  max_value=600.0, read_only=True),
    ParameterSpec("amplitude", -1.0, "excitation amplitude [N m]; -1: chosen from the link "
                  "(hub within +-20 deg, strain within the gauge's range, hold + its feedback + "
                  "excitation within 80 % of the torque limit)", min_value=-1.0,
                  max_value=1e3, read_only=True),
    ParameterSpec("seed", 1, "PRBS start state", min_value=1, max_value=511, read_only=True),
    ParameterSpec("exit_at_end", True, "exit with code 0 after the experiment's last sample"),
]


class ExcitationNode(Node):
    """Hold + excitation behind ``joint_states`` -> ``torque_command``."""

    def __init__(self, **node_kwargs):
        super().__init__("excitation_node", **node_kwargs)
        from flexlink_model import FlexibleLinkModel, link_parameters
        p = declare_parameters(self, PARAMETERS)
        self.exit_code = None
        self._exit_at_end = p["exit_at_end"]
        self._period = p["control_period"]
        try:
            exp = Experiment(p["kind"], q_op_deg=p["q_op_deg"], duration_s=p["duration"],
                             f0_hz=p["f0_hz"], f1_hz=p["f1_hz"], pulse_s=p["pulse_s"],
                             amplitude_nm=None if p["amplitude"] < 0 else p["amplitude"],
                             seed=p["seed"])
            self._policy = ExcitationPolicy(
                FlexibleLinkModel(link_parameters(p["link_parameters_file"])), exp, self._period)
        except ValueError as exc:
            raise ParameterConfigError(f"excitation_node parameters: {exc}") from None
        self._t0 = None            # stamp of sample 0 [s]
        self._last = None          # (k, command) of the newest answered sample
        self._done = False
        self._publisher = self.create_publisher(Float64, topics.TORQUE_COMMAND,
                                                qos.publisher_profile(qos.COMMAND))
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_sample, qos.SAMPLES)
        self.get_logger().info(
            f"excitation ready: {exp.kind} at {exp.q_op_deg:g} deg for {exp.duration_s:g} s, "
            f"amplitude {self._policy.amplitude:.4g} N m, {self._policy.samples} samples")
        announce_ready(self, experiment=exp.kind)

    def _on_sample(self, msg: JointState) -> None:
        if self._done or not msg.position:
            return
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if self._t0 is None:
            self._t0 = stamp
        k = round((stamp - self._t0) / self._period)
        if self._last is not None and k <= self._last[0]:
            if k == self._last[0]:      # the same sample again: the same answer
                self._publisher.publish(Float64(data=self._last[1]))
            return
        position = float(msg.position[0])
        velocity = float(msg.velocity[0]) if msg.velocity else math.nan
        if not (math.isfinite(position) and math.isfinite(velocity)):
            self._finish(1, f"sample {k}: hub angle {position} / speed {velocity} not finite: "
                            "experiment stopped, no further command")
            return
        if abs(math.degrees(position)) > HUB_LIMIT_DEG:
            self._finish(1, f"sample {k}: hub at {math.degrees(position):.2f} deg, beyond "
                            f"+-{HUB_LIMIT_DEG:g} deg: experiment stopped, no further command")
            return
        command = self._policy.command(k, position, velocity)
        if command is None:
            self._finish(0, f"experiment done after {self._policy.samples} samples")
            return
        self._last = (k, command)
        self._publisher.publish(Float64(data=command))

    #: How long finishing waits for the subscribers (the recorder) to acknowledge the last
    #: commands: a reliable reader loses what is in flight when its only writer goes away.
    DELIVERY_TIMEOUT_S = 2.0

    def _finish(self, code: int, text: str) -> None:
        from rclpy.duration import Duration
        self._done = True
        (self.get_logger().info if code == 0 else self.get_logger().error)(text)
        if not self._publisher.wait_for_all_acked(Duration(seconds=self.DELIVERY_TIMEOUT_S)):
            self.get_logger().warning("the last torque_command was not acknowledged by every "
                                      f"subscriber within {self.DELIVERY_TIMEOUT_S:g} s")
        if code != 0 or self._exit_at_end:
            self.exit_code = code


def main(args=None) -> int:
    return run(ExcitationNode, args)


if __name__ == "__main__":
    sys.exit(main())
