"""flexlink_sim: the simulated rig (model + sensors + actuator) as a plant driver, and offline runs
(its ROS node is ``flexlink_ros.sim_node``).

The names below are loaded on first use (PEP 562 ``__getattr__``), not when the package is
imported: a module that needs one light part of the package (a CLI's argument table, the
sensors) does not pay for the rig and its model (docs/performance.md, "Start-up").
"""
import importlib

#: public name -> the submodule that defines it
_EXPORTS = {
    "RigConfig": "rig", "Sample": "rig", "SimulatedRig": "rig", "SimulationDiverged": "rig",
    "COUNTS_PER_REV": "sensors", "EncoderModel": "sensors", "StrainGaugeModel": "sensors",
    "StrainNoise": "sensors", "VelocityFilter": "sensors",
}

__all__ = ["RigConfig", "Sample", "SimulatedRig", "SimulationDiverged", "COUNTS_PER_REV",
           "EncoderModel", "StrainGaugeModel", "StrainNoise", "VelocityFilter"]


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
