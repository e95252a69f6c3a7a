"""What ``mpc_node`` and ``lq_node`` share: the estimate/reference in, the torque out.

A controller node is event-driven by ``estimated_state`` (no timer in the chain): each estimate
is decoded (labels and size checked, NaN/Inf rejected and counted), handed with the latest
``reference`` to the ROS-free controller's ``step(x_hat, q_ref)``, and the torque it returns is
published on ``torque_command``. Subclasses only say how to build the controller.

Policies (why):

- No reference yet -> no command. The node does not invent a set-point; it counts the estimate
  (``waiting_for_reference``) and warns. The plant's watchdog (real time) holds zero torque,
  and the lock-step simulator re-publishes the sample, which is answered once the reference is
  in.
- Each sample stamp is answered at most once. An estimate with the stamp already answered is a
  re-delivery (the lock-step simulator re-publishing a sample): it is counted and ignored, so a
  re-publication can never produce a second command for one sample. If the previous command
  for that stamp went out while nobody was subscribed (it may have been lost), it is
  re-published unchanged instead; the controller is not stepped twice.
- An estimate older than the last one answered is out of order: rejected and counted.
- An estimate older than ``stale_after_periods`` control periods when it arrives (the node fell
  behind: a backlog on a loaded machine; or a restarted node handed the estimator's history) gets
  no command: the controller only *observes* it (or, before its first command, ignores it)
  (``observe``: the MPC moves the base of its state increment on, the LQ runs its integral); the
  plant holds the previous torque, and the node catches up with the estimates queued behind it.
  Answering a backlog one by one (the first version) sent commands computed for samples up to
  a second old, and the real-time loop at 1 kHz on a loaded machine went unstable; a node that
  cannot keep up now stops commanding, and the plant's watchdog zeroes the torque. Default 3
  periods: 50 (the plants' 50 ms watchdog at 1 kHz) was tried; the ~1 Hz stalls of 7-110 ms of a
  shared VM were then answered late and the 500 Hz loop went unstable (overshoot 84-91 %),
  where with 3 they are skipped (rise 0.44-0.70 s instead of the lock-step 0.51 s).
- The first estimate resets the controller with the torque the plant applied at that sample
  (carried in the estimate), so the first increment starts from it: no jump beyond the rate
  bound when a controller is started, or restarted, while the plant runs.
"""
from __future__ import annotations

import math
import signal
import time
from collections import Counter, deque

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray

from flexlink_ros import qos, state_msg, topics, validation
from flexlink_ros.diagnostics import OK, WARN, DiagnosticsPublisher, LoopStatistics
from flexlink_ros.params import LINK_PARAMETERS_FILE, ParameterSpec, declare_parameters
from flexlink_ros.throttle import Throttle

__all__ = ["ControllerNode", "COMMON_PARAMETERS"]

COMMON_PARAMETERS = [
    LINK_PARAMETERS_FILE,
    ParameterSpec("control_period", 1.0e-3, "sample and control period [s] (same as the plant's)",
                  min_value=1.0e-4, max_value=0.1, read_only=True),
    ParameterSpec("stale_after_periods", 3.0,
                  "an estimate older than this many control periods on arrival is observed, "
                  "not answered (the node is behind; see the module doc)",
                  min_value=1.0, max_value=1.0e6),
    ParameterSpec("linearization_angle", 0.0,
                  "hub angle of the equilibrium the linear model is taken at [rad]",
                  min_value=-math.pi, max_value=math.pi, read_only=True),
    # settings_file: declared by each node with its own default preset (see DEFAULT_SETTINGS).
]


