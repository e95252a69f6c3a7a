"""``SampleStamper``: the header stamp of a plant sample, from the device's sample time.

Two clocks can time a sample:

- a device (or host) steady clock, for a plant that runs in real time: the stamp is the ROS time
  the sample was taken, the device time mapped onto the host clock. The offset host - device is
  the smallest seen (the least delayed packet), re-taken if a sample would be stamped more than
  :data:`OFFSET_RESET_S` before its arrival (device restart or drift). Stamps increase strictly:
  after the offset is re-taken, a later, less delayed packet would map before its predecessor,
  and the estimator rejects samples that go back in time;
- the simulated time, in lock-step: the stamp *is* the device time (rounded to the nanosecond,
  so stamps compare exactly with the offline run's sample times).

ROS-free: the caller passes the clocks.
"""
from __future__ import annotations

__all__ = ["SampleStamper", "OFFSET_RESET_S", "MIN_STAMP_STEP_NS"]

#: A sample stamped this much [s] before its arrival means the device clock jumped.
OFFSET_RESET_S = 0.05
#: Consecutive real-time stamps differ by at least this [ns].
MIN_STAMP_STEP_NS = 1000


class SampleStamper:
    """Turn a sample's device time into a stamp [ns] (see the module docstring).

    Parameters
    ----------
    device_time_is_ros_time : bool
        True in lock-step (the device time is the simulated ROS time).
    """

    def __init__(self, device_time_is_ros_time: bool):
        self.device_time_is_ros_time = bool(device_time_is_ros_time)
        self._offset: float | None = None   # host steady - device time, min-filtered [s]
        self.last_ns = 0

    def stamp(self, device_time_s: float, steady_now: float, ros_now_ns: int) -> int:
        """Stamp [ns] of a sample taken at ``device_time_s`` and read at steady time
        ``steady_now`` [s], when the ROS clock read ``ros_now_ns``."""
        if self.device_time_is_ros_time:
            self.last_ns = int(round(device_time_s * 1e9))
            return self.last_ns
        offset = steady_now - device_time_s
        if self._offset is None or offset < self._offset or offset - self._offset > OFFSET_RESET_S:
            self._offset = offset
        age_ns = int(max(0.0, steady_now - (device_time_s + self._offset)) * 1e9)
        self.last_ns = max(int(ros_now_ns) - age_ns, self.last_ns + MIN_STAMP_STEP_NS)
        return self.last_ns
