"""flexlink_model: the physics of the flexible link (numpy/scipy only; never imports rclpy).

The names below are loaded on first use (PEP 562 ``__getattr__``), not when the package is
imported: a process that needs only ``parameters`` (a node reading a preset) would otherwise
import the integrator's numba kernels and scipy.linalg (docs/performance.md, "Start-up").
"""
from flexlink_common.lazy_exports import lazy_exports

#: public name -> the submodule that defines it
_EXPORTS = {
    "LinkParameters": "parameters", "ParameterError": "parameters", "link_parameters": "parameters",
    "load_parameters": "parameters", "save_parameters": "parameters", "MOUNTINGS": "parameters",
    "FlexibleLinkModel": "dynamics", "Equilibrium": "dynamics", "LinearModel": "linearization",
    "DiscreteLinearModel": "linearization", "linearize": "linearization",
    "FixedStepIntegrator": "integrator", "simulate_reference": "reference",
}

__all__ = ["LinkParameters", "ParameterError", "link_parameters", "load_parameters", "save_parameters", "MOUNTINGS",
           "FlexibleLinkModel", "Equilibrium", "LinearModel", "DiscreteLinearModel", "linearize",
           "FixedStepIntegrator", "simulate_reference"]


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
