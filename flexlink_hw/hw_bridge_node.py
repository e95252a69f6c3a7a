"""``hw_bridge_node``: the real rig behind the same topics as ``sim_node``.

Publishes ``joint_states`` (joint ``hub``: position [rad], velocity [rad/s], effort = torque
actually sent after the safety limits [N m]; header stamp = sample time) and ``strain`` (bias
removed), subscribes ``torque_command``, offers the ``estop`` and ``reset_estop`` services
(std_srvs/Trigger) and reports on ``diagnostics``.

Threads
-------
A dedicated loop thread owns the device: for each sample it decodes the encoder and the strain,
publishes, and writes the safe torque. The UDP device paces the loop with its own fixed-rate
sampling; the NI-DAQmx board is read on the host's steady clock (absolute deadlines). The
executor thread handles commands and services; when the command that answers a sample arrives it
is written at once (at most once per sample), so the device applies it in the next period, the
one-sample computation delay of the simulator, instead of two. A lock serialises writes.

Start: the strain bias is measured first (zero torque); then, like ``sim_node``, nothing is
published and the drive stays disabled until the loop is connected
(:class:`flexlink_ros.start_gate.LoopStartGate`).

Safety (rules in :mod:`flexlink_ros.safety`, shared with ``sim_node``): watchdog, limits, NaN/Inf
rejection, no stale command after a stall (:mod:`flexlink_ros.stale_command`), and a latched stop
(zero torque, drive disabled) on e-stop, a drive fault, a device error (e.g. silent longer than
``udp.timeout``) lasting ``device_silence_latch``, or a soft-limit violation, released only by a successful ``reset_estop`` (refused,
naming the condition, while it persists). Zero torque too while the strain bias is measured, on
an unexpected exception (the node then stops with exit code 1), and on shutdown
(``on_shutdown``).
"""
from __future__ import annotations

import math
import threading
import time

import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexlink_ros import node_main, qos, topics
from flexlink_ros.diagnostics import ERROR, WARN, DiagnosticsPublisher, LoopStatistics
from flexlink_ros.params import ParameterConfigError, declare_parameters
from flexlink_ros.readiness import announce_ready
from flexlink_ros.pacer import Pacer, lower_timer_slack, shorten_gil_switch_interval
from flexlink_ros.start_gate import LoopStartGate
from flexlink_ros.throttle import Throttle

from .bridge_parameters import BRIDGE_PARAMETERS
from flexlink_ros.driver import Driver, DriverError
from .encoder import EncoderConfig, EncoderDecoder
from flexlink_ros.estop_services import create_estop_services
from flexlink_ros.message_info import with_message_info
from flexlink_ros.plant_loop import PlantSafety
from flexlink_ros.safety import SafetyLimits
from .strain import StrainBiasEstimator, strain_from_volts

__all__ = ["HwBridgeNode", "main", "make_driver"]


def make_driver(p: dict) -> Driver:
    """Build the driver named by parameter ``driver`` from the declared parameter values."""
    if p["driver"] == "udp":
        from .key_file import load_key
        from .udp_driver import UdpConfig, UdpDriver
        return UdpDriver(UdpConfig(device_host=p["udp.device_host"], device_port=p["udp.device_port"],
                                   local_host=p["udp.local_host"], local_port=p["udp.local_port"],
                                   timeout_s=p["udp.timeout"],
                                   key=load_key(p["udp.key_file"])))   # KeyFileError: ValueError
    from .nidaqmx_driver import DriveScaling, NidaqmxConfig, NidaqmxDriver
    return NidaqmxDriver(NidaqmxConfig(
        ao_channel=p["nidaqmx.ao_channel"], ai_channel=p["nidaqmx.ai_channel"],
        counter_channel=p["nidaqmx.counter_channel"], ai_terminal=p["nidaqmx.ai_terminal"],
        ai_range_volts=p["nidaqmx.ai_range_volts"],
        lines_per_rev=p["encoder.lines_per_rev"], decoding=p["encoder.decoding"],
        scaling=DriveScaling(nm_per_volt=p["nidaqmx.drive_nm_per_volt"],
                             offset_volts=p["nidaqmx.drive_offset_volts"],
                             limit_volts=p["nidaqmx.ao_limit_volts"])))


