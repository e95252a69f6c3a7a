"""The rig as a URDF, and the transforms robot_state_publisher would compute from it (ROS-free).

Frames (z up, as ROS expects):

- ``base``: fixed; the hub axis passes through its origin. The plane of motion is the base's x-z
  plane for a vertical rig (``mounting`` below or above), its x-y plane for ``horizontal``
  (``flexlink_model.deflection.plane_axes``).
- ``link``: the ERLS, the rigid frame the hub turns. Its x axis runs along the undeformed link,
  y across it in the plane of motion, z is the hub axis. Joint ``hub`` (revolute about z) carries
  it; its angle is the ``joint_states`` position of joint ``hub``.
- ``gauge``: fixed on ``link`` at the strain gauge (sensor_position along x, on the surface).

A rig in a namespace prefixes its frames (link names) with it, as robot_state_publisher's
``frame_prefix`` does: ``rig1/base``, ``rig1/link``, ``rig1/gauge``
(:func:`flexlink_common.topics.frame_prefix_of`),
so two rigs share one ``/tf`` without their frames colliding. Joint names stay (``hub`` is the
``joint_states`` joint).

The link is drawn rigid here (a box along ``link``'s x); its deflection is what the visualiser's
markers add. The URDF names the mesh nothing: only boxes and a cylinder, so any viewer renders it.
"""
from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from flexlink_model.deflection import plane_axes
from flexlink_model.parameters import LinkParameters

__all__ = ["BASE_FRAME", "LINK_FRAME", "GAUGE_FRAME", "HUB_JOINT", "DescriptionSettings",
           "make_urdf", "Transform", "UrdfJoint", "urdf_joints", "MOVING_JOINTS",
           "JOINT_TYPES"]

BASE_FRAME = "base"
LINK_FRAME = "link"
GAUGE_FRAME = "gauge"
HUB_JOINT = "hub"          # the joint name of joint_states (flexlink_common.topics.JOINT_NAME)

#: The rig's range from the vertical (paper section III); the link file does not carry it.
RIG_RANGE_RAD = math.radians(25.0)


@dataclass(frozen=True)
class DescriptionSettings:
    """What the URDF needs beyond the link file.

    Attributes
    ----------
    angle_limit : float
        Hub joint range is [-angle_limit, +angle_limit] [rad], 0 < angle_limit <= pi. The link
        file has no angle range; the default is the rig's +-25 deg (paper section III).
    velocity_limit : float
        URDF requires a velocity limit on a revolute joint [rad/s], > 0. Nothing in the link file
        or the rig sets one; viewers ignore it.
    """

    angle_limit: float = RIG_RANGE_RAD
    velocity_limit: float = 10.0

    def __post_init__(self):
        if not (math.isfinite(self.angle_limit) and 0.0 < self.angle_limit <= math.pi):
            raise ValueError(f"angle_limit must be in (0, pi] rad, got {self.angle_limit}")
        if not (math.isfinite(self.velocity_limit) and self.velocity_limit > 0.0):
            raise ValueError(f"velocity_limit must be > 0 rad/s, got {self.velocity_limit}")


def _fmt(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def _joint_rpy(mounting: str) -> np.ndarray:
    # URDF rpy = fixed-axis roll, pitch, yaw (R = Rz Ry Rx): scipy's extrinsic "xyz". A vertical
    # rig has pitch +-90 deg (gimbal lock): roll and yaw are then not unique, scipy warns and
    # picks one pair, which gives the same rotation (the tests rebuild it from the rpy).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.from_matrix(plane_axes(mounting)).as_euler("xyz")


def make_urdf(params: LinkParameters, settings: DescriptionSettings | None = None,
              name: str = "flexlink", frame_prefix: str = "") -> str:
    """The URDF (XML text) of the rig described by ``params``.

    ``frame_prefix`` goes in front of every link (frame) name
    (:func:`flexlink_common.topics.frame_prefix_of`).

    Joint ``hub``: revolute about the ``link`` frame's z, limits ``lower``/``upper`` from
    ``settings.angle_limit``, ``effort`` = ``params.torque_limit`` (the link file's actuator
    limit), ``velocity`` from ``settings``. Link ``link``: a box ``length`` x ``thickness`` x
    ``width`` starting at the hub, mass ``mass_per_length * length``.
    """
    if not isinstance(params, LinkParameters):
        raise TypeError(f"params must be LinkParameters, got {type(params).__name__}")
    settings = settings if settings is not None else DescriptionSettings()
    length, a, b = params.length, params.width, params.thickness
    mass = params.mass_per_length * length
    base_frame, link_frame, gauge_frame = (frame_prefix + f for f in (BASE_FRAME, LINK_FRAME,
                                                                      GAUGE_FRAME))
    robot = ET.Element("robot", name=name)

    base = ET.SubElement(robot, "link", name=base_frame)
    visual = ET.SubElement(base, "visual")
    ET.SubElement(visual, "origin", xyz=_fmt(0, 0, 0), rpy=_fmt(*_joint_rpy(params.mounting)))
    geometry = ET.SubElement(visual, "geometry")
    # The motor: a cylinder along the hub axis, sized to the link's section so it stays in scale.
    ET.SubElement(geometry, "cylinder", radius=repr(6.0 * b), length=repr(8.0 * a))
    material = ET.SubElement(visual, "material", name="motor")
    ET.SubElement(material, "color", rgba="0.3 0.3 0.3 1")

    link = ET.SubElement(robot, "link", name=link_frame)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_fmt(length / 2, 0, 0), rpy=_fmt(0, 0, 0))
    ET.SubElement(inertial, "mass", value=repr(mass))
    # Solid box about its centre: I = m (s1^2 + s2^2) / 12 for the two other sides.
    ET.SubElement(inertial, "inertia", ixx=repr(mass * (a * a + b * b) / 12),
                  iyy=repr(mass * (length ** 2 + a * a) / 12),
                  izz=repr(mass * (length ** 2 + b * b) / 12), ixy="0", ixz="0", iyz="0")
    visual = ET.SubElement(link, "visual")
    ET.SubElement(visual, "origin", xyz=_fmt(length / 2, 0, 0), rpy=_fmt(0, 0, 0))
    geometry = ET.SubElement(visual, "geometry")
    ET.SubElement(geometry, "box", size=_fmt(length, b, a))
    material = ET.SubElement(visual, "material", name="steel")
    ET.SubElement(material, "color", rgba="0.7 0.7 0.75 0.4")

    joint = ET.SubElement(robot, "joint", name=HUB_JOINT, type="revolute")
    ET.SubElement(joint, "parent", link=base_frame)
    ET.SubElement(joint, "child", link=link_frame)
    ET.SubElement(joint, "origin", xyz=_fmt(0, 0, 0), rpy=_fmt(*_joint_rpy(params.mounting)))
    ET.SubElement(joint, "axis", xyz=_fmt(0, 0, 1))
    ET.SubElement(joint, "limit", lower=repr(-settings.angle_limit), upper=repr(settings.angle_limit),
                  effort=repr(float(params.torque_limit)), velocity=repr(settings.velocity_limit))

    ET.SubElement(robot, "link", name=gauge_frame)
    fixed = ET.SubElement(robot, "joint", name="gauge_mount", type="fixed")
    ET.SubElement(fixed, "parent", link=link_frame)
    ET.SubElement(fixed, "child", link=gauge_frame)
    ET.SubElement(fixed, "origin", xyz=_fmt(params.sensor_position, b / 2, 0), rpy=_fmt(0, 0, 0))

    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


