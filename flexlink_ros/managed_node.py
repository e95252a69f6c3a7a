"""``ManagedNode``: the loop's nodes as ROS 2 managed (lifecycle) nodes.

The plant (``sim_node``, ``hw_bridge_node``), the estimator and the controllers are
:class:`rclpy.lifecycle.LifecycleNode` s with the standard state machine and services
(``~/change_state``, ``~/get_state``, ``~/get_available_transitions``, ... of
``lifecycle_msgs``), so any client (``ros2 lifecycle set``, nav2's lifecycle manager, a plain
rclpy client, ``flexlink-bringup``) drives them:

=============  ===============================================================================
transition     what every node does (per node: docs/ros.md, "Managed nodes")
=============  ===============================================================================
configure      build the model (and observer / controller); a plant also opens its driver
activate       do its job: the estimator estimates, a controller commands, a plant opens its
               start gate and, once a command answers a sample, enables the drive
deactivate     stop: a plant writes zero torque and disables the drive; a controller stops
               commanding (the plant's watchdog then zeroes the torque)
cleanup        release what configure built (a plant closes its driver)
shutdown       from any state: zero torque and release; the process then ends (exit code 0)
=============  ===============================================================================

``autostart`` (read-only, default true, the name nav2's lifecycle manager uses): a node started
by hand configures and activates itself at start-up, as the nodes did before they were managed,
and a failure there is the start-up error it always was (exit code 2 for a bad configuration).
``flexlink-bringup`` starts them with ``autostart:=false`` and drives the transitions itself.

A transition that fails (an exception in its step) is answered ``success: false``; the node
logs ``lifecycle <transition> failed: <reason>`` at ERROR level first (what a supervisor quotes)
and keeps :attr:`ManagedNode.transition_error`; it stays in its state (``unconfigured`` after a
failed configure). A transition that is not valid from the current state (activate while
unconfigured) is refused the same way, naming the valid ones: rclpy would raise inside the
service callback, which ends the process.

Subclasses implement the steps ``_configure``, ``_activate``, ``_deactivate``, ``_cleanup`` and
``_end`` (shutdown from any state and the process's end: zero torque, release; idempotent),
and call :meth:`ManagedNode.start_lifecycle` as the last line of ``__init__``.
"""
from __future__ import annotations

from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from flexlink_ros.params import ParameterSpec, ParameterConfigError
from flexlink_ros.readiness import announce_process

__all__ = ["ManagedNode", "AUTOSTART", "MANAGED_STATES"]

AUTOSTART = ParameterSpec(
    "autostart", True,
    "configure and activate at start-up (a node run by hand); false: wait in 'unconfigured' "
    "for a lifecycle client (flexlink-bringup) to drive the transitions", read_only=True)

#: The primary states of the standard state machine, by id (lifecycle_msgs/msg/State).
MANAGED_STATES = {1: "unconfigured", 2: "inactive", 3: "active", 4: "finalized"}


