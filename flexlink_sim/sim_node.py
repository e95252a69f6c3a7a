"""sim_node: the simulated rig (nonlinear model + sensors + actuator) behind the rig's topics.

A drop-in for ``hw_bridge_node``: publishes ``joint_states`` (joint ``hub``: position [rad],
velocity [rad/s], effort = torque actually applied [N m]; header stamp = sample time) and
``strain``, subscribes ``torque_command``. All the physics is in
:class:`flexlink_sim.rig.SimulatedRig`; this node only converts messages and keeps time.

Two modes (parameter ``lockstep``):

Start (both modes): the link rests at ``initial_angle`` and time does not run until the loop is
connected (:class:`flexlink_ros.start_gate.LoopStartGate`: ``start_min_subscribers`` matched
``joint_states`` subscriptions and a ``torque_command`` publisher, for ``start_delay``).

Real-time
    A dedicated loop thread on absolute deadlines every ``control_period`` of the steady clock
    (:class:`flexlink_ros.pacer.Pacer`; a tick more than a period late restarts the schedule,
    counted as ``schedule_restarts``, and the periods that never ran as ``lost_periods``, both
    from the moment the loop starts); commands arrive on the executor thread. Each tick applies
    the latest *valid* command for one period (``SimulatedRig.step``) and publishes the new
    sample. Watchdog, as in the hardware bridge: before the first valid command, and whenever
    no valid command arrived for ``watchdog_timeout``, the torque applied is zero (a throttled
    warning is logged and the trip is counted); it recovers as soon as commands return.

Lock-step
    The simulated time is published on ``/clock``. Sample k is published, then the node waits
    for the command answering it and only then steps: deterministic, and as fast as the CPU and
    the middleware allow. Re-publish policy: if no command arrives within ``lockstep_timeout`` of wall
    time (a message lost before discovery completed along the chain, or a controller waiting
    for its first reference), sample k is published *again with the same stamp*; the estimator
    answers a repeated stamp with its previous estimate without updating, and a controller
    answers each stamp at most once, so a re-publish can never make two commands for one
    sample (which would shift every later command by one sample). The simulated time never
    advances without a command, so no torque is ever applied that nobody commanded; if the
    controller is gone the sim waits (and says so, throttled) until stopped.

In both modes every command passes the safety path the hardware bridge uses
(:class:`flexlink_ros.plant_loop.PlantSafety`): NaN/Inf and values beyond
``command_reject_limit`` are rejected and counted (``safety.*`` on ``diagnostics``, WARN until a
valid command arrives), never applied; values inside it are clamped to the actuator limit (the
link's ``torque_limit``; the effort published is the torque actually applied). The ``estop`` /
``reset_estop`` services (std_srvs/Trigger) mean what they mean on the bridge: zero torque until
a reset succeeds, then a new command is needed (in lock-step the simulated time still advances,
one sample per command, with zero torque). In real-time mode the watchdog, the torque-rate
limit and the no-stale-command rule after a stall apply as on the bridge (soft position limits
do not: the simulated rig has no end stops to protect); lock-step has none of them, so it
stays the offline run (:mod:`flexlink_sim.experiment`) bit for bit. ``max_duration`` > 0 stops the node (exit
code 0) when the simulated time reaches it; a diverging simulation stops it with an error, a
final ``diagnostics`` status at ERROR level saying so (waited for until acknowledged, up to 1 s,
so a recorder has it in the bag) and exit code 1. ``on_shutdown`` zeroes the torque.

Diagnostics (about 1 Hz) include ``period.*`` (wall time between samples), ``latency.*`` (from
publishing a sample to the arrival of the first command after it [s]; in lock-step the round
trip through estimator and controller), ``unanswered_samples`` (real time: a period ended
without a command), ``watchdog_tripped``/``watchdog_trips``, ``lockstep_republished``,
``commands`` and the bridge's ``safety.*`` counters.
"""
from __future__ import annotations

import math
import threading
import time
import traceback

from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from flexlink_ros import qos, topics
from flexlink_ros.estop_services import create_estop_services
from flexlink_ros.diagnostics import ERROR, OK, WARN, DiagnosticsPublisher, LoopStatistics
from flexlink_ros.node_main import run
from flexlink_ros.pacer import Pacer, lower_timer_slack, shorten_gil_switch_interval
from flexlink_ros.readiness import announce_ready
from flexlink_ros.params import (LINK_PARAMETERS_FILE, ParameterConfigError, ParameterSpec,
                                 declare_parameters)
