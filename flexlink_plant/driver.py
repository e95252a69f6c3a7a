"""The device driver interface both plant loops talk to (simulated rig, UDP, NI-DAQmx).

A driver hides one kind of DAQ hardware behind four calls::

    driver.open()                      # connect / create tasks; raises DriverError
    sample = driver.read_sample()      # -> RawSample, blocks at most the driver's timeout
    driver.write_torque(torque_nm, enable=True)  # hub torque [N m]; the driver scales it
    driver.close()                     # best effort zero torque, then release the device

Every failure a caller should handle (device missing, not answering, I/O error) is raised as
:class:`DriverError` with a message that says what went wrong and what to do. Raw samples carry
the *unprocessed* sensor values (counter register, amplifier volts); the bridge turns them into
physical quantities (:mod:`flexlink_hw.encoder`, strain bias and gain), so the conversion is the
same whichever driver is used.
"""
from __future__ import annotations

import abc
from typing import NamedTuple

__all__ = ["Driver", "DriverError", "RawSample"]


class DriverError(RuntimeError):
    """A device problem: missing package or board, no answer, I/O error. The message says which."""


class RawSample(NamedTuple):
    """One sample as the device delivered it.

    Attributes
    ----------
    time_s : float
        Sample instant [s] on the device's (or the host's) steady clock.
    encoder_count : int
        Raw quadrature counter value (wraps at the counter width).
    strain_volts : float
        Strain gauge amplifier output [V].
    status : int
        Device status bits (the device protocol's ``STATUS_*`` bits; 0 when not reported).
    fault : str
        Non-empty when the device reports a fault that makes this sample or the drive unusable.
    seq : int
        Device sequence number (0 when the device has none).
    applied_torque : float or None
        The torque the device reports applying [N m]; None when it does not report one.
    silence_s : float
        How long the device was silent before this sample, on its own clock [s] (the time since
        the previous sample it delivered); 0 when the driver cannot tell.
    """

    time_s: float
    encoder_count: int
    strain_volts: float
    status: int = 0
    fault: str = ""
    seq: int = 0
    applied_torque: float | None = None
    silence_s: float = 0.0


class Driver(abc.ABC):
    """Abstract device driver (see module docstring)."""

    #: Short name for diagnostics, e.g. "udp 127.0.0.1:47000".
    name: str = "driver"
    #: True when the device's own sampling paces the loop (``read_sample`` blocks until the
    #: next sample); False: the loop sleeps to absolute deadlines on the host's steady clock.
    self_paced: bool = False
    #: True when the device's time runs whether it is read or not (real hardware); False for a
    #: simulation whose time advances only when read (it is not read before the loop starts).
    free_running: bool = True

    @abc.abstractmethod
    def open(self) -> None:
        """Connect to the device. Raises :class:`DriverError`."""

    @abc.abstractmethod
    def read_sample(self) -> RawSample:
        """Return the next sample. Raises :class:`DriverError` on timeout or I/O error."""

    @abc.abstractmethod
    def write_torque(self, torque_nm: float, enable: bool = True) -> None:
        """Send a hub torque [N m] to the drive. Raises :class:`DriverError`.

        ``enable=False`` asks for the drive to be disabled (no torque); a driver whose hardware
        has no enable line writes zero torque instead.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Write zero torque (best effort) and release the device. Never raises."""

    def statistics(self) -> dict:
        """Counters for diagnostics (packets lost, malformed, ...). Empty by default."""
        return {}

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()
        return False
