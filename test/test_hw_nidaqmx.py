"""What can be tested of the NI-DAQmx driver without NI hardware: scaling and the install error."""
import sys

import pytest

from flexlink_plant.driver import DriverError
from flexlink_hw.nidaqmx_driver import DriveScaling, NidaqmxConfig, NidaqmxDriver


def test_drive_scaling_offset_and_clamp():
    s = DriveScaling(nm_per_volt=2.0, offset_volts=0.1, limit_volts=10.0)
    assert s.volts(0.0) == pytest.approx(0.1)           # zero torque is the offset voltage
    assert s.volts(4.0) == pytest.approx(2.1)
    assert s.torque(s.volts(-3.0)) == pytest.approx(-3.0)
    assert s.volts(100.0) == 10.0 and s.volts(-100.0) == -10.0   # clamped to the drive's range
    with pytest.raises(ValueError, match="finite"):
        s.volts(float("nan"))
    with pytest.raises(ValueError, match="offset_volts"):
        DriveScaling(offset_volts=12.0)


def test_missing_nidaqmx_package_says_how_to_install(monkeypatch):
    # None in sys.modules makes `import nidaqmx` raise ImportError, as on a machine without it.
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    with pytest.raises(DriverError, match=r"pip install nidaqmx.*installdriver"):
        NidaqmxDriver().open()


def test_channel_names_are_checked():
    with pytest.raises(ValueError, match="ao_channel"):
        NidaqmxConfig(ao_channel="ao0")
