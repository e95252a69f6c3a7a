"""flexlink_sim: the simulated rig (model + sensors + actuator) as a plant driver, and offline runs
(its ROS node is ``flexlink_ros.sim_node``).

The names below are loaded on first use (PEP 562 ``__getattr__``), not when the package is
imported: a module that needs one light part of the package (a CLI's argument table, the
sensors) does not pay for the rig and its model (docs/performance.md, "Start-up").
"""
from flexlink_common.lazy_exports import lazy_exports

#: public name -> the submodule that defines it
_EXPORTS = {
    "RigConfig": "rig", "Sample": "rig", "SimulatedRig": "rig", "SimulationDiverged": "rig",
    "COUNTS_PER_REV": "sensors", "EncoderModel": "sensors", "StrainGaugeModel": "sensors",
    "StrainNoise": "sensors", "VelocityFilter": "sensors",
}

__all__ = ["RigConfig", "Sample", "SimulatedRig", "SimulationDiverged", "COUNTS_PER_REV",
           "EncoderModel", "StrainGaugeModel", "StrainNoise", "VelocityFilter"]


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