from flexlink_ros.message_info import with_message_info
from flexlink_ros.plant_loop import PlantSafety
from flexlink_ros.safety import SafetyLimits
from flexlink_ros.start_gate import START_PARAMETERS, LoopStartGate
from flexlink_ros.throttle import Throttle

from .rig import SimulationDiverged

__all__ = ["SimNode", "PARAMETERS", "main"]

PARAMETERS = [
    LINK_PARAMETERS_FILE,
    ParameterSpec("control_period", 1.0e-3, "sample and control period [s]",
                  min_value=1.0e-4, max_value=0.1, read_only=True),
    ParameterSpec("lockstep", False,
                  "lock-step mode: publish /clock and step once per received command",
                  read_only=True),
    ParameterSpec("initial_angle", 0.0,
                  "hub angle at start [rad]; the link starts at rest in its gravity equilibrium",
                  min_value=-math.pi, max_value=math.pi, read_only=True),
    ParameterSpec("seed", 0, "seed of the sensor noise generators", min_value=0,
                  max_value=2**31 - 1, read_only=True),
    ParameterSpec("sensor_noise", True, "strain gauge noise and periodic disturbance on/off",
                  read_only=True),
    ParameterSpec("computation_delay", False,
                  "apply each command one sample late (the rig's one-sample computation delay)",
                  read_only=True),
    ParameterSpec("watchdog_timeout", 0.05,
                  "real-time mode: no valid command for this long -> zero torque [s]",
                  min_value=1.0e-3, max_value=10.0),
    ParameterSpec("command_reject_limit", 100.0,
                  "commands with |torque| above this [N m] are implausible: rejected and "
                  "counted, not clamped (must be >= the link's torque_limit)",
                  min_value=0.0, max_value=1.0e6, read_only=True),
    ParameterSpec("torque_rate_limit", 1000.0,
                  "real-time mode: hub torque rate limit [N m/s], as the hardware bridge applies "
                  "it (a drop to zero by the watchdog is not limited)", min_value=1.0,
                  max_value=1.0e6, read_only=True),
    ParameterSpec("max_duration", 0.0,
                  "stop (exit code 0) at this simulated time [s]; 0 = run until stopped",
                  min_value=0.0, max_value=1.0e6),
    ParameterSpec("lockstep_timeout", 0.5,
                  "lock-step mode: re-publish the sample if no command came for this long "
                  "(wall clock) [s]", min_value=0.01, max_value=60.0),
    ParameterSpec("true_state_rate", 0.0,
                  "publish the true state on 'true_state' at this wall-clock rate [Hz], off the "
                  "loop (for the visualiser); 0 = off", min_value=0.0, max_value=200.0,
                  read_only=True),
    *START_PARAMETERS,
]


