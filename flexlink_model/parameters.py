"""Physical parameters of the flexible link and its hub.

Defaults are the paper's Table I (link data). The paper does not give the hub (rotor) inertia,
the mounting, the actuator limits or the strain amplifier gain; the defaults for those are
documented choices, explained next to each field and in ``docs/model.md``.

Parameters are validated when they are built, so an invalid set can never reach the model:
every error names the field, the value and the allowed range.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

import yaml

__all__ = [
    "LinkParameters",
    "ParameterError",
    "MOUNTINGS",
    "load_parameters",
    "link_parameters",
    "REQUIRED_IN_FILE",
    "save_parameters",
]

#: Where the link points at q = 0 relative to gravity. "below": hanging straight down (a stable
#: pendulum); "above": pointing straight up (an inverted pendulum); "horizontal": the plane of
#: motion is horizontal, gravity acts out of the plane and does no work.
MOUNTINGS = ("below", "above", "horizontal")


class ParameterError(ValueError):
    """A parameter is missing, unknown, of the wrong type or out of its allowed range."""


def _spec(default, *, unit: str, low=None, high=None, low_open=False, doc: str, choices=None):
    return field(default=default, metadata={
        "unit": unit, "low": low, "high": high, "low_open": low_open, "doc": doc,
        "choices": choices,
    })


@dataclass(frozen=True)
class LinkParameters:
    """Parameters of the single flexible link (paper Table I) and of its hub and sensors.

    All quantities are SI. Build with keyword arguments, :meth:`from_dict` or
    :func:`load_parameters`; every construction is validated.
    """

    length: float = _spec(1.5, unit="m", low=0.0, low_open=True, high=20.0,
                          doc="flexible link length l (Table I)")
    young_modulus: float = _spec(230e9, unit="Pa", low=0.0, low_open=True,
                                 doc="Young's modulus E (Table I)")
    flexural_stiffness: float = _spec(191.67, unit="N m^2", low=0.0, low_open=True,
                                      doc="flexural stiffness EJ (Table I; its unit is printed "
                                          "as N m^4 there, N m^2 is meant)")
    width: float = _spec(1e-2, unit="m", low=0.0, low_open=True, high=1.0,
                         doc="beam width a, normal to the plane of motion (Table I)")
    thickness: float = _spec(1e-2, unit="m", low=0.0, low_open=True, high=1.0,
                             doc="beam thickness b, in the plane of bending (Table I); the strain "
                                 "gauge sits on the surface, b/2 from the neutral axis")
    mass_per_length: float = _spec(0.788, unit="kg/m", low=0.0, low_open=True,
                                   doc="mass per unit length m (Table I)")
    sensor_position: float = _spec(0.75, unit="m", low=0.0,
                                   doc="strain gauge abscissa from the hub (Table I); must lie "
                                       "on the link")
    rayleigh_alpha: float = _spec(0.45, unit="1/s", low=0.0,
                                  doc="mass-proportional Rayleigh damping alpha (Table I)")
    rayleigh_beta: float = _spec(4.2e-5, unit="s", low=0.0,
                                 doc="stiffness-proportional Rayleigh damping beta (Table I; "
                                     "printed as 1/s there, s is meant)")
    n_elements: int = _spec(4, unit="-", low=1, high=64,
                            doc="number of finite elements (the paper uses 4)")
    hub_inertia: float = _spec(0.005, unit="kg m^2", low=0.0,
                               doc="rotor + clamp inertia about the motor axis; not in the paper. "
                                   "A direct-drive MKD-class rotor is ~1e-3..5e-3 kg m^2, the steel "
                                   "clamp adds ~1e-3; 0.005 is 0.56 % of the link's own "
                                   "inertia (m l^3/3 = 0.887 kg m^2)")
    gravity: float = _spec(9.81, unit="m/s^2", low=0.0, high=100.0,
                           doc="gravitational acceleration; 0 switches gravity off")
    mounting: str = _spec("below", unit="-", choices=MOUNTINGS,
                          doc="where the link points at q = 0: 'below' (hanging, stable at zero "
                              "torque, so a fault that cuts the torque lets it swing down to rest), "
                              "'above' (inverted) or 'horizontal' (gravity out of plane)")
    torque_limit: float = _spec(10.0, unit="N m", low=0.0, low_open=True,
                                doc="actuator peak torque, symmetric; not in the paper. Holding the "
                                    "link at the +-25 deg range limit takes m g l^2/2 sin 25 deg = "
                                    "3.7 N m, so 10 N m leaves margin for the transients")
    strain_gauge_gain: float = _spec(5000.0, unit="V", low=0.0, low_open=True,
                                     doc="amplifier output per unit strain (V per m/m); not in the "
                                         "paper. Quarter bridge, gauge factor 2, 5 V excitation, "
                                         "amplifier range 10 V at 1 mV/V: 2*5/4 V * 10/1e-3 / 5 = "
                                         "5000 V per strain, so the paper's +-70 mV detection band "
                                         "is +-14 microstrain")
    # -- rig effects: all zero (or 1 for the gain) by default, which is the paper's model --------
    hub_viscous_friction: float = _spec(0.0, unit="N m s/rad", low=0.0, high=100.0,
                                        doc="viscous friction at the hub (bearing, drive): torque "
                                            "-c_v q' on the hub")
    hub_coulomb_friction: float = _spec(0.0, unit="N m", low=0.0, high=100.0,
                                        doc="Coulomb (dry) friction at the hub: torque "
                                            "-F_c tanh(q' / v_s) on the hub, v_s = "
                                            "hub_coulomb_velocity; must be below torque_limit, "
                                            "or the drive could never break it loose")
    hub_coulomb_velocity: float = _spec(0.01, unit="rad/s", low=0.0, low_open=True, high=10.0,
                                        doc="smoothing velocity v_s of the Coulomb friction: the "
                                            "friction reaches 76 % of F_c at v_s (tanh 1); below "
                                            "it the hub creeps instead of sticking. A true "
                                            "discontinuity would stall the implicit integrator's "
                                            "Newton iteration")
    tip_mass: float = _spec(0.0, unit="kg", low=0.0, high=1000.0,
                            doc="payload at the free end, a point mass at the tip node (in the "
                                "FEM mass matrix, the inertia coupling and gravity)")
    tip_inertia: float = _spec(0.0, unit="kg m^2", low=0.0, high=100.0,
                               doc="payload's own moment of inertia about its centre (at the "
                                   "tip), turning with the tip's cross-section")
    torque_gain: float = _spec(1.0, unit="-", low=0.0, low_open=True, high=10.0,
                               doc="drive calibration: applied torque = torque_gain * command + "
                                   "torque_offset; 1 is a perfectly calibrated drive")
    torque_offset: float = _spec(0.0, unit="N m", low=-100.0, high=100.0,
                                 doc="drive calibration offset (see torque_gain); its magnitude "
                                     "must be below torque_limit")

    def __post_init__(self) -> None:
        for f in fields(self):
            _validate_field(f, getattr(self, f.name))
        if self.sensor_position > self.length:
            raise ParameterError(
                f"sensor_position = {self.sensor_position} m lies beyond the link: allowed "
                f"0 <= sensor_position <= length ({self.length} m)")
        if self.hub_coulomb_friction >= self.torque_limit:
            raise ParameterError(
                f"hub_coulomb_friction = {self.hub_coulomb_friction} N m is not below "
                f"torque_limit = {self.torque_limit} N m: the drive could never move the hub; "
                f"allowed 0 <= hub_coulomb_friction < torque_limit")
        if abs(self.torque_offset) >= self.torque_limit:
            raise ParameterError(
                f"torque_offset = {self.torque_offset} N m: its magnitude must be below "
                f"torque_limit = {self.torque_limit} N m (allowed -torque_limit < torque_offset "
                f"< torque_limit)")
        # EJ and E fix the second moment of area; it must match the section geometry it was
        # taken from, or the strain (which uses thickness/2) would disagree with the stiffness.
        second_moment = self.width * self.thickness ** 3 / 12.0
        implied = self.flexural_stiffness / self.young_modulus
        if not math.isclose(implied, second_moment, rel_tol=0.05):
            raise ParameterError(
                f"flexural_stiffness / young_modulus = {implied:.4g} m^4 does not match the "
                f"section width*thickness^3/12 = {second_moment:.4g} m^4 (allowed mismatch 5 %)")

    # -- derived quantities -------------------------------------------------------------------
    @property
    def axial_stiffness(self) -> float:
        """EA [N], from E and the rectangular section."""
        return self.young_modulus * self.width * self.thickness

    @property
    def element_length(self) -> float:
        return self.length / self.n_elements

    @property
    def link_inertia(self) -> float:
        """Rigid-link inertia about the hub, m l^3 / 3 [kg m^2]."""
        return self.mass_per_length * self.length ** 3 / 3.0

    @property
    def rigid_inertia(self) -> float:
        """Inertia about the motor axis of everything turning with it, link held straight:
        hub + m l^3 / 3 + tip_mass l^2 + tip_inertia [kg m^2]."""
        return (self.hub_inertia + self.link_inertia + self.tip_mass * self.length ** 2
                + self.tip_inertia)

    def applied_torque(self, command: float) -> float:
        """Torque the drive applies for ``command`` [N m]: torque_gain * command + torque_offset."""
        return self.torque_gain * command + self.torque_offset

    # -- conversions --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str = "parameters") -> "LinkParameters":
        """Build from a mapping; unknown keys are an error (a typo must not silently fall back
        to a default). Missing keys take their defaults."""
        if not isinstance(data, Mapping):
            raise ParameterError(f"{source}: expected a mapping of parameter names to values, "
                                 f"got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known, key=repr)  # YAML keys may mix types (1, 'a')
        if unknown:
            raise ParameterError(f"{source}: unknown parameter(s) {unknown}; allowed: "
                                 f"{sorted(known)}")
        return cls(**dict(data))

    def replace(self, **changes: Any) -> "LinkParameters":
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def describe(cls) -> list[dict[str, Any]]:
        """Name, default, unit, range and meaning of every field (for docs and CLIs)."""
        out = []
        for f in fields(cls):
            md = f.metadata
            out.append({"name": f.name, "default": f.default, "unit": md["unit"],
                        "range": _range_text(md), "doc": md["doc"]})
        return out


def _range_text(md: Mapping[str, Any]) -> str:
    if md["choices"] is not None:
        return "one of " + ", ".join(repr(c) for c in md["choices"])
    low, high = md["low"], md["high"]
    lo = "" if low is None else (f"{low} < " if md["low_open"] else f"{low} <= ")
    hi = "" if high is None else f" <= {high}"
    return f"{lo}value{hi}" if (lo or hi) else "any finite value"


def _finite_number(value: Any) -> bool:
    """math.isfinite that says False (instead of raising OverflowError) for an int too large
    for a float, e.g. a YAML value written with 400 digits."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _validate_field(f: dataclasses.Field, value: Any) -> None:
    md = f.metadata
    name = f.name
    if md["choices"] is not None:
        if value not in md["choices"]:
            raise ParameterError(f"{name} = {value!r} is not allowed: {_range_text(md)}")
        return
    if f.type in ("int", int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"{name} = {value!r} must be an integer ({_range_text(md)})")
    else:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{name} = {value!r} must be a number in {md['unit']} "
                                 f"({_range_text(md)})")
        if not _finite_number(value):
            raise ParameterError(f"{name} = {value!r} must be finite ({_range_text(md)})")
    low, high = md["low"], md["high"]
    too_low = low is not None and (value <= low if md["low_open"] else value < low)
    too_high = high is not None and value > high
    if too_low or too_high:
        raise ParameterError(f"{name} = {value!r} {md['unit']} is out of range: allowed "
                             f"{_range_text(md)}")


