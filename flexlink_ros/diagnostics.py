"""A ~1 Hz ``diagnostic_msgs/DiagnosticArray`` publisher (the loop statistics and levels it
publishes are ROS-free, in :mod:`flexlink_plant.loop_statistics`).

:class:`DiagnosticsPublisher` imports ROS lazily; it publishes on a *steady* (wall-clock) timer,
so diagnostics keep coming about once a second whether the node runs on sim time in lock-step
(where sim time may run much faster than the wall clock, or stand still) or on the wall clock.
The header stamp is the node's clock (sim time if ``use_sim_time``) so the report can align
diagnostics with the data; a node that makes the time itself (the simulator in lock-step, which
publishes ``/clock`` and does not listen to it) passes ``stamp_ns``, so that in one mode every
node stamps on one time base. Statuses go to the absolute ``/diagnostics`` (where aggregators
look), named by the node's fully qualified name (namespace included).
"""
from __future__ import annotations

from typing import Callable, Mapping

from flexlink_common.throttle import Throttle
from flexlink_plant.loop_statistics import MISSED_TICK_FACTOR

__all__ = ["DiagnosticsPublisher"]


class DiagnosticsPublisher:
    """Publishes one ``DiagnosticStatus`` for a node on ``/diagnostics`` about once a second.

    Parameters
    ----------
    node : rclpy.node.Node
    status_fn : callable
        Returns ``(level, message, {key: value})`` with level OK / WARN / ERROR; values are
        converted with ``str``.
    period_s : float
        Wall-clock publishing period.
    hardware_id : str, optional
        What the status is about, as ``diagnostic_msgs`` means it: the plant's device
        (``"simulated rig"``, the driver), the controller or observer type. Default: the node's
        name.
    stamp_ns : callable, optional
        Returns the header stamp [ns]; default the node's clock.
    """

    def __init__(self, node, status_fn: Callable[[], tuple[int, str, Mapping[str, object]]],
                 period_s: float = 1.0, hardware_id: str | None = None,
                 stamp_ns: Callable[[], int] | None = None):
        from rclpy.clock import Clock, ClockType

        from flexlink_ros import qos
        from flexlink_common import topics
        from diagnostic_msgs.msg import DiagnosticArray
        self._node = node
        self._throttle = Throttle()
        self._status_fn = status_fn
        if not (period_s > 0):
            raise ValueError(f"period_s must be > 0 s, got {period_s!r}")
        self._hardware_id = str(hardware_id) if hardware_id else node.get_name()
        self._stamp_ns = stamp_ns
        # Transient-local like every rig publisher: a recorder matched late (Fast DDS discovery
        # can take seconds) still gets the last statuses (depth 10), e.g. a plant's final ERROR.
        self._publisher = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                                qos.publisher_profile(qos.DIAGNOSTICS))
        self._timer = node.create_timer(period_s, self.publish_now,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.published = 0
        self._missed_ticks = 0          # since the last missed-tick warning
        self._worst_period = 0.0

    def publish_now(self) -> None:
        """Publish the current status (also called by the timer)."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        from .gc_pauses import pause_summary
        from flexlink_plant.realtime import current_scheduling
        level, message, values = self._status_fn()
        # How the process was scheduled and what the collector cost, in the bag with the rest.
        values = {**values, **current_scheduling(), **pause_summary()}
        status = DiagnosticStatus(
            level=bytes([int(level)]), name=self._node.get_fully_qualified_name(),
            message=str(message), hardware_id=self._hardware_id,
            values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        if self._stamp_ns is None:
            array.header.stamp = self._node.get_clock().now().to_msg()
        else:
            array.header.stamp.sec, array.header.stamp.nanosec = divmod(
                int(self._stamp_ns()), 1_000_000_000)
        self._publisher.publish(array)
        self.published += 1

    def publish_final(self, timeout_s: float = 1.0) -> bool:
        """Publish the current status now and wait (up to ``timeout_s``) until every matched
        subscriber (a recorder) acknowledged it: for the last status of a node that is about to
        exit, which would otherwise go down with the process before a reliable resend.

        Returns
        -------
        bool
            True if all acknowledged within ``timeout_s``.
        """
        from rclpy.duration import Duration
        self.publish_now()
        return bool(self._publisher.wait_for_all_acked(
            Duration(nanoseconds=int(max(0.0, timeout_s) * 1e9))))

    MISSED_TICK_FACTOR = MISSED_TICK_FACTOR

    def warn_missed_tick(self, period_s: float | None, target_s: float) -> None:
        """Count a loop period above ``MISSED_TICK_FACTOR`` target periods; warn (at most once
        a second) with how many there were since the last warning and the worst one, so that a
        long stall is not hidden behind a small miss that used up the throttle."""
        if period_s is None or period_s <= self.MISSED_TICK_FACTOR * target_s:
            return
        self._missed_ticks += 1
        self._worst_period = max(self._worst_period, period_s)
        if self._throttle.ready("missed_tick", 1.0):
            self._node.get_logger().warning(
                f"missed deadline: {self._missed_ticks} sample period(s) over "
                f"{self.MISSED_TICK_FACTOR * target_s * 1e3:.3f} ms since the last report, worst "
                f"{self._worst_period * 1e3:.3f} ms (period {target_s * 1e3:.3f} ms)")
            self._missed_ticks, self._worst_period = 0, 0.0

    def warn_deadline_miss(self, what: str, value_s: float, target_s: float,
                           throttle_s: float = 1.0) -> None:
        """Throttled warning that ``what`` took ``value_s`` against a deadline ``target_s``."""
        if self._throttle.ready(what, throttle_s):
            self._node.get_logger().warning(
                f"{what} took {value_s * 1e3:.3f} ms, deadline {target_s * 1e3:.3f} ms")
