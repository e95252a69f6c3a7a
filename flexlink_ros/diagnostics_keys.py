"""The keys of every node's ``diagnostics`` status, as named constants (one class per node).

A node's ``DiagnosticStatus`` carries ``KeyValue`` pairs; tests, benches and tools read them by
key. These constants are the one definition of those strings, so a renamed key breaks at import
time in every reader instead of silently reading ``"0"``. ROS-free (plain strings).

Families of keys are built by functions:

- :func:`stat` for the summaries of :class:`flexlink_plant.loop_statistics.LoopStatistics`
  (``"answer_latency.count"``, ``"period.p99"`` ...);
- :func:`rejected` for the per-reason counters of
  :class:`flexlink_common.validation.RejectionCounter` (``"rejected.non_finite"``);
- :meth:`HwBridgeNode.safety` / :meth:`HwBridgeNode.driver` for the bridge's prefixed counters;
- :meth:`RecorderNode.count` for the recorder's per-topic message counts.

Examples
--------
>>> from flexlink_ros.diagnostics_keys import ControllerNode, stat
>>> ControllerNode.ANSWER_LATENCY_COUNT
'answer_latency.count'
>>> stat(ControllerNode.PERIOD, "overruns")
'period.overruns'
"""
from __future__ import annotations

__all__ = ["STAT_FIELDS", "REJECTION_REASONS", "stat", "rejected", "Common", "PlantSafety", "SimNode",
           "EstimatorNode", "ControllerNode", "MpcNode", "LqNode", "HwBridgeNode", "RecorderNode",
           "status_matches"]

#: The fields of ``LoopStatistics.as_key_values(prefix)``: ``"<prefix>.<field>"``.
STAT_FIELDS = ("mean", "p50", "p99", "max", "count", "overruns", "target")

#: The reasons ``flexlink_common.validation`` rejects a message for.
REJECTION_REASONS = ("non_finite", "missing_joint", "wrong_size", "out_of_order")


def stat(prefix: str, field: str) -> str:
    """The key of one field of a ``LoopStatistics`` summary published under ``prefix``.

    Raises
    ------
    ValueError
        If ``field`` is not one of :data:`STAT_FIELDS`.
    """
    if field not in STAT_FIELDS:
        raise ValueError(f"unknown statistics field {field!r}; allowed: {', '.join(STAT_FIELDS)}")
    return f"{prefix}.{field}"


def rejected(reason: str) -> str:
    """The key of the counter of messages rejected for ``reason`` (``"rejected.<reason>"``).

    Raises
    ------
    ValueError
        If ``reason`` is not one of :data:`REJECTION_REASONS`.
    """
    if reason not in REJECTION_REASONS:
        raise ValueError(f"unknown rejection reason {reason!r}; "
                         f"allowed: {', '.join(REJECTION_REASONS)}")
    return f"{Common.REJECTED}.{reason}"


def status_matches(status_name: str, node_name: str) -> bool:
    """True if a ``DiagnosticStatus.name`` (the node's fully qualified name, ``/ns/node``) is
    that of ``node_name`` (a bare name such as ``"sim_node"`` or a qualified one)."""
    name = status_name.rstrip("/")
    return name == node_name or name.endswith("/" + node_name.lstrip("/"))


class Common:
    """Keys every flexlink node publishes (real-time set-up, GC, validation)."""

    SCHED_POLICY = "sched_policy"
    SCHED_PRIORITY = "sched_priority"
    CPUS = "cpus"
    CPU_DMA_LATENCY_REQUEST_US = "cpu_dma_latency_request_us"
    GC_COLLECTIONS = "gc_collections"
    GC_PAUSE_MAX_MS = "gc_pause_max_ms"
    GC_FROZEN_OBJECTS = "gc_frozen_objects"
    #: Total of rejected messages; per reason: :func:`rejected`.
    REJECTED = "rejected"
    REJECTED_NON_FINITE = "rejected.non_finite"
    REJECTED_MISSING_JOINT = "rejected.missing_joint"
    REJECTED_WRONG_SIZE = "rejected.wrong_size"
    REJECTED_OUT_OF_ORDER = "rejected.out_of_order"
    #: Keys published only after the event they count (a rejection, a fault).
    CONDITIONAL = (REJECTED_NON_FINITE, REJECTED_MISSING_JOINT, REJECTED_WRONG_SIZE,
                   REJECTED_OUT_OF_ORDER)
    #: Prefixes of LoopStatistics summaries (every field of :data:`STAT_FIELDS` under each).
    STAT_PREFIXES: tuple = ()