class ControllerNode(Node):
    """Base class: subclasses implement :meth:`build_controller`.

    Parameters
    ----------
    node_name : str
    extra_parameters : list of ParameterSpec
        Parameters specific to the controller, declared after :data:`COMMON_PARAMETERS`.
    **node_kwargs
        Passed to ``rclpy.node.Node`` (``context``, ``cli_args``, ``namespace``...).
    """

    #: Preset in config/ used when ``settings_file`` is not given (the offline experiment's default).
    DEFAULT_SETTINGS = ""

    def __init__(self, node_name: str, extra_parameters=(), **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        from flexlink_model import FlexibleLinkModel, link_parameters

        settings_spec = ParameterSpec(
            "settings_file", self.DEFAULT_SETTINGS,
            "controller settings: a preset name in config/ (e.g. 'mpc_test1', 'mpc_test2', 'lq') "
            "or a YAML file path", read_only=True)
        self.params = declare_parameters(
            self, list(COMMON_PARAMETERS) + [settings_spec] + list(extra_parameters))
        p = self.params
        link = link_parameters(p["link_parameters_file"])
        self.model = FlexibleLinkModel(link)
        self.dlin = self.model.linearize(p["linearization_angle"]).discretize(p["control_period"])
        self.controller = self.build_controller()
        self._state_names = state_msg.state_names(self.model.n_elastic)

        self._publisher = self.create_publisher(Float64, topics.TORQUE_COMMAND,
                                                qos.publisher_profile(qos.COMMAND))
        self._estimate_sub = self.create_subscription(
            Float64MultiArray, topics.ESTIMATED_STATE, self._on_estimate, qos.ESTIMATE)
        # Say once when the estimator is matched: the bring-up starts the plant only then
        # (Fast DDS may discover the estimator seconds late; the plant must not run meanwhile).
        self._match_timer = self.create_timer(0.02, self._log_estimator_matched,
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_subscription(Float64, topics.REFERENCE, self._on_reference, qos.REFERENCE)

        self._rejections = validation.RejectionCounter(self.get_logger())
        self._throttle = Throttle()
        self._q_ref: float | None = None
        self._last_stamp: float | None = None
        self._last_torque: float | None = None
        self._last_delivered = True          # the last command had a matched subscriber
        self._initialised = False
        self._recent_commands: deque[float] = deque(maxlen=self.RECENT_COMMANDS)
        self._torque_resyncs = 0
        self._unmatched_applied = 0          # consecutive samples not applying any recent command
        self._steps = 0
        self._duplicates = 0
        self._stale = 0
        self._waiting_for_reference = 0
        self._status_counts: Counter[str] = Counter()
        self._qp_status_counts: Counter[str] = Counter()
        self._solve_time = LoopStatistics(target_period=p["control_period"])
        self._period = LoopStatistics(target_period=p["control_period"])
        # Real time only: from the sample's stamp (taken by the plant as it published) to this
        # node's command going out, exact per sample (a Float64 command carries no stamp, so the
        # plant itself can only time "the first command after the sample").
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self._answer_latency = LoopStatistics(target_period=p["control_period"])
        # Same clock, up to this node having decoded the estimate: the answer latency minus this
        # is the node's own share (docs/performance.md splits the loop's latency this way).
        self._receive_latency = LoopStatistics(target_period=p["control_period"])
        self._last_diagnostics: dict = {}
        # (sample stamp, q_ref) each time a new set-point was first used: shows exactly which
        # sample a reference change took effect at (lock-step runs are compared with the offline
        # experiment on this), bounded so diagnostics stay small.
        self._reference_changes: deque[tuple[float, float]] = deque(maxlen=20)
        self._applied_q_ref: float | None = None
        self._diagnostics = DiagnosticsPublisher(self, self._status, hardware_id=f"{type(self.controller).__name__} controller")
        self.get_logger().info(f"{type(self.controller).__name__} ready "
                               f"(linearised at {math.degrees(p['linearization_angle']):g} deg)")

    def build_controller(self):
        """Return the ROS-free controller (``reset(z_prev)``, ``step(x_hat, q_ref)``)."""
        raise NotImplementedError

    def reset_controller(self, estimate) -> None:
        """Start from the torque the plant is applying (the estimate's ``applied_torque`` entry),
        so a controller started or restarted mid-run moves on from it within its rate bound; if
        the estimator does not send it, from the equilibrium torque at the estimated angle."""
        if state_msg.APPLIED_TORQUE in estimate.names:
            z_prev = float(estimate.values[estimate.names.index(state_msg.APPLIED_TORQUE)])
        else:
            z_prev = self.model.equilibrium(float(estimate.values[self.model.n_elastic])).torque
        self.controller.reset(z_prev)

    #: An applied torque farther than this from each of our recent commands means the plant
    #: overrode them [N m] (the bridge sends float32 over UDP: 1e-5 N m is far above its
    #: rounding at 10 N m, ~5e-7, and far below any real override).
    OVERRIDE_TOLERANCE_NM = 1e-5
    #: How many of our last commands the applied torque is compared with. In lock-step it is
    #: the previous one; in real time a command is applied one period after it arrives and,
    #: on a loaded machine, several periods after its sample, so the applied torque can be a
    #: command a few periods old. With only the last two compared (the first version), every
    #: such late command counted as an override and the controller restarted from that old
    #: torque, throwing away its newer moves: the real-time loop at 500 Hz then never reached
    #: the set-point. 50 periods is the plant's 50 ms watchdog at 1 kHz: a real override (zero
    #: torque, a limit) lasts longer than that and is then still seen.
    RECENT_COMMANDS = 50
    #: Consecutive samples whose applied torque matches none of the recent commands before it
    #: counts as an override. A real-time plant limits the torque rate (two answers landing in
    #: one period would otherwise apply two increments at once), so it applies an intermediate
    #: torque for a period or two and then reaches our command; restarting from that transient
    #: (the first version did, at once) threw away the command already on its way and, at
    #: 500 Hz after a 0.3 s stall, drove the loop into a limit cycle at the rate bound (686
    #: resyncs in 2 s). A watchdog, e-stop or limit override lasts far longer than 5 samples.
    OVERRIDE_PERSISTENCE = 5

    def _resync_if_overridden(self, estimate) -> None:
        """Continue from the applied torque when the plant did not apply what we commanded.

        The applied torque at a sample is one of our recent commands (the previous one in
        lock-step, an older one when the plant applies commands late, see
        ``RECENT_COMMANDS``); anything else, for ``OVERRIDE_PERSISTENCE`` samples in a row, or
        exactly zero at once, is the plant's watchdog, limits or e-stop. Continuing from our own last command then would
        add the next increment to a torque that was never applied, which is a jump when the
        plant hands control back.
        """
        if state_msg.APPLIED_TORQUE not in estimate.names or len(self._recent_commands) < 2:
            return
        applied = float(estimate.values[estimate.names.index(state_msg.APPLIED_TORQUE)])
        # Newest first: the match is nearly always the newest command or the one before it
        # (scanning all 50 from the oldest cost ~15 us per step).
        tolerance = self.OVERRIDE_TOLERANCE_NM
        if any(abs(applied - c) <= tolerance for c in reversed(self._recent_commands)):
            self._unmatched_applied = 0
            return
        self._unmatched_applied += 1
        # Zero torque is what every override applies (watchdog, e-stop, disabled drive, driver
        # error): taken at once, so the controller restarts from 0 within its own rate bound
        # instead of ramping on from its pre-gap command while the plant applies nothing.
        if applied == 0.0 or self._unmatched_applied >= self.OVERRIDE_PERSISTENCE:
            self._unmatched_applied = 0
            self.controller.resync_torque(applied)
            self._torque_resyncs += 1
            if self._throttle.ready("resync", 1.0):
                self.get_logger().warning(
                    f"the plant applied {applied:.4g} N m, not our command: continuing from it "
                    "(plant-side watchdog, limit or e-stop)")

    #: An estimate "older" than this [s] is on another clock, not late.
    CLOCK_MISMATCH_S = 3600.0

    def _is_stale(self, stamp: float, arrival: float) -> bool:
        """Older than ``stale_after_periods`` at ``arrival`` (node clock: sim time in lock-step)."""
        age = arrival - stamp
        if abs(age) > self.CLOCK_MISMATCH_S:
            # Stamps on another time base (e.g. lock-step sim time while this node runs on the
            # wall clock): age means nothing, and calling everything stale would stop the loop.
            if self._throttle.ready("clock_mismatch", 10.0):
                self.get_logger().error(
                    f"estimate stamps are {age:.0f} s from this node's clock: not the same "
                    "clock (use_sim_time must match the plant's mode); staleness not checked")
            return False
        if age <= self.params["stale_after_periods"] * self.params["control_period"]:
            return False
        self._stale += 1
        if self._throttle.ready("stale", 1.0):
            self.get_logger().warning(
                f"estimate {age * 1e3:.1f} ms old on arrival: observed, not answered (the node "
                "is behind; the plant holds the previous torque)")
        return True

    def _log_estimator_matched(self) -> None:
        publishers = self._estimate_sub.get_publisher_count()
        if publishers:
            self.get_logger().info(f"matched estimated_state ({publishers} publisher(s))")
            self._match_timer.cancel()

    # ------------------------------------------------------------------ inputs
    def _on_reference(self, msg: Float64) -> None:
        q_ref = self._rejections.accept(validation.finite_float, msg, what="reference")
        if q_ref is None:
            return
        if self._q_ref != q_ref:
            self.get_logger().info(f"reference {math.degrees(q_ref):.4g} deg")
        self._q_ref = q_ref

    def _decode(self, msg):
        estimate = state_msg.decode_state(msg)
        if estimate.names[:len(self._state_names)] != tuple(self._state_names):
            raise state_msg.StateLayoutError(
                f"labels start with {','.join(estimate.names[:4])}..., expected the model's "
                f"state {','.join(self._state_names[:4])}... ({len(self._state_names)} entries)",
                reason="wrong_layout")
        return estimate

    def _on_estimate(self, msg: Float64MultiArray) -> None:
        estimate = self._rejections.accept(self._decode, msg, what="estimated_state")
        if estimate is None:
            return                                    # rejected: counted, never acted on
        if self._last_stamp is not None and estimate.stamp <= self._last_stamp:
            if estimate.stamp < self._last_stamp:
                self._rejections.reject("estimated_state", validation.MessageRejected(
                    "out_of_order", f"stamp {estimate.stamp:.6f} s is older than the last "
                    f"answered {self._last_stamp:.6f} s"))
                return
            self._duplicates += 1
            if not self._last_delivered:               # it may have been lost: send it again
                self._publish(self._last_torque)
            return
        if self._q_ref is None:
            self._waiting_for_reference += 1
            if self._throttle.ready("no_reference", 2.0):
                self.get_logger().warning("estimate received but no reference yet: no command")
            return
        arrival = self.get_clock().now().nanoseconds * 1e-9
        if not self._use_sim_time:
            self._receive_latency.add(arrival - estimate.stamp)
        x_hat = estimate.values
        if self._is_stale(estimate.stamp, arrival):
            if self._initialised:
                self.controller.observe(x_hat, self._q_ref)
            # else: not even a start from it (a restarted node may be handed the estimator's
            # history, seconds old): the controller starts on the first fresh estimate.
            self._last_stamp = estimate.stamp
            return
        reference_changed = self._q_ref != self._applied_q_ref
        if reference_changed:
            self._applied_q_ref = self._q_ref
            self._reference_changes.append((estimate.stamp, self._q_ref))
        if not self._initialised:
            self.reset_controller(estimate)
            self._initialised = True
        else:
            self._resync_if_overridden(estimate)
        self._period.tick(time.perf_counter())
        result = self.controller.step(x_hat, self._q_ref)
        torque = float(result.torque)
        if not math.isfinite(torque):
            # The controllers promise a finite, limited torque; if that were ever broken, send
            # nothing (the plant's watchdog zeroes the torque) rather than pass it on.
            self._rejections.reject("controller output", validation.MessageRejected(
                "non_finite_output", f"controller returned torque {torque!r}"))
        else:
            self._publish(torque)             # first: the plant is waiting; bookkeeping after
            if not self._use_sim_time:
                self._answer_latency.add(self.get_clock().now().nanoseconds * 1e-9 - estimate.stamp)
            self._last_stamp = estimate.stamp
            self._last_torque = torque
            self._recent_commands.append(torque)
        self._steps += 1
        self._solve_time.add(result.solve_time_s)
        self._status_counts[result.status] += 1
        qp_status = result.diagnostics.get("qp_status")
        if qp_status is not None:
            self._qp_status_counts[str(qp_status)] += 1
            if str(qp_status) == "sigint":
                # OSQP catches SIGINT while it solves (and reports "sigint"), so our handler never
                # saw the Ctrl-C / the bring-up's stop: deliver it again, now that OSQP's handler
                # is gone, so the node stops in order instead of waiting for SIGTERM.
                signal.raise_signal(signal.SIGINT)
        self._last_diagnostics = result.diagnostics
        if reference_changed:
            self._diagnostics.publish_now()

    def _publish(self, torque: float) -> None:
        self._publisher.publish(Float64(data=torque))
        self._last_delivered = self._publisher.get_subscription_count() > 0

    # ------------------------------------------------------------------ diagnostics
    def _status(self):
        values = {
            "steps": self._steps,
            "reference_rad": "none" if self._q_ref is None else f"{self._q_ref:.6g}",
            "last_torque_nm": "none" if self._last_torque is None else f"{self._last_torque:.6g}",
            "duplicate_estimates": self._duplicates,
            "stale_estimates": self._stale,
            "torque_resyncs": self._torque_resyncs,
            "waiting_for_reference": self._waiting_for_reference,
            # "stamp:q_ref;..." [s]:[rad], full precision (repr) so a test can replay it exactly.
            "reference_changes": ";".join(f"{t!r}:{q!r}" for t, q in self._reference_changes),
        }
        values.update(self._solve_time.as_key_values("solve_time"))
        values.update(self._period.as_key_values("period"))
        values.update(self._answer_latency.as_key_values("answer_latency"))
        values.update(self._receive_latency.as_key_values("receive_latency"))
        values.update({f"status.{k}": v for k, v in sorted(self._status_counts.items())})
        values.update({f"qp_status.{k}": v for k, v in sorted(self._qp_status_counts.items())})
        values.update({f"last.{k}": v for k, v in self._last_diagnostics.items()
                       if isinstance(v, (int, float, str, bool))})
        values.update(self._rejections.as_key_values())
        level, message = OK, "running"
        failures = sum(v for k, v in self._status_counts.items() if k != "solved")
        if self._q_ref is None:
            level, message = WARN, "waiting for a reference"
        elif failures:
            level, message = WARN, f"{failures} step(s) used the failure policy"
        elif self._rejections.total:
            level, message = WARN, f"{self._rejections.total} message(s) rejected"
        return level, message, values
