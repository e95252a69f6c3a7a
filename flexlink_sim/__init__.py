"""flexlink_sim: the simulated rig (model + sensors + actuator) as a plant driver, and offline runs
(its ROS node is ``flexlink_ros.sim_node``)."""
from .rig import RigConfig, Sample, SimulatedRig, SimulationDiverged
from .sensors import COUNTS_PER_REV, EncoderModel, StrainGaugeModel, StrainNoise, VelocityFilter

__all__ = ["RigConfig", "Sample", "SimulatedRig", "SimulationDiverged", "COUNTS_PER_REV",
           "EncoderModel", "StrainGaugeModel", "StrainNoise", "VelocityFilter"]