class ManagedNode(LifecycleNode):
    """A lifecycle node whose transitions call the subclass's steps (module docstring)."""

    def __init__(self, node_name: str, **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        # Which process carries this name, before any transition: a lifecycle client then
        # drives only the node it started (flexlink_bringup.lifecycle_manager).
        announce_process(self)
        # While unconfigured, say again whenever the subscribers of ~/transition_event change,
        # as this process's graph shows them: a recording bring-up configures the node only
        # once the recorder is among them (then this writer has paired with that reader, and a
        # reliable writer delivers every event from there on; the events are volatile).
        self._event_topic = self.get_fully_qualified_name().rstrip("/") + "/transition_event"
        self._event_readers = ""
        self._readers_timer = self.create_timer(0.02, self._announce_event_readers,
                                                clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.transition_error = ""
        self.finalized = False       # node_main ends the process once the node is finalized
        self._ended = False
        change_state = self._service_change_state
        accepted = change_state.callback

        def refuse_invalid(request, response):
            valid = self._state_machine.available_transitions
            asked = request.transition.label or request.transition.id
            if not any(asked in (t[0], t[1]) for t in valid):
                self.transition_error = (
                    f"transition {asked!r} is not valid in state {self.lifecycle_state}: "
                    f"valid are {sorted({t[1] for t in valid})}")
                self.get_logger().warning(f"lifecycle: refused: {self.transition_error}")
                response.success = False
                return response
            return accepted(request, response)
        change_state.callback = refuse_invalid

    def _announce_event_readers(self) -> None:
        if self._state_machine.current_state[0] != 1:         # configured (or later): done
            self._readers_timer.cancel()
            return
        readers = ",".join(sorted({
            f"{i.node_namespace.rstrip('/')}/{i.node_name}"
            for i in self.get_subscriptions_info_by_topic(self._event_topic)}))
        if readers != self._event_readers:
            self._event_readers = readers
            announce_process(self, transition_event_readers=readers)

    # ------------------------------------------------------------------ for subclasses
    @property
    def lifecycle_state(self) -> str:
        """The current state's label (``unconfigured``, ``inactive``, ``active``, ...)."""
        return self._state_machine.current_state[1]

    @property
    def is_active(self) -> bool:
        return self._state_machine.current_state[0] == 3

    def start_lifecycle(self, autostart: bool) -> None:
        """Last step of ``__init__``: with ``autostart``, configure and activate now; a failure
        is raised as it would have been from the constructor (a bad link file: exit code 2)."""
        if not autostart:
            self.get_logger().info("unconfigured (autostart false): waiting for a lifecycle "
                                   "client to configure and activate me")
            return
        for name, trigger in (("configure", self.trigger_configure),
                              ("activate", self.trigger_activate)):
            if trigger() != TransitionCallbackReturn.SUCCESS:
                cause = getattr(self, "_transition_exception", None)
                if cause is not None:
                    raise cause
                raise ParameterConfigError(self.transition_error or f"{name} failed")

    # ------------------------------------------------------------------ the transitions
    def _step(self, name: str, step) -> TransitionCallbackReturn:
        try:
            step()
        except Exception as exc:
            self._transition_exception = exc
            self.transition_error = f"{name} failed: {exc}"
            self.get_logger().error(f"lifecycle {name} failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self._transition_exception = None
        self.transition_error = ""
        self.get_logger().info(f"lifecycle: {name} done")
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state) -> TransitionCallbackReturn:
        result = self._step("configure", self._configure)
        if result == TransitionCallbackReturn.SUCCESS:
            # What configure built (model, matrices, the MPC's QP) lives as long as the node:
            # out of the collector's reach, as node_main does with what the constructor built
            # (a full collection over it is the 1 kHz loop's longest pause: flexlink_ros.gc_pauses).
            from flexlink_ros import gc_pauses
            gc_pauses.freeze_startup_objects()
        return result

    def on_activate(self, state) -> TransitionCallbackReturn:
        return self._step("activate", self._activate)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        return self._step("deactivate", self._deactivate)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        return self._step("cleanup", self._cleanup)

    def on_shutdown(self, state=None):
        """The lifecycle's shutdown (``state`` given) or node_main's end-of-process hook
        (no argument): both make the node safe (:meth:`_end`)."""
        if state is None:
            self._end_once()
            return None
        result = self._step("shutdown", self._end_once)
        self.finalized = True
        return result

    def on_error(self, state) -> TransitionCallbackReturn:
        self._end_once()
        return TransitionCallbackReturn.SUCCESS

    def _end_once(self) -> None:
        if not self._ended:
            self._ended = True
            self._end()

    def _configure(self) -> None:
        raise NotImplementedError

    def _activate(self) -> None:
        raise NotImplementedError

    def _deactivate(self) -> None:
        raise NotImplementedError

    def _cleanup(self) -> None:
        raise NotImplementedError

    def _end(self) -> None:
        raise NotImplementedError
