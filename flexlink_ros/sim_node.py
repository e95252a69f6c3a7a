"""sim_node: the simulated rig (nonlinear model + sensors + actuator) behind the rig's topics.

A drop-in for ``hw_bridge_node``: publishes ``joint_states`` (joint ``hub``: position [rad],
velocity [rad/s], effort = torque actually applied [N m]; header stamp = sample time) and
``strain``, subscribes ``torque_command``. All the physics is in
:class:`flexlink_sim.rig.SimulatedRig`, wrapped as a device driver
(:class:`flexlink_sim.sim_driver.SimDriver`); the loop is the one ``hw_bridge_node`` runs too
(:class:`flexlink_plant.plant_loop.PlantLoop`: pacing, start gate, safety, stamping). This
node only chooses that driver, declares its parameters and publishes.

Two modes (parameter ``lockstep``):

Start (both modes): the link rests at ``initial_angle`` and time does not run until the loop is
connected (:class:`flexlink_ros.start_gate.LoopStartGate`: ``start_min_subscribers`` matched
``joint_states`` subscriptions and a ``torque_command`` publisher, for ``start_delay``).

Real-time
    A dedicated loop thread on absolute deadlines every ``control_period`` of the steady clock
    (:class:`flexlink_plant.pacer.Pacer`; a tick more than a period late restarts the schedule,
    counted as ``schedule_restarts``, and the periods that never ran as ``lost_periods``, both
    from the moment the loop starts); commands arrive on the executor thread. Each tick steps
    the rig one period (``SimulatedRig.step``) under the torque written last and publishes the
    new sample; the first valid command answering a sample is written at once, so it is the
    torque of the next period, as on the bridge. Watchdog, as in the hardware bridge: before the first valid command, and whenever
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
(:class:`flexlink_plant.plant_safety.PlantSafety`): NaN/Inf and values beyond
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
import time
import traceback

from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from flexlink_ros import qos
from flexlink_common import topics
from flexlink_ros.estop_services import create_estop_services
from flexlink_plant.loop_statistics import ERROR, OK, WARN
from flexlink_ros.diagnostics import DiagnosticsPublisher
from flexlink_ros.managed_node import AUTOSTART, ManagedNode
from flexlink_ros.node_main import run
from flexlink_ros.readiness import announce_ready
from flexlink_ros.params import (DIAGNOSTICS_PERIOD, LINK_PARAMETERS_FILE, ParameterConfigError,
                                 ParameterSpec, declare_parameters)
from flexlink_ros.message_info import with_message_info
from flexlink_common.stamps import split_stamp_ns
from flexlink_plant.plant_safety import PlantSafety
from flexlink_plant.plant_loop import PlantLoop
from flexlink_ros.start_gate import START_PARAMETERS, LoopStartGate
from flexlink_ros.deadline_parameters import DEADLINE_PARAMETERS, budget_from_parameters

from flexlink_sim.rig import SimulationDiverged
from flexlink_sim.sim_driver import (COMMAND_REJECT_LIMIT, TORQUE_RATE_LIMIT, WATCHDOG_TIMEOUT,
                                     SimDriver, sim_safety_limits)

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
    ParameterSpec("watchdog_timeout", WATCHDOG_TIMEOUT,
                  "real-time mode: no valid command for this long -> zero torque [s]",
                  min_value=1.0e-3, max_value=10.0),
    ParameterSpec("command_reject_limit", COMMAND_REJECT_LIMIT,
                  "commands with |torque| above this [N m] are implausible: rejected and "
                  "counted, not clamped (must be >= the link's torque_limit)",
                  min_value=0.0, max_value=1.0e6, read_only=True),
    ParameterSpec("torque_rate_limit", TORQUE_RATE_LIMIT,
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
    *DEADLINE_PARAMETERS,
    DIAGNOSTICS_PERIOD,
    AUTOSTART,
]


def _time_msg(stamp_ns: int) -> Time:
    sec, nanosec = split_stamp_ns(stamp_ns)
    return Time(sec=sec, nanosec=nanosec)


class SimNode(ManagedNode):
    """The simulated plant as a managed ROS node: a :class:`SimDriver` under the shared
    :class:`~flexlink_plant.plant_loop.PlantLoop` (see the module docstring).

    Lifecycle (:mod:`flexlink_ros.managed_node`): configure builds the model, the simulated rig
    and its driver, the safety path and the loop (real time: its thread starts, the start gate
    closed, so simulated time does not run); activate opens the start gate (the first sample
    goes out once the loop is connected, the drive is enabled once a command answers one);
    deactivate closes it (zero torque, drive disabled, simulated time stops); cleanup stops the
    loop and drops the rig.
    """

    def __init__(self, **node_kwargs):
        super().__init__("sim_node", **node_kwargs)
        p = declare_parameters(self, PARAMETERS, on_change=self._on_parameters_changed)
        self._p = p
        self._period = p["control_period"]
        self._lockstep = p["lockstep"]
        self._max_duration = p["max_duration"]
        self._fault: str | None = None      # why the simulation stopped by itself (divergence)
        self._driver: SimDriver | None = None
        self._plant: PlantSafety | None = None
        self._loop: PlantLoop | None = None
        self._gate_open = False             # active: the loop may start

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
        self._diagnostics = DiagnosticsPublisher(
            self, self._status, p[DIAGNOSTICS_PERIOD.name], hardware_id=SimDriver.name,
            stamp_ns=(lambda: round(self._driver.sample.t * 1e9) if self._driver else 0)
            if self._lockstep else None)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        if p["true_state_rate"] > 0:
            # A timer on the executor, not in the loop: it reads the latest sample (immutable).
            from flexlink_ros.state_msg import LinkState, encode_state
            pub = self.create_publisher(LinkState, topics.TRUE_STATE,
                                        qos.publisher_profile(qos.DIAGNOSTICS))

            def publish_true_state():
                driver = self._driver
                if driver is None:
                    return
                s = driver.sample
                pub.publish(encode_state(s.t, s.true_state, self._state_names, s.effort,
                                         s.true_strain))
            self._true_state_timer = self.create_timer(1.0 / p["true_state_rate"],
                                                       publish_true_state, clock=self._steady)
        create_estop_services(self, lambda: None if self._loop is None else (
            self._plant, self._loop.lock, self._loop.estop_written))
        if self._lockstep:
            # Wall-clock (steady) timer: polls the start condition, then watches for a stall.
            # Made here, not in configure: every timer exists before the executor spins
            # (flexlink_ros.node_main).
            self._lockstep_timer = self.create_timer(
                min(0.05, p["lockstep_timeout"] / 2), self._poll_lockstep, clock=self._steady)
        self.start_lifecycle(p[AUTOSTART.name])

    @property
    def exit_code(self) -> int | None:
        return None if self._loop is None else self._loop.exit_code

    # ------------------------------------------------------------------ lifecycle
    def _configure(self) -> None:
        from flexlink_model import FlexibleLinkModel, link_parameters

        from flexlink_sim.rig import RigConfig, SimulatedRig
        from flexlink_ros.state_msg import state_names
        p = self._p
        link = link_parameters(p["link_parameters_file"])
        rig = SimulatedRig(FlexibleLinkModel(link), RigConfig(
            dt=self._period, seed=p["seed"], strain_noise=p["sensor_noise"],
            computation_delay=p["computation_delay"]))
        try:
            plant = PlantSafety(sim_safety_limits(
                rig, self._lockstep, watchdog_timeout=p["watchdog_timeout"],
                torque_rate_limit=p["torque_rate_limit"],
                command_reject_limit=p["command_reject_limit"]))
        except ValueError as exc:
            raise ParameterConfigError(f"sim_node parameters: {exc}") from None
        driver = SimDriver(rig, p["initial_angle"], lockstep=self._lockstep)
        driver.open()
        self._state_names = state_names(rig.model.n_elastic)
        self._fault = None
        self._driver, self._plant, self._safety = driver, plant, plant.supervisor
        self._loop = PlantLoop(
            driver, plant, self._period, convert=driver.measure,
            publish=self._publish_sample, ready=lambda: self._gate_open and self._start_gate.ready(),
            lockstep=self._lockstep, lockstep_timeout=p["lockstep_timeout"],
            log=self.get_logger(), ros_now_ns=lambda: self.get_clock().now().nanoseconds,
            on_failure=self._on_loop_failure,
            deadline=None if self._lockstep else budget_from_parameters(p, self._period))
        self._loop.timing = self._diagnostics
        if not self._lockstep:
            # A dedicated thread on absolute deadlines, not an rclpy timer: the tick then waits
            # behind no other callback (the gain measured in the loop is in flexlink_plant/pacer.py).
            # Until activate opens the gate it does not step the simulation.
            self._loop.start_thread("sim_loop")
        self.get_logger().info(
            f"simulated rig: {link.n_elements} elements, period {self._period * 1e3:g} ms, "
            f"{'lock-step' if self._lockstep else 'real-time'} mode, "
            f"initial angle {math.degrees(p['initial_angle']):g} deg")

    def _activate(self) -> None:
        self._gate_open = True
        announce_ready(self)

    def _deactivate(self) -> None:
        self._gate_open = False
        self._loop.close_gate()
        self.get_logger().info("inactive: zero torque, drive disabled, simulated time stopped "
                               f"at t = {self._driver.sample.t:.3f} s")

    def _cleanup(self) -> None:
        self._loop.shutdown(join_timeout_s=1.0)
        self._loop = self._driver = self._plant = None

    def _end(self) -> None:
        """Zero the torque: whatever happens next, nothing keeps pushing the link."""
        self._gate_open = False
        if self._loop is None:
            return
        self._loop.shutdown(join_timeout_s=1.0)
        self._wait_for_delivery(self.DELIVERY_TIMEOUT_S)
        self.get_logger().info(f"shutting down at t = {self._driver.sample.t:.3f} s: "
                               "torque zeroed")

    def _poll_lockstep(self) -> None:
        loop = self._loop
        if loop is not None:
            loop.poll_lockstep()

    # ------------------------------------------------------------------ parameters
    def _on_parameters_changed(self, changed):
        self._p.update(changed)            # what the next configure builds with
        self._max_duration = changed.get("max_duration", self._max_duration)
        loop = self._loop
        if loop is None:
            return
        if "watchdog_timeout" in changed:
            with loop.lock:
                self._plant.set_watchdog_timeout(changed["watchdog_timeout"])
        if "lockstep_timeout" in changed:
            loop.lockstep_timeout = changed["lockstep_timeout"]

    # ------------------------------------------------------------------ the loop's edges
    def _on_command(self, msg: Float64, info) -> None:
        loop = self._loop
        if loop is not None:
            loop.take_command(msg.data, info.get("source_timestamp"))

    def _publish_sample(self, sample) -> None:
        """PlantLoop's publisher (its lock held): the sample on joint_states and strain."""
        if self._driver.reached(self._max_duration):
            self.get_logger().info(f"max_duration {self._max_duration:g} s of simulated time "
                                   "reached: stopping")
            self._loop.finish(exit_code=0)
            return
        stamp = _time_msg(sample.stamp_ns)
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=stamp))
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = [topics.JOINT_NAME]
        msg.position = [sample.position]
        msg.velocity = [sample.velocity]
        msg.effort = [sample.effort]
        self._joint_pub.publish(msg)
        self._strain_pub.publish(Float64(data=sample.strain))

    def _on_loop_failure(self, exc: BaseException) -> None:
        """The loop stopped (torque zero). A diverging simulation is a fault of the
        simulation, not of the caller: the last diagnostics status says so at ERROR level, and
        is waited for (acknowledged) before the node exits, so a recorder has it in the bag."""
        if isinstance(exc, SimulationDiverged):
            self._fault = f"simulation diverged, stopped, torque zero: {exc}"
            self.get_logger().error(f"simulation diverged, stopping: {exc}")
        else:
            traceback.print_exc()
            self._fault = f"plant loop failed, stopped, torque zero: {exc!r}"
            self.get_logger().error(f"real-time loop failed, torque zeroed, stopping: {exc!r}")
        if not self._diagnostics.publish_final(timeout_s=1.0):
            self.get_logger().warning("the final ERROR diagnostics status was not "
                                      "acknowledged by every subscriber within 1 s")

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
        loop = self._loop
        if loop is None:
            return OK, f"{self.lifecycle_state}: not configured, no torque", {
                "lifecycle_state": self.lifecycle_state}
        with loop.lock:
            level, message, values = self._status_locked(loop)
        values["lifecycle_state"] = self.lifecycle_state
        if not self._gate_open and level != ERROR:
            level, message = OK, f"{self.lifecycle_state}: zero torque, drive disabled"
        return level, message, values

    def _status_locked(self, loop):
        sample = self._driver.sample
        pacer = loop.pacer
        values = {
            "mode": "lockstep" if self._lockstep else "realtime",
            "sim_time_s": f"{sample.t:.6f}",
            "commands": self._safety.counters.commands_accepted,
            "applied_torque_nm": f"{sample.effort:.6g}",
            # What the loop wrote last (applied from the next step on), and whether the drive
            # is enabled: zero and false while inactive.
            "torque_sent_nm": f"{loop.torque_sent:.6g}",
            "drive_enabled": loop.started and loop.controller_seen and not loop.stopped,
            "watchdog_tripped": (not self._lockstep) and self._safety.watchdog_tripped,
            "watchdog_trips": self._safety.counters.watchdog_trips,
            "unanswered_samples": loop.unanswered,
            "samples_published": loop.samples_published,
            "lockstep_republished": loop.republished,
            "unexpected_commands": loop.unexpected_commands,
            "schedule_restarts": pacer.restarts if pacer is not None else 0,
            "lost_periods": f"{pacer.lost_periods if pacer is not None else 0.0:.1f}",
        }
        values.update(loop.period_stats.as_key_values("period"))
        values.update(loop.latency.as_key_values("latency"))
        if loop.deadline is not None:
            values.update(loop.deadline.key_values())
        values.update(self._plant.key_values())
        level, message = self._plant.level(watchdog=loop.started and not self._lockstep)
        if self._lockstep and not loop.started and level == OK:
            level, message = WARN, "lock-step: waiting for subscribers"
        if loop.stopped and not loop.failure:
            level, message = OK, "stopped, torque zero"
        if self._fault is not None:
            level, message = ERROR, self._fault
            values["fault"] = self._fault
        return level, message, values


def main(args=None) -> int:
    return run(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
