"""``hw_bridge_node``: the real rig behind the same topics as ``sim_node``.

Publishes ``joint_states`` (joint ``hub``: position [rad], velocity [rad/s], effort = the torque
the device reports applying, ``applied_torque`` of its samples [N m] (the NI board reports none:
there it is the torque sent); header stamp = sample time) and ``strain`` (bias removed),
subscribes ``torque_command``, offers the ``estop``, ``reset_estop`` and ``acknowledge_rehome``
services (std_srvs/Trigger) and reports on ``diagnostics`` (``torque_sent``: the torque commanded
after the bridge's limits; ``torque_applied``: the device's).

Device restart: the UDP driver sees a device restart (a new boot nonce) and the bridge latches
a stop named ``device_restart``: zero torque, drive disabled, nothing published, ``reset_estop``
refused, until the operator has moved the link to ``initial_angle`` and called
``acknowledge_rehome`` (the encoder is incremental: the restarted device's count starts again
wherever the link was).

Loop
----
This node only chooses the driver (:func:`make_driver`), declares its parameters, converts raw
device values (:mod:`flexlink_hw.encoder`, strain bias and gain) and publishes; the loop is the
one ``sim_node`` runs too (:class:`flexlink_plant.plant_loop.PlantLoop`): a dedicated
thread owns the device and, for each sample, publishes it and writes the safe torque. The UDP
device paces the loop with its own fixed-rate sampling; the NI-DAQmx board is read on the host's
steady clock (absolute deadlines). The executor thread handles commands and services; when the
command that answers a sample arrives it is written at once (at most once per sample), so the
device applies it in the next period, the one-sample computation delay of the simulator,
instead of two. A lock serialises writes.

Start: the strain bias is measured first (zero torque); then, like ``sim_node``, nothing is
published and the drive stays disabled until the loop is connected
(:class:`flexlink_ros.start_gate.LoopStartGate`).

Safety (rules in :mod:`flexlink_plant.safety`, shared with ``sim_node``): watchdog, limits, NaN/Inf
rejection, no stale command after a stall (:mod:`flexlink_plant.stale_command`), and a latched stop
(zero torque, drive disabled) on e-stop, a drive fault, a device error (e.g. silent longer than
``udp.timeout``) lasting ``device_silence_latch``, or a soft-limit violation, released only by a successful ``reset_estop`` (refused,
naming the condition, while it persists). Zero torque too while the strain bias is measured, on
an unexpected exception (the node then stops with exit code 1), and on shutdown
(``on_shutdown``).
"""
from __future__ import annotations

import math
import time

import rclpy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexlink_ros import node_main, qos
from flexlink_common import topics
from flexlink_plant.loop_statistics import ERROR, OK, WARN
from flexlink_ros.diagnostics import DiagnosticsPublisher
from flexlink_ros.params import DIAGNOSTICS_PERIOD, ParameterConfigError, declare_parameters
from flexlink_ros.readiness import announce_ready
from flexlink_ros.start_gate import LoopStartGate
from flexlink_ros.deadline_parameters import budget_from_parameters

from flexlink_ros.hw_bridge_parameters import BRIDGE_PARAMETERS
from flexlink_ros.managed_node import AUTOSTART, ManagedNode
from flexlink_plant.driver import Driver, DriverError
from flexlink_hw.encoder import EncoderConfig, EncoderDecoder
from flexlink_ros.estop_services import create_estop_services
from flexlink_ros.message_info import with_message_info
from flexlink_plant.plant_safety import PlantSafety
from flexlink_plant.plant_loop import Measurement, PlantLoop
from flexlink_plant.safety import SafetyLimits
from flexlink_hw.strain import StrainBiasEstimator, strain_from_volts

__all__ = ["HwBridgeNode", "main", "make_driver"]


