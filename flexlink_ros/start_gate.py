"""``LoopStartGate``: a plant node starts its loop only once the loop is connected.

Both plants (``sim_node`` and ``hw_bridge_node``) publish their first sample only when
``joint_states`` has at least ``start_min_subscribers`` matched subscriptions and
``torque_command`` a matched publisher, and that has held for ``start_delay`` seconds.

Why: Fast DDS sometimes discovers a participant only seconds after it started. A plant that ran
meanwhile produced samples nobody estimated and commands nobody sent (the link swung under zero
torque while the scenario's clock already ran; seen: the estimator matched 2.5 s after the first
sample and the step response measured that wait). The delay is there because the publisher sees
a subscription matched before the subscriber has matched the publisher, and a volatile reliable
subscriber drops what was sent before its side matched (seen as a recorder missing the first
~15 samples); it lets discovery finish on both sides.
"""
from __future__ import annotations

import time

from .params import ParameterSpec
from flexlink_common.throttle import Throttle

__all__ = ["LoopStartGate", "START_PARAMETERS"]

#: The gate's parameters, declared by both plant nodes with the same names and meaning.
START_PARAMETERS = [
    ParameterSpec("start_delay", 0.5,
                  "wait this long (wall clock) after the loop matched before the first sample, "
                  "so discovery completes on the subscribers' side too [s]",
                  min_value=0.0, max_value=60.0, read_only=True),
    ParameterSpec("start_min_subscribers", 1,
                  "matched joint_states subscriptions needed before the first sample "
                  "(2 when a recorder must see it too)", min_value=1, max_value=100,
                  read_only=True),
]


class LoopStartGate:
    """Says when the plant's loop is connected (see the module doc); logs what it waits for.

    Parameters
    ----------
    node : rclpy.node.Node
        For the logger.
    samples_publisher : rclpy.publisher.Publisher
        The plant's ``joint_states`` publisher.
    command_subscription : rclpy.subscription.Subscription
        The plant's ``torque_command`` subscription.
    min_subscribers : int
        ``start_min_subscribers``.
    delay_s : float
        ``start_delay``.
    """

    def __init__(self, node, samples_publisher, command_subscription, min_subscribers: int,
                 delay_s: float):
        if int(min_subscribers) < 1 or not delay_s >= 0.0:
            raise ValueError(f"LoopStartGate: min_subscribers >= 1 and delay_s >= 0 needed, got "
                             f"{min_subscribers!r}, {delay_s!r}")
        self._node = node
        self._publisher = samples_publisher
        self._subscription = command_subscription
        self._min_subscribers = int(min_subscribers)
        self._delay = float(delay_s)
        self._matched_at: float | None = None
        self._throttle = Throttle()
        self.opened = False

    def ready(self) -> bool:
        """True once the loop has been connected for ``delay_s`` (and from then on)."""
        if self.opened:
            return True
        subscribers = self._publisher.get_subscription_count()
        publishers = self._subscription.get_publisher_count()
        if subscribers < self._min_subscribers or publishers < 1:
            self._matched_at = None
            if self._throttle.ready("waiting", 5.0):
                self._node.get_logger().info(
                    f"waiting for joint_states subscribers ({subscribers}/"
                    f"{self._min_subscribers}) and a torque_command publisher ({publishers}/1)")
            return False
        now = time.monotonic()
        if self._matched_at is None:
            self._matched_at = now
        if now - self._matched_at < self._delay:
            return False
        self.opened = True
        self._node.get_logger().info(
            f"{subscribers} joint_states subscriber(s) and {publishers} torque_command "
            "publisher(s) matched; publishing the first sample")
        return True