def _time_msg(seconds: float) -> Time:
    """Seconds -> builtin_interfaces/Time (rounded to the nanosecond, so stamps compare exactly)."""
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class SimNode(Node):
    """The simulated plant as a ROS node (see the module docstring for the two modes)."""

    def __init__(self, **node_kwargs):
        super().__init__("sim_node", **node_kwargs)
        from flexlink_model import FlexibleLinkModel, link_parameters

        from .rig import RigConfig, SimulatedRig

        p = declare_parameters(self, PARAMETERS, on_change=self._on_parameters_changed)
        self.exit_code = None
        self._period = p["control_period"]
        self._lockstep = p["lockstep"]
        self._watchdog_timeout = p["watchdog_timeout"]
        self._max_duration = p["max_duration"]
        self._lockstep_timeout = p["lockstep_timeout"]

        link = link_parameters(p["link_parameters_file"])
        self._rig = SimulatedRig(FlexibleLinkModel(link), RigConfig(
            dt=self._period, seed=p["seed"], strain_noise=p["sensor_noise"],
            computation_delay=p["computation_delay"]))
        self._sample = self._rig.reset(p["initial_angle"])
        try:
            self._plant = PlantSafety(SafetyLimits(
                torque_limit=self._rig.torque_limit, torque_rate_limit=p["torque_rate_limit"],
                command_reject_limit=p["command_reject_limit"],
                # The simulated rig has no end stops to protect: no soft position limits.
                position_min=-math.inf, position_max=math.inf,
                watchdog_timeout=p["watchdog_timeout"], period=self._period))
        except ValueError as exc:
            raise ParameterConfigError(f"sim_node parameters: {exc}") from None
        self._safety = self._plant.supervisor

        self._joint_pub = self.create_publisher(JointState, topics.JOINT_STATES,
                                                qos.publisher_profile(qos.SAMPLES))
        self._strain_pub = self.create_publisher(Float64, topics.STRAIN,
                                                 qos.publisher_profile(qos.SAMPLES))
        self._clock_pub = (self.create_publisher(ClockMsg, topics.CLOCK,
                                                 qos.publisher_profile(qos.CLOCK))
                           if self._lockstep else None)
        self._command_sub = self.create_subscription(
            Float64, topics.TORQUE_COMMAND, with_message_info(self._on_command),
            qos.COMMAND_LATEST)
        self._start_gate = LoopStartGate(self, self._joint_pub, self._command_sub,
                                         p["start_min_subscribers"], p["start_delay"])

        self._throttle = Throttle()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._published_at = None           # perf_counter when the current sample went out
        self._answered = True               # the current sample got its first command
        self._unanswered = 0                # real-time: samples whose period ended without one
        self._latency = LoopStatistics(target_period=self._period)   # sample -> command
        # period.overruns counts missed ticks (over 1.5 T), as the warning does: against T
        # itself, microseconds of jitter made half of all periods "overruns".
        self._period_stats = LoopStatistics(
            target_period=DiagnosticsPublisher.MISSED_TICK_FACTOR * self._period)
        self._republished = 0
        self._unexpected_commands = 0       # lock-step: a command while none was awaited
        self._awaiting = False              # lock-step: sample out, its command not yet in
        self._started = False
        self._stopped = False
        self._fault: str | None = None      # why the simulation stopped by itself (divergence)
        # The real-time loop thread and the executor thread (commands, diagnostics) share the
        # state above; re-entrant because a final diagnostics status is built inside a tick.
        self._lock = threading.RLock()
        self._pacer = Pacer(self._period)
        self._loop_stop = threading.Event()
        self._diagnostics = DiagnosticsPublisher(self, self._status, hardware_id="simulated rig", stamp_ns=(lambda: round(self._sample.t * 1e9)) if self._lockstep else None)
        if p["true_state_rate"] > 0:
            # A timer on the executor, not in the loop: it reads the latest sample (immutable).
            from flexlink_ros.state_msg import encode_state, state_names
            names = state_names(self._rig.model.n_elastic)
            pub = self.create_publisher(Float64MultiArray, topics.TRUE_STATE,
                                        qos.publisher_profile(qos.DIAGNOSTICS))
            self._true_state_timer = self.create_timer(
                1.0 / p["true_state_rate"], lambda: pub.publish(encode_state(
                    self._sample.t, self._sample.true_state, names)), clock=self._steady)
        create_estop_services(self, self._plant, self._lock)

        if self._lockstep:
            # Wall-clock (steady) timer: polls the start condition, then watches for a stall.
            self._lockstep_timer = self.create_timer(
                min(0.05, self._lockstep_timeout / 2), self._lockstep_watch, clock=self._steady)
        else:
            # A dedicated thread on absolute deadlines, like hw_bridge_node's loop, not an rclpy
            # timer: the tick then waits behind no other callback (the gain measured in the loop
            # is in flexlink_ros/pacer.py).
            self._loop_thread = threading.Thread(target=self._realtime_loop, name="sim_loop",
                                                 daemon=True)
            self._loop_thread.start()
        self.get_logger().info(
            f"simulated rig: {link.n_elements} elements, period {self._period * 1e3:g} ms, "
            f"{'lock-step' if self._lockstep else 'real-time'} mode, "
            f"initial angle {math.degrees(p['initial_angle']):g} deg")
        announce_ready(self)

    # ------------------------------------------------------------------ parameters
    def _on_parameters_changed(self, changed):
        if "watchdog_timeout" in changed:
            with self._lock:
                self._watchdog_timeout = changed["watchdog_timeout"]
                self._plant.set_watchdog_timeout(self._watchdog_timeout)
        self._max_duration = changed.get("max_duration", self._max_duration)
        self._lockstep_timeout = changed.get("lockstep_timeout", self._lockstep_timeout)

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg: Float64, info) -> None:
        with self._lock:
            self._take_command(msg, info.get("source_timestamp"))

    def _take_command(self, msg: Float64, published_ns: int | None) -> None:
        verdict = self._plant.take_command(msg.data, published_ns, time.monotonic())
        if not verdict.accepted:
            if self._throttle.ready("rejected", 1.0):
                self.get_logger().warning(f"rejected torque_command: {verdict.reason}")
            return                                   # rejected: counted, never applied
        now = time.perf_counter()
        if not self._answered and self._published_at is not None:
            self._latency.add(now - self._published_at)
            self._answered = True
        if self._lockstep:
            if not self._awaiting:
                # E.g. a command from a controller answering nothing we sent; never stepped on.
                self._unexpected_commands += 1
                return
            self._awaiting = False
            # The rig saturates at the actuator limit exactly as the supervisor's clamp would,
            # so the applied torque is the offline run's; a latched stop applies zero.
            self._step_and_publish(0.0 if self._safety.estop_latched else float(msg.data))

    # ------------------------------------------------------------------ real-time mode
    def _realtime_loop(self) -> None:
        lower_timer_slack()
        shorten_gil_switch_interval()
        try:
            while not self._loop_stop.is_set() and not self._stopped:
                self._pacer.wait()
                with self._lock:
                    self._realtime_tick()
        except Exception as exc:  # a bug: make the plant safe, then let the node stop (exit 1)
            traceback.print_exc()
            with self._lock:
                self._stopped = True
            self.get_logger().error(f"real-time loop failed, torque zeroed, stopping: {exc!r}")
            self.exit_code = 1

    def _realtime_tick(self) -> None:
        if self._stopped:
            return
        if not self._started:
            if self._start_gate.ready():
                self._started = True
                self._holding_zero = True            # until the first valid command
                self._pacer.resync()                 # the plant's periods count from here
                self._publish_sample()               # sample 0: the initial state
            return
        self._diagnostics.warn_missed_tick(self._period_stats.tick(time.perf_counter()),
                                           self._period)
        if not self._answered:
            self._unanswered += 1
        now = time.monotonic()
        self._plant.tick(now, time.time_ns())
        # Commands arrive asynchronously here: two answers landing in one period would apply two
        # controller increments at once, so the plant limits the rate itself, like the bridge.
        # (Lock-step needs no such limit: one command per sample.)
        out = self._plant.output(self._sample.position, now)
        if self._holding_zero and not out.watchdog_tripped:
            self.get_logger().info("commands arriving: applying them")
        self._holding_zero = out.watchdog_tripped
        if (out.watchdog_tripped and self._safety.counters.commands_accepted
                and self._throttle.ready("watchdog", 1.0)):
            self.get_logger().warning(
                f"no valid torque_command for more than {self._watchdog_timeout:g} s: "
                "applying zero torque")
        if out.position_limited and self._throttle.ready("position_limit", 1.0):
            self.get_logger().error(f"soft limit: {self._safety.latched.get('soft_limit', '')}: "
                                    "zero torque until reset_estop")
        self._step_and_publish(out.torque)

    # ------------------------------------------------------------------ lock-step mode
    def _lockstep_watch(self) -> None:
        if self._stopped:
            return
        if not self._started:
            if self._start_gate.ready():
                self._started = True
                self._publish_sample()
                self._awaiting = True
            return
        if self._awaiting and time.perf_counter() - self._published_at > self._lockstep_timeout:
            self._republished += 1
            if self._throttle.ready("republish", 2.0):
                self.get_logger().warning(
                    f"lock-step: no command for sample t = {self._sample.t:.4f} s within "
                    f"{self._lockstep_timeout:g} s; re-publishing it (same stamp) "
                    f"[{self._republished} re-publications so far]")
            self._publish_sample()

    # ------------------------------------------------------------------ common
    def _step_and_publish(self, torque: float) -> None:
        if self._lockstep:
            self._period_stats.tick(time.perf_counter())
        try:
            self._sample = self._rig.step(torque)
        except SimulationDiverged as exc:
            # Numerical trouble is a fault of the simulation, not of the caller: stop safely
            # with a clear message and a non-zero exit code, rather than publish garbage. The
            # last diagnostics status says so at ERROR level, and is waited for (acknowledged)
            # before the node exits, so a recorder has it in the bag, not only the log.
            self._fault = f"simulation diverged, stopped, torque zero: {exc}"
            self.get_logger().error(f"simulation diverged, stopping: {exc}")
            self._finish(exit_code=1)
            if not self._diagnostics.publish_final(timeout_s=1.0):
                self.get_logger().warning("the final ERROR diagnostics status was not "
                                          "acknowledged by every subscriber within 1 s")
            return
        if self._max_duration > 0 and self._sample.t >= self._max_duration - 1e-9:
            self._finish()
            return
        self._publish_sample()
        if self._lockstep:
            self._awaiting = True

    def _publish_sample(self) -> None:
        s = self._sample
        stamp = (_time_msg(s.t) if self._lockstep else self.get_clock().now().to_msg())
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=stamp))
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = [topics.JOINT_NAME]
        msg.position = [float(s.position)]
        msg.velocity = [float(s.velocity)]
        msg.effort = [float(s.effort)]
        self._joint_pub.publish(msg)
        self._strain_pub.publish(Float64(data=float(s.strain)))
        self._published_at = time.perf_counter()
        self._answered = False

    def _finish(self, exit_code: int = 0) -> None:
        self._stopped = True
        self._awaiting = False
        if exit_code == 0:
            self.get_logger().info(f"max_duration {self._max_duration:g} s of simulated time "
                                   "reached: stopping")
        self.exit_code = exit_code

    def on_shutdown(self) -> None:
        """Zero the torque: whatever happens next, nothing keeps pushing the link."""
        self._loop_stop.set()
        with self._lock:
            self._stopped = True
            self._awaiting = False
        if not self._lockstep:
            self._loop_thread.join(timeout=1.0)
        self._wait_for_delivery(self.DELIVERY_TIMEOUT_S)
        self.get_logger().info(f"shutting down at t = {self._sample.t:.3f} s: torque zeroed")

    #: How long shutting down waits for reliable subscribers to acknowledge the last samples.
    DELIVERY_TIMEOUT_S = 5.0

    def _wait_for_delivery(self, timeout_s: float) -> None:
        """Wait until every reliable subscriber acknowledged what was published: a subscriber
        that fell behind (a recorder on a loaded machine) would otherwise lose the samples still
        in flight when this process, their only writer, goes away."""
        from rclpy.duration import Duration
        deadline = time.monotonic() + timeout_s
        for pub in (self._joint_pub, self._strain_pub, self._clock_pub):
            if pub is None:
                continue
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                self.get_logger().warning(f"{pub.topic_name}: not every subscriber acknowledged "
                                          f"the last samples within {timeout_s:g} s")
                return

    def _status(self):
        with self._lock:
            return self._status_locked()

    def _status_locked(self):
        values = {
            "mode": "lockstep" if self._lockstep else "realtime",
            "sim_time_s": f"{self._sample.t:.6f}",
            "commands": self._safety.counters.commands_accepted,
            "applied_torque_nm": f"{self._sample.effort:.6g}",
            "watchdog_tripped": (not self._lockstep) and self._safety.watchdog_tripped,
            "watchdog_trips": self._safety.counters.watchdog_trips,
            "unanswered_samples": self._unanswered,
            "lockstep_republished": self._republished,
            "unexpected_commands": self._unexpected_commands,
            "schedule_restarts": self._pacer.restarts,
            "lost_periods": f"{self._pacer.lost_periods:.1f}",
        }
        values.update(self._period_stats.as_key_values("period"))
        values.update(self._latency.as_key_values("latency"))
        values.update(self._plant.key_values())
        level, message = self._plant.level(watchdog=self._started and not self._lockstep)
        if self._lockstep and not self._started and level == OK:
            level, message = WARN, "lock-step: waiting for subscribers"
        if self._stopped:
            level, message = OK, "stopped, torque zero"
        if self._fault is not None:
            level, message = ERROR, self._fault
            values["fault"] = self._fault
        return level, message, values


def main(args=None) -> int:
    return run(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