def make_driver(p: dict) -> Driver:
    """Build the driver named by parameter ``driver`` from the declared parameter values."""
    if p["driver"] == "udp":
        from flexlink_hw.key_file import load_key
        from flexlink_hw.udp_driver import UdpConfig, UdpDriver
        return UdpDriver(UdpConfig(device_host=p["udp.device_host"], device_port=p["udp.device_port"],
                                   local_host=p["udp.local_host"], local_port=p["udp.local_port"],
                                   timeout_s=p["udp.timeout"],
                                   key=load_key(p["udp.key_file"])))   # KeyFileError: ValueError
    from flexlink_hw.nidaqmx_driver import DriveScaling, NidaqmxConfig, NidaqmxDriver
    return NidaqmxDriver(NidaqmxConfig(
        ao_channel=p["nidaqmx.ao_channel"], ai_channel=p["nidaqmx.ai_channel"],
        counter_channel=p["nidaqmx.counter_channel"], ai_terminal=p["nidaqmx.ai_terminal"],
        ai_range_volts=p["nidaqmx.ai_range_volts"],
        lines_per_rev=p["encoder.lines_per_rev"], decoding=p["encoder.decoding"],
        scaling=DriveScaling(nm_per_volt=p["nidaqmx.drive_nm_per_volt"],
                             offset_volts=p["nidaqmx.drive_offset_volts"],
                             limit_volts=p["nidaqmx.ao_limit_volts"])))


