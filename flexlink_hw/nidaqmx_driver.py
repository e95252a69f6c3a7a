"""NI-DAQmx driver: the paper's rig (NI PCI-6259 analog out/in, NI PCI-6602 counter).

- Analog output (PCI-6259, e.g. ``Dev1/ao0``): the torque reference voltage to the drive (Indramat
  DKC/MKD used as a torque generator). :class:`DriveScaling` turns N m into volts:
  ``V = offset_volts + torque / nm_per_volt``, clamped to ``+-limit_volts`` (the drive input
  range), and back.
- Analog input (PCI-6259, e.g. ``Dev1/ai0``, differential): the strain gauge amplifier output.
- Counter (PCI-6602, e.g. ``Dev2/ctr0``): the hub encoder as an angular encoder channel in x4
  decoding, read in ticks (counts); the bridge unwraps and scales the counts.

The tasks are software-timed, on demand: the bridge reads and writes once per period on the
host's steady clock (``self_paced = False``). That is what LabVIEW RT did on the original rig;
for jitter below a few hundred microseconds use a real-time kernel or the UDP microcontroller.

``nidaqmx`` is an optional extra, imported only by :meth:`NidaqmxDriver.open`; a missing package or
a missing NI-DAQmx driver raises :class:`~flexlink_plant.driver.DriverError` saying how to install it.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from flexlink_plant.driver import Driver, DriverError, RawSample

__all__ = ["DriveScaling", "NidaqmxConfig", "NidaqmxDriver", "INSTALL_HINT"]

INSTALL_HINT = (
    "install NI's Python package into the project's environment with "
    "`.venv/bin/pip install nidaqmx`, then the NI-DAQmx driver itself (Linux: NI's "
    "ni-daqmx packages from ni.com; Windows: `.venv/bin/python -m nidaqmx installdriver`), "
    "and check the boards with NI MAX or `nilsdev`. Without a rig use `--driver udp --emulate`.")


@dataclass(frozen=True)
class DriveScaling:
    """Torque reference scaling of the drive's analog input.

    Parameters
    ----------
    nm_per_volt : float
        Hub torque per volt of reference [N m/V] (drive setting times motor torque constant).
    offset_volts : float
        Reference voltage that gives zero torque [V] (the drive's input offset).
    limit_volts : float
        The output is clamped to ``[-limit_volts, limit_volts]`` (the drive's input range).
    """

    nm_per_volt: float = 1.0
    offset_volts: float = 0.0
    limit_volts: float = 10.0

    def __post_init__(self):
        if not (math.isfinite(self.nm_per_volt) and self.nm_per_volt != 0.0):
            raise ValueError(f"nm_per_volt must be finite and non-zero, got {self.nm_per_volt!r}")
        if not (math.isfinite(self.limit_volts) and self.limit_volts > 0.0):
            raise ValueError(f"limit_volts must be > 0 V, got {self.limit_volts!r}")
        if not (math.isfinite(self.offset_volts) and abs(self.offset_volts) < self.limit_volts):
            raise ValueError(f"offset_volts must be inside +-limit_volts ({self.limit_volts} V), "
                             f"got {self.offset_volts!r}")

    def volts(self, torque_nm: float) -> float:
        """Reference voltage for a torque [N m], clamped to the output range."""
        torque = float(torque_nm)
        if not math.isfinite(torque):
            raise ValueError(f"torque must be finite, got {torque!r}")
        v = self.offset_volts + torque / self.nm_per_volt
        return min(self.limit_volts, max(-self.limit_volts, v))

    def torque(self, volts: float) -> float:
        """Torque [N m] the drive produces for a reference voltage."""
        return (float(volts) - self.offset_volts) * self.nm_per_volt

    @property
    def zero_torque_volts(self) -> float:
        return self.offset_volts


@dataclass(frozen=True)
class NidaqmxConfig:
    """Channel names and scaling (all parameters of ``hw_bridge_node``, ``nidaqmx.*``)."""

    ao_channel: str = "Dev1/ao0"
    ai_channel: str = "Dev1/ai0"
    counter_channel: str = "Dev2/ctr0"
    ai_terminal: str = "differential"
    ai_range_volts: float = 10.0
    lines_per_rev: int = 4000
    decoding: int = 4
    scaling: DriveScaling = field(default_factory=DriveScaling)

    def __post_init__(self):
        if self.ai_terminal not in ("differential", "rse", "nrse"):
            raise ValueError(f"ai_terminal must be 'differential', 'rse' or 'nrse', got {self.ai_terminal!r}")
        for name in ("ao_channel", "ai_channel", "counter_channel"):
            if not getattr(self, name) or "/" not in getattr(self, name):
                raise ValueError(f"{name} must be a physical channel like 'Dev1/ao0', got {getattr(self, name)!r}")
        if self.decoding not in (1, 2, 4):
            raise ValueError(f"decoding must be 1, 2 or 4, got {self.decoding!r}")


def _import_nidaqmx():
    try:
        import nidaqmx  # noqa: F401  (optional extra)
        import nidaqmx.constants  # noqa: F401
    except ImportError as exc:
        raise DriverError(f"the NI-DAQmx driver needs the Python package 'nidaqmx', which is not "
                          f"installed ({exc}); {INSTALL_HINT}") from exc
    return nidaqmx


class NidaqmxDriver(Driver):
    """Software-timed NI-DAQmx tasks: AO torque reference, AI strain, CI encoder."""

    self_paced = False

    def __init__(self, config: NidaqmxConfig = NidaqmxConfig()):
        self.config = config
        self.name = f"nidaqmx {config.ao_channel},{config.ai_channel},{config.counter_channel}"
        self._tasks = {}
        self._stats = dict(samples=0, read_errors=0, write_errors=0)

    def open(self) -> None:
        nidaqmx = _import_nidaqmx()
        from nidaqmx.constants import AngleUnits, EncoderType, TerminalConfiguration
        cfg = self.config
        terminal = {
            "differential": getattr(TerminalConfiguration, "DIFF", None) or TerminalConfiguration.DIFFERENTIAL,
            "rse": TerminalConfiguration.RSE, "nrse": TerminalConfiguration.NRSE}[cfg.ai_terminal]
        decoding = {1: EncoderType.X_1, 2: EncoderType.X_2, 4: EncoderType.X_4}[cfg.decoding]
        try:
            ao, ai, ci = nidaqmx.Task("flexlink_torque"), nidaqmx.Task("flexlink_strain"), nidaqmx.Task("flexlink_encoder")
            self._tasks = {"ao": ao, "ai": ai, "ci": ci}
            lim = cfg.scaling.limit_volts
            ao.ao_channels.add_ao_voltage_chan(cfg.ao_channel, min_val=-lim, max_val=lim)
            ai.ai_channels.add_ai_voltage_chan(cfg.ai_channel, terminal_config=terminal,
                                               min_val=-cfg.ai_range_volts, max_val=cfg.ai_range_volts)
            ci.ci_channels.add_ci_ang_encoder_chan(cfg.counter_channel, decoding_type=decoding,
                                                   zidx_enable=False, units=AngleUnits.TICKS,
                                                   pulses_per_rev=cfg.lines_per_rev, initial_angle=0.0)
            for task in (ao, ai, ci):
                task.start()
            ao.write(cfg.scaling.zero_torque_volts)
        except Exception as exc:  # nidaqmx raises DaqNotFoundError / DaqError / OSError variants
            self.close()
            text = str(exc)
            if "NotFound" in type(exc).__name__ or "installation of NI-DAQmx" in text or isinstance(exc, OSError):
                raise DriverError(f"the NI-DAQmx driver (the system library under the Python "
                                  f"package) is missing: {text}; {INSTALL_HINT}") from exc
            raise DriverError(f"NI-DAQmx could not set up the channels {cfg.ao_channel}, "
                              f"{cfg.ai_channel}, {cfg.counter_channel}: {text}") from exc

    def read_sample(self) -> RawSample:
        if not self._tasks:
            raise DriverError("NI-DAQmx driver is not open (call open() first)")
        try:
            t = time.monotonic()
            volts = float(self._tasks["ai"].read())
            ticks = self._tasks["ci"].read()
        except Exception as exc:
            self._stats["read_errors"] += 1
            raise DriverError(f"NI-DAQmx read failed: {exc}") from exc
        self._stats["samples"] += 1
        return RawSample(time_s=t, encoder_count=int(round(ticks)), strain_volts=volts)

    def write_torque(self, torque_nm: float, enable: bool = True) -> None:
        if not self._tasks:
            raise DriverError("NI-DAQmx driver is not open (call open() first)")
        # No enable line on this rig: "disabled" is the zero-torque voltage.
        volts = self.config.scaling.volts(torque_nm if enable else 0.0)
        try:
            self._tasks["ao"].write(volts)
        except Exception as exc:
            self._stats["write_errors"] += 1
            raise DriverError(f"NI-DAQmx analog output write failed: {exc}") from exc

    def close(self) -> None:
        ao = self._tasks.get("ao")
        if ao is not None:
            try:
                ao.write(self.config.scaling.zero_torque_volts)
            except Exception:
                pass
        for task in self._tasks.values():
            try:
                task.close()
            except Exception:
                pass
        self._tasks = {}

    def statistics(self) -> dict:
        return dict(self._stats)