class HwBridgeNode(Node):
    """See the module docstring."""

    def __init__(self, **node_kwargs):
        super().__init__("hw_bridge_node", **node_kwargs)
        p = declare_parameters(self, BRIDGE_PARAMETERS)
        self.params = p
        self.period = float(p["control_period"])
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
            self.driver = make_driver(p)
        except ValueError as exc:
            raise ParameterConfigError(f"hw_bridge_node parameters: {exc}") from None
        self.bias = StrainBiasEstimator(max(1, round(p["strain_bias_duration"] / self.period)),
                                        p["rest_tolerance_counts"])
        self.exit_code = None
        self._lock = threading.Lock()
        self._throttle = Throttle()
        self._stop = threading.Event()
        self._stopping = False
        self._controller_seen = False   # drive enabled once a command arrived after calibration
        self._torque_sent = 0.0
        self._position = math.nan
        self._answered_since_sample = True
        self._driver_error = ""
        self._driver_error_since = 0.0   # steady time the current driver error began
        self._driver_errors = 0
        self._device_fault = ""
        self._last_sample_steady: float | None = None
        self._last_device_time: float | None = None
        self._clock_offset: float | None = None   # host steady - device time, min-filtered
        self._last_stamp_ns = 0                   # last published sample stamp (ROS time)
        self.period_stats = LoopStatistics(
            target_period=DiagnosticsPublisher.MISSED_TICK_FACTOR * self.period)
        self.compute_stats = LoopStatistics(target_period=self.period)
        self.samples_published = 0
        # A self-paced device (the UDP emulator) keeps its own schedule; otherwise the bridge
        # sleeps to absolute deadlines, restarting the schedule when far behind.
        self._pacer = None if getattr(self.driver, "self_paced", False) else Pacer(self.period)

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
        create_estop_services(self, self.plant, self._lock,
                              after_estop=lambda: self._write_locked(0.0))
        self.diagnostics = DiagnosticsPublisher(self, self._status, hardware_id=self.driver.name)

        try:
            self.driver.open()
        except DriverError as exc:
            # Missing package, missing NI driver, a port in use: a set-up problem, not a fault.
            raise ParameterConfigError(f"hardware driver '{p['driver']}' cannot start: {exc}") from None
        self.get_logger().info(
            f"driver {self.driver.name}; measuring the strain bias for "
            f"{p['strain_bias_duration']:g} s with the link at rest, zero torque meanwhile")
        self._thread = threading.Thread(target=self._run_loop, name="hw_bridge_loop", daemon=True)
        self._thread.start()
        announce_ready(self, driver=self.driver.name)

    # -- executor thread ----------------------------------------------------------------------
    def _on_command(self, msg: Float64, info) -> None:
        now = time.monotonic()
        with self._lock:
            verdict = self.plant.take_command(msg.data, info.get("source_timestamp"), now)
            if not verdict.accepted:
                if self._throttle.ready("rejected", 1.0):
                    self.get_logger().warning(f"rejected torque_command: {verdict.reason}")
                return
            running = self.bias.done and self._start_gate.opened
            if running:
                self._controller_seen = True
            if self._answered_since_sample or not running:
                return
            self._answered_since_sample = True
            self._write_locked(self.safety.output(self._position, now).torque)

    # -- loop thread --------------------------------------------------------------------------
    def _write_locked(self, torque: float) -> None:
        """Write a torque to the driver (lock held). A driver error becomes a fault."""
        enable = (self.bias.done and self._controller_seen and not self._stopping
                  and not self.safety.estop_latched)
        if not enable:
            torque = 0.0
        try:
            self.driver.write_torque(torque, enable=enable)
            self._torque_sent = torque
        except DriverError as exc:
            self._set_driver_error(str(exc))

    def _set_driver_error(self, message: str) -> None:
        now = time.monotonic()
        if message and message != self._driver_error:
            self._driver_errors += 1
        if message and not self._driver_error:
            self._driver_error_since = now
        self._driver_error = message
        # Zero torque at once while it lasts; it latches once it lasted device_silence_latch
        # with the drive enabled before (a device still starting needs no reset, and a host
        # starved for a moment on a loaded machine looks like a short silence).
        latch = (self._controller_seen and bool(message)
                 and now - self._driver_error_since >= self.params["device_silence_latch"])
        self.safety.set_condition("device", message, latch=latch)

    def _run_loop(self) -> None:
        lower_timer_slack()
        shorten_gil_switch_interval()
        while not self._stop.is_set():
            if self._pacer is not None:
                self._pacer.wait()
            try:
                raw = self.driver.read_sample()
            except DriverError as exc:
                with self._lock:
                    self._set_driver_error(str(exc))
                    self._write_locked(0.0)   # best effort: the device may still listen
                if self._throttle.ready("driver_error", 2.0):
                    self.get_logger().error(f"driver error, zero torque: {exc}")
                if self._pacer is not None:
                    time.sleep(self.period)
                continue
            except Exception as exc:  # a bug: make the rig safe, then stop the node
                self._fail(exc)
                return
            try:
                self._process(raw)
            except Exception as exc:
                self._fail(exc)
                return

    def _process(self, raw) -> None:
        start = time.monotonic()
        with self._lock:
            self.plant.tick(start, time.time_ns())
        self.diagnostics.warn_missed_tick(self.period_stats.tick(start), self.period)
        dt = None
        if self._last_device_time is not None:
            dt = raw.time_s - self._last_device_time
            dt = dt if dt > 0 else None
        self._last_device_time = raw.time_s
        self._last_sample_steady = start
        reading = self.encoder.update(raw.encoder_count, dt)
        with self._lock:
            if self._driver_error:
                self.get_logger().info("driver answering again")
            self._device_fault = raw.fault
            self.safety.set_condition("drive_fault", raw.fault, latch=self._controller_seen)
            self._set_driver_error("")
            self._position = reading.position
            self._answered_since_sample = False
            calibrated_before = self.bias.done
            if not calibrated_before:
                if self.bias.add(raw.strain_volts, reading.count):
                    self.get_logger().info(f"strain bias {self.bias.bias_volts:.6f} V; running")
                self._write_locked(0.0)
                return
            if not self._start_gate.ready():
                self._write_locked(0.0)   # drive disabled until the loop is connected
                return
            effort = self._torque_sent
        stamp = self._stamp(raw.time_s, start)
        js = JointState()
        js.header.stamp = stamp
        js.name = [topics.JOINT_NAME]
        js.position = [reading.position]
        js.velocity = [reading.velocity]
        js.effort = [effort]
        self._js_pub.publish(js)
        self._strain_pub.publish(Float64(data=strain_from_volts(
            raw.strain_volts, self.bias.bias_volts, self.params["strain_gauge_gain"])))
        self.samples_published += 1
        with self._lock:
            out = self.safety.output(reading.position, time.monotonic())
            self._write_locked(out.torque)
        if (out.watchdog_tripped and self.safety.counters.commands_accepted
                and self._throttle.ready("watchdog", 1.0)):
            self.get_logger().warning(
                f"watchdog: no valid torque_command for "
                f"{self.safety.command_age(time.monotonic()) * 1e3:.0f} ms "
                f"(> {self.params['watchdog_timeout'] * 1e3:.0f} ms): zero torque")
        if out.position_limited and self._throttle.ready("position_limit", 1.0):
            self.get_logger().error(
                f"soft limit: {self.safety.latched.get('soft_limit', '')}: zero torque, drive "
                "disabled until reset_estop")
        duration = time.monotonic() - start
        if self.compute_stats.add(duration):
            self.diagnostics.warn_deadline_miss("bridge loop iteration", duration, self.period)

    def _stamp(self, device_time_s: float, steady_now: float):
        """Sample time as a ROS time: device clock mapped onto the host clock.

        The offset host - device is the smallest seen (the least delayed packet); it is reset if a
        sample would be stamped more than 50 ms before its arrival (device restart or drift).
        """
        offset = steady_now - device_time_s
        if self._clock_offset is None or offset < self._clock_offset or offset - self._clock_offset > 0.05:
            self._clock_offset = offset
        sample_steady = device_time_s + self._clock_offset
        age_ns = int(max(0.0, steady_now - sample_steady) * 1e9)
        now = self.get_clock().now()
        # Strictly increasing: when the offset is re-taken after a delayed burst, a later, less
        # delayed packet would map before its predecessor, and the estimator rejects samples
        # that go back in time (seen on a loaded machine).
        stamp_ns = max(now.nanoseconds - age_ns, self._last_stamp_ns + 1000)
        self._last_stamp_ns = stamp_ns
        return rclpy.time.Time(nanoseconds=stamp_ns, clock_type=now.clock_type).to_msg()

    def _fail(self, exc: BaseException) -> None:
        with self._lock:
            self.safety.set_fault(f"internal error: {exc!r}")
            self._write_locked(0.0)
        self.get_logger().fatal(f"unexpected error in the bridge loop, zero torque, stopping: {exc!r}")
        import traceback
        traceback.print_exc()
        self.exit_code = 1

    # -- diagnostics and shutdown -------------------------------------------------------------
    def _status(self):
        now = time.monotonic()
        s = self.safety
        values = {"driver": self.driver.name, "torque_sent": f"{self._torque_sent:.6g}",
                  "estop": s.estop_latched, "watchdog_tripped": s.watchdog_tripped,
                  "command_age_s": f"{s.command_age(now):.4g}", "driver_ok": not self._driver_error,
                  "driver_error": self._driver_error, "driver_errors": self._driver_errors,
                  "device_fault": self._device_fault, "strain_bias_volts": f"{self.bias.bias_volts:.6g}",
                  "calibrated": self.bias.done, "samples_published": self.samples_published,
                  "position": f"{self._position:.6g}"}
        values.update(self.period_stats.as_key_values("period"))
        values.update(self.compute_stats.as_key_values("compute"))
        values["overruns"] = self.period_stats.overruns + self.compute_stats.overruns
        if self._pacer is not None:
            values["schedule_restarts"] = self._pacer.restarts
            values["lost_periods"] = f"{self._pacer.lost_periods:.1f}"
        values.update(self.plant.key_values())
        values.update({f"driver.{k}": v for k, v in self.driver.statistics().items()})
        if self._driver_error:
            return ERROR, f"driver error, zero torque: {self._driver_error}", values
        if self._device_fault:
            return ERROR, f"device fault, zero torque: {self._device_fault}", values
        if not self.bias.done and not s.estop_latched:
            return WARN, "measuring strain bias (link must be at rest): zero torque", values
        level, message = self.plant.level()
        return level, message, values

    def on_shutdown(self) -> None:
        """Zero torque, stop the loop, release the device (called by node_main.run)."""
        with self._lock:
            self._stopping = True
            self._write_locked(0.0)
        self._stop.set()
        self._thread.join(timeout=2.0)
        with self._lock:
            self._write_locked(0.0)
            self.driver.close()
        self.get_logger().info("stopped: zero torque sent, driver closed")


def main(args=None) -> int:
    return node_main.run(HwBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
