"""QoS profiles, one per kind of data on the rig.

Why these choices:

- Samples (``joint_states``, ``strain``) and commands (``torque_command``) are RELIABLE. In
  lock-step mode the simulator waits for the command that answers each sample: one lost sample or
  command would stall the loop, and the recorder must see every message so the bag is complete.
  The depth (1000, one second at 1 kHz) is the writer's resend buffer: a subscriber that falls
  behind for less than that (the recorder writing to disk, a loaded machine) catches up without
  loss. Fast DDS drops the oldest sample of a full KEEP_LAST history even if it is unacknowledged,
  so the depth is what bounds loss, not reliability alone. VOLATILE: a late joiner must not act
  on old samples.
- ``reference`` is subscribed RELIABLE + VOLATILE with depth 10, the ROS default, so a user's
  default-QoS publisher reaches the controllers; our own publishers offer TRANSIENT_LOCAL (a
  recorder gets the last set-point). ``reference_trajectory`` (the scenario player's schedule) is
  RELIABLE + TRANSIENT_LOCAL with depth 1, like a latched topic: a controller that starts after
  the scenario player still gets the schedule, and with it the current set-point.
- ``estimated_state`` / ``estimated_strain`` follow the samples (reliable, same depth), since the
  controller is event-driven by the estimate and lock-step depends on every one arriving.
- ``diagnostics`` is RELIABLE, depth 10, volatile: about 1 Hz, for people and the recorder.
- The plants subscribe ``torque_command`` with depth 1 (``COMMAND_LATEST``): they apply only the
  newest command, and a queue would keep feeding their watchdog after the sender has stopped.

Subscribers use these profiles; our publishers of samples, commands and estimates offer the
same profile with TRANSIENT_LOCAL durability (:func:`publisher_profile`), which matches the volatile
subscribers of the contract and also lets a TRANSIENT_LOCAL subscriber (the recorder, a test) get
what was published before its side of discovery completed. (A TRANSIENT_LOCAL subscriber does not
match a VOLATILE publisher, so subscribers that want the history must check what is offered.)
"""
import copy

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["publisher_profile", "SAMPLES", "COMMAND", "COMMAND_LATEST", "REFERENCE", "REFERENCE_TRAJECTORY", "ESTIMATE", "DIAGNOSTICS", "CLOCK", "SAMPLE_DEPTH"]

SAMPLE_DEPTH = 1000

SAMPLES = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=SAMPLE_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

COMMAND = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=SAMPLE_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# The plants' own subscription to torque_command: only the newest command matters to a plant
# (it applies the latest), and a queue would feed its watchdog with commands long after their
# sender stopped: after a 10 kHz storm into the bridge, zero torque came 0.4-2.0 s after the
# last command with a 50 ms watchdog while 1000 queued commands were drained. Lock-step has at
# most one command outstanding (the next sample is published only after it), so depth 1 loses
# nothing there. The recorder keeps COMMAND (every command in the bag).
COMMAND_LATEST = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

REFERENCE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

REFERENCE_TRAJECTORY = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

ESTIMATE = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=SAMPLE_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

DIAGNOSTICS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# /clock: reliable so lock-step subscribers see every tick (rclpy's own /clock subscription uses
# its default profile; this one is for the simulator's publisher and the recorder).
CLOCK = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=SAMPLE_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def publisher_profile(profile: QoSProfile) -> QoSProfile:
    """A copy of ``profile`` with TRANSIENT_LOCAL durability, for the publishers of our nodes.

    Why: a volatile reliable reader drops the samples that arrive before it has matched the
    writer, although the writer already counts it as matched (seen as a lock-step recording
    missing sample 0). A transient-local writer keeps its last ``profile.depth`` messages (which
    a reliable writer keeps for resending anyway) and hands them to a transient-local reader when
    it matches; it still matches the volatile subscribers of the contract, which get nothing old.

    Parameters
    ----------
    profile : rclpy.qos.QoSProfile
        One of the profiles above (``SAMPLES``, ``COMMAND``, ``ESTIMATE``).

    Returns
    -------
    rclpy.qos.QoSProfile
        A new profile; ``profile`` is not changed.
    """
    if not isinstance(profile, QoSProfile):
        raise TypeError(f"publisher_profile needs an rclpy QoSProfile, got {type(profile).__name__}")
    out = copy.copy(profile)
    out.durability = DurabilityPolicy.TRANSIENT_LOCAL
    return out