@dataclass(frozen=True)
class Transform:
    """A rigid transform parent -> child: translation [m] (3,), quaternion (x, y, z, w) (4,)."""

    parent: str
    child: str
    translation: np.ndarray
    rotation: np.ndarray


#: Joint types whose transform this module computes; a URDF with others is refused.
MOVING_JOINTS = ("revolute", "continuous")
JOINT_TYPES = MOVING_JOINTS + ("fixed",)


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint, enough of it for robot_state_publisher's transform.

    Attributes
    ----------
    name, kind, parent, child : str
        Joint name, URDF type (one of :data:`JOINT_TYPES`), parent and child link (frame) names.
    xyz : numpy.ndarray, shape (3,)
        Origin translation in the parent frame [m].
    origin : scipy.spatial.transform.Rotation
        Origin rotation (URDF ``rpy``: fixed-axis roll, pitch, yaw, R = Rz Ry Rx).
    axis : numpy.ndarray, shape (3,)
        Unit rotation axis in the child frame (moving joints).
    """

    name: str
    kind: str
    parent: str
    child: str
    xyz: np.ndarray
    origin: Rotation
    axis: np.ndarray

    def transform(self, position: float = 0.0) -> Transform:
        """``parent`` -> ``child`` at joint ``position`` [rad]: the origin, then a turn about
        ``axis``; a fixed joint takes no position."""
        if self.kind == "fixed":
            if position != 0.0:
                raise ValueError(f"fixed joint {self.name!r} has no position, got {position}")
            rotation = self.origin
        else:
            if not math.isfinite(position):
                raise ValueError(f"joint {self.name!r} position must be finite, got {position}")
            rotation = self.origin * Rotation.from_rotvec(self.axis * float(position))
        return Transform(self.parent, self.child, self.xyz.copy(), rotation.as_quat())


def _floats(element, attribute: str, default: str) -> np.ndarray:
    text = default if element is None else element.get(attribute, default)
    values = np.array([float(v) for v in text.split()])
    if values.shape != (3,):
        raise ValueError(f"URDF {attribute}={text!r} must have 3 numbers")
    return values


def urdf_joints(urdf: str) -> dict[str, UrdfJoint]:
    """The joints of a URDF (XML text) by name, as robot_state_publisher reads them.

    Raises ValueError for a joint type other than :data:`JOINT_TYPES` or a zero axis.
    """
    joints = {}
    for joint in ET.fromstring(urdf).iter("joint"):
        name, kind = joint.get("name"), joint.get("type")
        if kind not in JOINT_TYPES:
            raise ValueError(f"joint {name!r}: type {kind!r} is not supported; allowed: "
                             f"{', '.join(JOINT_TYPES)}")
        origin = joint.find("origin")
        axis = _floats(joint.find("axis"), "xyz", "1 0 0")
        if kind in MOVING_JOINTS and not np.linalg.norm(axis) > 0.0:
            raise ValueError(f"joint {name!r}: axis {axis.tolist()} is zero")
        joints[name] = UrdfJoint(name, kind, joint.find("parent").get("link"),
                                 joint.find("child").get("link"), _floats(origin, "xyz", "0 0 0"),
                                 Rotation.from_euler("xyz", _floats(origin, "rpy", "0 0 0")),
                                 axis / np.linalg.norm(axis) if kind in MOVING_JOINTS else axis)
    return joints