class HwBridgeNode(ManagedNode):
    """A hardware :class:`Driver` under the shared
    :class:`~flexlink_plant.plant_loop.PlantLoop` (see the module docstring).

    Lifecycle (:mod:`flexlink_ros.managed_node`): configure opens the driver and starts the
    loop with its start gate closed (the device is read, the strain bias measured, zero torque
    with the drive disabled); activate opens the gate (samples published, the drive enabled
    once a command answers one); deactivate closes it (zero torque, drive disabled, at once);
    cleanup stops the loop and closes the driver.
    """

    def __init__(self, **node_kwargs):
        super().__init__("hw_bridge_node", **node_kwargs)
        p = declare_parameters(self, BRIDGE_PARAMETERS)
        self.params = p
        self.period = float(p["control_period"])
        self.loop: PlantLoop | None = None
        self._gate_open = False
        try:
            self.driver = make_driver(p)
        except ValueError as exc:
            raise ParameterConfigError(f"hw_bridge_node parameters: {exc}") from None
        self._position = math.nan
        self._last_device_time: float | None = None

        # Transient-local like sim_node (see flexlink_ros.qos.publisher_profile): a recorder gets
        # the first samples too.
        self._js_pub = self.create_publisher(JointState, topics.JOINT_STATES,
                                             qos.publisher_profile(qos.SAMPLES))
        self._strain_pub = self.create_publisher(Float64, topics.STRAIN,
                                                 qos.publisher_profile(qos.SAMPLES))
        command_sub = self.create_subscription(Float64, topics.TORQUE_COMMAND,
                                               with_message_info(self._on_command),
                                               qos.COMMAND_LATEST)
        self._start_gate = LoopStartGate(self, self._js_pub, command_sub,
                                         p["start_min_subscribers"], p["start_delay"])
        create_estop_services(self, lambda: None if self.loop is None else (
            self.plant, self.loop.lock, self.loop.estop_written))
        from std_srvs.srv import Trigger
        self.create_service(Trigger, "acknowledge_rehome", self._on_acknowledge_rehome)
        self.diagnostics = DiagnosticsPublisher(self, self._status, p[DIAGNOSTICS_PERIOD.name],
                                                hardware_id=self.driver.name)
        self.start_lifecycle(p[AUTOSTART.name])

    @property
    def exit_code(self) -> int | None:
        return None if self.loop is None else self.loop.exit_code

    # -- lifecycle ----------------------------------------------------------------------------
    def _configure(self) -> None:
        p = self.params
        try:
            self.plant = PlantSafety(SafetyLimits(
                torque_limit=p["torque_limit"], torque_rate_limit=p["torque_rate_limit"],
                command_reject_limit=p["command_reject_limit"], position_min=p["position_min"],
                position_max=p["position_max"], watchdog_timeout=p["watchdog_timeout"],
                period=self.period))
            self.safety = self.plant.supervisor
            self.encoder = EncoderDecoder(EncoderConfig(
                lines_per_rev=p["encoder.lines_per_rev"], decoding=p["encoder.decoding"],
                counter_bits=p["encoder.counter_bits"], sign=p["encoder.sign"],
                offset_rad=p["initial_angle"], velocity_cutoff_hz=p["encoder.velocity_cutoff_hz"],
                period_s=self.period))
            if self.driver is None:              # closed by a cleanup: a new one
                self.driver = make_driver(p)
        except ValueError as exc:
            raise ParameterConfigError(f"hw_bridge_node parameters: {exc}") from None
        self._encoder_config = self.encoder.config
        self.bias = StrainBiasEstimator(max(1, round(p["strain_bias_duration"] / self.period)),
                                        p["rest_tolerance_counts"])
        self._position = math.nan
        self._last_device_time = None
        try:
            self.driver.open()
        except DriverError as exc:
            # Missing package, missing NI driver, a port in use: a set-up problem, not a fault.
            raise ParameterConfigError(f"hardware driver '{p['driver']}' cannot start: {exc}") from None
        self.loop = PlantLoop(
            self.driver, self.plant, self.period, convert=self._measure,
            publish=self._publish_sample,
            ready=lambda: self._gate_open and self._start_gate.ready(),
            device_silence_latch=p["device_silence_latch"], log=self.get_logger(),
            ros_now_ns=lambda: self.get_clock().now().nanoseconds,
            deadline=budget_from_parameters(p, self.period))
        self.loop.timing = self.diagnostics
        self.get_logger().info(
            f"driver {self.driver.name}; measuring the strain bias for "
            f"{p['strain_bias_duration']:g} s with the link at rest, zero torque meanwhile")
        self.loop.start_thread("hw_bridge_loop")

    def _activate(self) -> None:
        self._gate_open = True
        announce_ready(self, driver=self.driver.name)

    def _deactivate(self) -> None:
        self._gate_open = False
        self.loop.close_gate()
        self.get_logger().info("inactive: zero torque sent, drive disabled")

    def _cleanup(self) -> None:
        self.loop.shutdown(join_timeout_s=2.0)
        self.loop = self.driver = None
        self.get_logger().info("cleaned up: driver closed")

    def _end(self) -> None:
        """Zero torque, stop the loop, release the device (shutdown, or the process's end)."""
        self._gate_open = False
        if self.loop is None:
            return
        self.loop.shutdown(join_timeout_s=2.0)
        self.get_logger().info("stopped: zero torque sent, driver closed")

    # -- the loop's edges ---------------------------------------------------------------------
    def _on_command(self, msg: Float64, info) -> None:
        loop = self.loop
        if loop is not None:
            loop.take_command(msg.data, info.get("source_timestamp"))

    def _measure(self, raw) -> Measurement | None:
        """Raw device values -> physical units; None while the strain bias is measured and
        while a device restart waits for its re-home."""
        if getattr(self.driver, "restart_reason", ""):
            with self.loop.lock:
                # Again under the lock: an acknowledge_rehome that held it meanwhile cleared the
                # condition, and setting it again would refuse every reset_estop for good.
                restart = getattr(self.driver, "restart_reason", "")
                if restart:
                    if "device_restart" not in self.safety.present:
                        self.get_logger().error(f"{restart}: stop latched")
                    self.safety.set_condition("device_restart", restart, latch=True)
                    return None
        dt = None
        if self._last_device_time is not None:
            dt = raw.time_s - self._last_device_time
            dt = dt if dt > 0 else None
        self._last_device_time = raw.time_s
        reading = self.encoder.update(raw.encoder_count, dt)
        self._position = reading.position
        if not self.bias.done:
            if self.bias.add(raw.strain_volts, reading.count):
                self.get_logger().info(f"strain bias {self.bias.bias_volts:.6f} V; running")
            return None
        return Measurement(position=reading.position, velocity=reading.velocity,
                           strain=strain_from_volts(raw.strain_volts, self.bias.bias_volts,
                                                    self.params["strain_gauge_gain"]),
                           effort=raw.applied_torque)

    def _publish_sample(self, sample) -> None:
        js = JointState()
        js.header.stamp = rclpy.time.Time(nanoseconds=sample.stamp_ns,
                                          clock_type=self.get_clock().clock_type).to_msg()
        js.name = [topics.JOINT_NAME]
        js.position = [sample.position]
        js.velocity = [sample.velocity]
        js.effort = [sample.effort]
        self._js_pub.publish(js)
        self._strain_pub.publish(Float64(data=sample.strain))

    def _on_acknowledge_rehome(self, _request, response):
        """The operator put the link at ``initial_angle`` after a device restart."""
        if self.loop is None:
            response.success, response.message = False, "not configured: no device open"
            return response
        with self.loop.lock:
            if not getattr(self.driver, "restart_reason", ""):
                response.success, response.message = False, "no device restart to acknowledge"
                return response
            # The next count is initial_angle again; the velocity filter starts afresh. The
            # decoder first, the restart after: the loop decodes without the lock once it finds
            # no restart pending, so it must then find the new decoder.
            self.encoder = EncoderDecoder(self._encoder_config)
            self._last_device_time = None
            self.driver.acknowledge_restart()
            self.safety.set_condition("device_restart", "")
        response.success = True
        response.message = (f"re-homed: the link is taken to be at initial_angle "
                            f"{self._encoder_config.offset_rad:g} rad; call reset_estop to run")
        self.get_logger().warning(f"acknowledge_rehome: {response.message}")
        return response

    # -- diagnostics and shutdown -------------------------------------------------------------
    def _status(self):
        if self.loop is None:
            return OK, f"{self.lifecycle_state}: driver closed, no torque", {
                "lifecycle_state": self.lifecycle_state}
        with self.loop.lock:
            level, message, values = self._status_locked()
        values["lifecycle_state"] = self.lifecycle_state
        if not self._gate_open and level == OK:
            level, message = OK, f"{self.lifecycle_state}: zero torque, drive disabled"
        return level, message, values

    def _status_locked(self):
        now = time.monotonic()
        s, loop = self.safety, self.loop
        applied = loop.last_sample.effort if loop.last_sample is not None else math.nan
        values = {"driver": self.driver.name, "torque_sent": f"{loop.torque_sent:.6g}",
                  "torque_applied": f"{applied:.6g}",
                  "estop": s.estop_latched, "watchdog_tripped": s.watchdog_tripped,
                  "command_age_s": f"{s.command_age(now):.4g}", "driver_ok": not loop.driver_error,
                  "driver_error": loop.driver_error, "driver_errors": loop.driver_errors,
                  "device_fault": loop.device_fault,
                  "strain_bias_volts": f"{self.bias.bias_volts:.6g}",
                  "calibrated": self.bias.done, "samples_published": loop.samples_published,
                  "position": f"{self._position:.6g}"}
        values.update(loop.period_stats.as_key_values("period"))
        values.update(loop.compute_stats.as_key_values("compute"))
        values["overruns"] = loop.period_stats.overruns + loop.compute_stats.overruns
        if loop.pacer is not None:
            values["schedule_restarts"] = loop.pacer.restarts
            values["lost_periods"] = f"{loop.pacer.lost_periods:.1f}"
        if loop.deadline is not None:
            values.update(loop.deadline.key_values())
        values.update(self.plant.key_values())
        values.update({f"driver.{k}": v for k, v in self.driver.statistics().items()})
        restart = s.present.get("device_restart")
        if restart:
            return ERROR, f"device_restart: {restart}", values
        if loop.driver_error:
            return ERROR, f"driver error, zero torque: {loop.driver_error}", values
        if loop.device_fault:
            return ERROR, f"device fault, zero torque: {loop.device_fault}", values
        if not self.bias.done and not s.estop_latched:
            return WARN, "measuring strain bias (link must be at rest): zero torque", values
        level, message = self.plant.level()
        return level, message, values


def main(args=None) -> int:
    return node_main.run(HwBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