class PlantSafety:
    """The safety path both plants share (``flexlink_plant.plant_safety.PlantSafety``): its
    counters under ``"safety."``, in place of the per-reason ``rejected.*`` of other nodes."""

    #: ``flexlink_plant.safety.SafetyCounters`` fields and the stale-command gate's counters.
    SAFETY_FIELDS = ("commands_accepted", "rejected_nonfinite", "rejected_out_of_range",
                     "watchdog_trips", "torque_clamped", "position_limited", "rate_limited",
                     "estop_triggers", "latches", "rejected_stale", "stalls")
    SAFETY_COMMANDS_ACCEPTED = "safety.commands_accepted"
    SAFETY_REJECTED_NONFINITE = "safety.rejected_nonfinite"
    SAFETY_REJECTED_OUT_OF_RANGE = "safety.rejected_out_of_range"
    SAFETY_WATCHDOG_TRIPS = "safety.watchdog_trips"
    SAFETY_POSITION_LIMITED = "safety.position_limited"
    #: Not published by a plant: its rejections are the safety counters.
    REJECTED = REJECTED_NON_FINITE = REJECTED_MISSING_JOINT = REJECTED_WRONG_SIZE = None
    REJECTED_OUT_OF_ORDER = None
    CONDITIONAL: tuple = ()

    @classmethod
    def safety(cls, field: str) -> str:
        """The key of a safety counter (``"safety.<field>"``)."""
        return _prefixed("safety", field, cls.SAFETY_FIELDS, "safety counter")


class SimNode(PlantSafety, Common):
    """``sim_node``."""

    NAME = "sim_node"
    MODE = "mode"
    SIM_TIME_S = "sim_time_s"
    COMMANDS = "commands"
    APPLIED_TORQUE_NM = "applied_torque_nm"
    WATCHDOG_TRIPPED = "watchdog_tripped"
    WATCHDOG_TRIPS = "watchdog_trips"
    UNANSWERED_SAMPLES = "unanswered_samples"
    #: Samples published on joint_states since the start (a recording is checked against it).
    SAMPLES_PUBLISHED = "samples_published"
    LOCKSTEP_REPUBLISHED = "lockstep_republished"
    UNEXPECTED_COMMANDS = "unexpected_commands"
    SCHEDULE_RESTARTS = "schedule_restarts"
    LOST_PERIODS = "lost_periods"
    FAULT = "fault"
    #: LoopStatistics prefixes: the loop period, and the first command's latency after a sample.
    PERIOD = "period"
    LATENCY = "latency"
    STAT_PREFIXES = (PERIOD, LATENCY)
    PERIOD_COUNT = "period.count"
    PERIOD_OVERRUNS = "period.overruns"
    #: Real time only: the deadline account (flexlink_plant.deadline_budget), one entry per
    #: nominal period, so missed <= periods.
    DEADLINE_PERIODS = "deadline.periods"
    DEADLINE_MISSED = "deadline.missed"
    DEADLINE_MISSED_PCT = "deadline.missed_pct"
    DEADLINE_LONGEST_GAP_S = "deadline.longest_gap_s"
    CONDITIONAL = (FAULT, DEADLINE_PERIODS, DEADLINE_MISSED, DEADLINE_MISSED_PCT,
                   DEADLINE_LONGEST_GAP_S)


class EstimatorNode(Common):
    """``estimator_node``."""

    NAME = "estimator_node"
    UPDATES = "updates"
    DUPLICATE_SAMPLES = "duplicate_samples"
    SKIPPED_AT_START = "skipped_at_start"
    LAST_STAMP_S = "last_stamp_s"
    PLANT_PERIOD_S = "plant_period_s"
    PLANT_PERIOD_OVERLOADED_WINDOWS = "plant_period_overloaded_windows"
    #: LoopStatistics prefixes.
    UPDATE_TIME = "update_time"
    RECEIVE_LATENCY = "receive_latency"
    PERIOD = "period"
    STAT_PREFIXES = (UPDATE_TIME, RECEIVE_LATENCY, PERIOD)
    RECEIVE_LATENCY_COUNT = "receive_latency.count"
    RECEIVE_LATENCY_MAX = "receive_latency.max"


