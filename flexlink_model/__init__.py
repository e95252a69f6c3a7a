"""flexlink_model: the physics of the flexible link (numpy/scipy only; never imports rclpy)."""
from .parameters import (LinkParameters, ParameterError, link_parameters, load_parameters,
                         save_parameters, MOUNTINGS)
from .dynamics import FlexibleLinkModel, Equilibrium
from .linearization import LinearModel, DiscreteLinearModel, linearize
from .integrator import FixedStepIntegrator
from .reference import simulate_reference

__all__ = ["LinkParameters", "ParameterError", "link_parameters", "load_parameters", "save_parameters", "MOUNTINGS",
           "FlexibleLinkModel", "Equilibrium", "LinearModel", "DiscreteLinearModel", "linearize",
           "FixedStepIntegrator", "simulate_reference"]