class _Yaml12FloatLoader(yaml.SafeLoader):
    """SafeLoader that also reads floats written without a dot or with an unsigned exponent
    (``1e-2``, ``2.3e11``): PyYAML follows YAML 1.1, which reads those as strings, so a value
    written the way a person writes it would be rejected as "not a number"."""


_Yaml12FloatLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


#: Fields a parameter file must give: the physical description of the link (paper Table I).
REQUIRED_IN_FILE = ("length", "young_modulus", "flexural_stiffness", "width", "thickness",
                    "mass_per_length", "sensor_position", "rayleigh_alpha", "rayleigh_beta")


def load_parameters(path: str | Path) -> LinkParameters:
    """Load link parameters from a YAML file.

    The file holds a mapping of field names to values, optionally under a top-level ``link:``
    key. The link's own description (the Table I fields, :data:`REQUIRED_IN_FILE`) is required:
    a file that forgets one must not silently describe the paper's steel rod instead. The other
    fields (mesh, hub, mounting, actuator, amplifier) take their documented defaults. Missing
    required fields, unknown fields, wrong types and out-of-range values raise
    :class:`ParameterError` naming the field and the allowed range.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc.strerror}") from exc
    try:
        data = yaml.load(text, Loader=_Yaml12FloatLoader)
    except yaml.YAMLError as exc:
        raise ParameterError(f"{path}: not valid YAML: {exc}") from exc
    if data is None:
        data = {}
    if isinstance(data, Mapping) and set(data) == {"link"}:
        data = data["link"]
    # Values first (an unknown or out-of-range field is the more specific error), then presence.
    params = LinkParameters.from_dict(data, source=str(path))
    missing = [name for name in REQUIRED_IN_FILE if name not in data]
    if missing:
        raise ParameterError(
            f"{path}: missing required parameter(s) {missing}: a link file must give the "
            f"link's Table I data ({', '.join(REQUIRED_IN_FILE)}); the others are optional")
    return params


def link_parameters(path: str | Path | None = None, n_elements: int | None = None) -> LinkParameters:
    """The link of every command and node: the YAML file ``path`` (see :func:`load_parameters`),
    or the Table I defaults when ``path`` is empty or None; ``n_elements`` overrides the mesh.

    Raises
    ------
    ParameterError
        As :func:`load_parameters`, or for an ``n_elements`` out of range.
    """
    params = load_parameters(path) if path else LinkParameters()
    return params if n_elements is None else params.replace(n_elements=n_elements)


def save_parameters(params: LinkParameters, path: str | Path) -> None:
    """Write parameters to YAML (under a ``link:`` key) so :func:`load_parameters` reads them back."""
    Path(path).write_text(yaml.safe_dump({"link": params.to_dict()}, sort_keys=False))