class ControllerNode(Common):
    """``mpc_node`` and ``lq_node`` (one base class, the same keys)."""

    NAMES = ("mpc_node", "lq_node")
    STEPS = "steps"
    REFERENCE_RAD = "reference_rad"
    LAST_TORQUE_NM = "last_torque_nm"
    DUPLICATE_ESTIMATES = "duplicate_estimates"
    STALE_ESTIMATES = "stale_estimates"
    TORQUE_RESYNCS = "torque_resyncs"
    WAITING_FOR_REFERENCE = "waiting_for_reference"
    REFERENCE_CHANGES = "reference_changes"
    PLANT_PERIOD_S = "plant_period_s"
    PLANT_PERIOD_OVERLOADED_WINDOWS = "plant_period_overloaded_windows"
    #: LoopStatistics prefixes.
    SOLVE_TIME = "solve_time"
    PERIOD = "period"
    ANSWER_LATENCY = "answer_latency"
    RECEIVE_LATENCY = "receive_latency"
    STAT_PREFIXES = (SOLVE_TIME, PERIOD, ANSWER_LATENCY, RECEIVE_LATENCY)
    PERIOD_COUNT = "period.count"
    PERIOD_OVERRUNS = "period.overruns"
    ANSWER_LATENCY_COUNT = "answer_latency.count"
    ANSWER_LATENCY_MAX = "answer_latency.max"
    RECEIVE_LATENCY_COUNT = "receive_latency.count"
    RECEIVE_LATENCY_MAX = "receive_latency.max"
    #: Prefix of the per-status counts of the QP: ``"qp_status.<status>"``.
    QP_STATUS = "qp_status"
    #: Prefix of the controller's own run metrics: ``"run_metric.<name>"`` (``qp_uncertified``).
    RUN_METRIC = "run_metric"

    @staticmethod
    def qp_status(status: str) -> str:
        """The key counting the steps whose QP ended with ``status`` (e.g. ``"solved"``)."""
        return f"{ControllerNode.QP_STATUS}.{status}"


class MpcNode(ControllerNode):
    """``mpc_node``."""

    NAME = "mpc_node"


class LqNode(ControllerNode):
    """``lq_node``."""

    NAME = "lq_node"



class HwBridgeNode(PlantSafety, Common):
    """``hw_bridge_node``."""

    NAME = "hw_bridge_node"
    DRIVER_NAME = "driver"
    TORQUE_SENT = "torque_sent"
    ESTOP = "estop"
    WATCHDOG_TRIPPED = "watchdog_tripped"
    COMMAND_AGE_S = "command_age_s"
    DRIVER_OK = "driver_ok"
    DRIVER_ERROR = "driver_error"
    DRIVER_ERRORS = "driver_errors"
    DEVICE_FAULT = "device_fault"
    STRAIN_BIAS_VOLTS = "strain_bias_volts"
    CALIBRATED = "calibrated"
    SAMPLES_PUBLISHED = "samples_published"
    POSITION = "position"
    OVERRUNS = "overruns"
    #: LoopStatistics prefixes: the loop period and the compute time of one iteration.
    PERIOD = "period"
    COMPUTE = "compute"
    STAT_PREFIXES = (PERIOD, COMPUTE)
    #: Only with a host-paced driver (the UDP device paces itself).
    SCHEDULE_RESTARTS = "schedule_restarts"
    LOST_PERIODS = "lost_periods"
    CONDITIONAL = (SCHEDULE_RESTARTS, LOST_PERIODS)
    #: Driver statistics (UDP driver), under ``"driver."``.
    DRIVER_FIELDS = ("samples", "lost", "late", "duplicated", "malformed", "foreign", "timeouts")
    DRIVER_LOST = "driver.lost"
    DRIVER_LATE = "driver.late"
    DRIVER_DUPLICATED = "driver.duplicated"
    DRIVER_MALFORMED = "driver.malformed"

    @classmethod
    def driver(cls, field: str) -> str:
        """The key of a driver statistic (``"driver.<field>"``)."""
        return _prefixed("driver", field, cls.DRIVER_FIELDS, "driver statistic")


def _prefixed(prefix: str, field: str, allowed: tuple, what: str) -> str:
    if field not in allowed:
        raise ValueError(f"unknown {what} {field!r}; allowed: {', '.join(allowed)}")
    return f"{prefix}.{field}"


class RecorderNode:
    """``recorder_node``."""

    NAME = "recorder_node"
    TOTAL = "total"
    BAG = "bag"

    @staticmethod
    def count(topic: str) -> str:
        """The key of the number of messages written for ``topic`` (absolute, ``"/strain"``)."""
        if not topic.startswith("/"):
            raise ValueError(f"topic must be absolute (start with '/'), got {topic!r}")
        return f"count.{topic}"
