"""The drawn link and the URDF, without ROS: geometry against independent kinematics.

Reference values are computed here, not by the code under test:
- the tip from the ERLS kinematics alone: at the tip node the shape functions reduce to the
  nodal values, so p_tip = R(q) [L + u_axial_tip, u_transverse_tip] (no interpolation);
- points inside an element from a cubic solved here from its four end conditions (w, w' at
  both nodes), a second formulation of the Hermite interpolation;
- the first mode from the generalised eigenproblem K v = w^2 M v solved here with scipy;
- the frame conventions from physics: gravity must point down (-z) in the base frame, and the
  hanging link must sag towards it.
"""
from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from flexlink_bringup.link_display import LinkDisplay
from flexlink_bringup.robot_description import DescriptionSettings, make_urdf, urdf_joints
from support.link_states import first_mode_state
from flexlink_model import FlexibleLinkModel, LinkParameters, load_parameters
from flexlink_model.deflection import LinkShape, plane_axes, tip_position, to_base_frame
from flexlink_model.dynamics import gravity_vector
from flexlink_model.fem import displacement_field

LINK_FILE = Path(__file__).resolve().parents[2] / "config" / "link_table1.yaml"
# Positions are O(1 m) built from O(10) floating-point operations: rounding is ~1e-15 m, so
# 1e-9 m (the bound) leaves six orders of margin and still catches any wrong term
# (the smallest displacement here, the axial stretch, is ~1e-7 m).
TOL = 1e-9


def _rot(q):
    return np.array([[math.cos(q), -math.sin(q)], [math.sin(q), math.cos(q)]])


def _erls_tip(params, u, q):
    """Independent tip: nodal values at the last node, rotated by the hub angle."""
    return _rot(q) @ np.array([params.length + u[-3], u[-2]])


def _states():
    model = FlexibleLinkModel(load_parameters(LINK_FILE))
    return model, {
        "rest at 0": model.equilibrium(0.0).x,
        "rest at 15 deg": model.equilibrium(math.radians(15.0)).x,
        "first mode at -10 deg": first_mode_state(model, math.radians(-10.0), 0.05),
    }


@pytest.mark.parametrize("name", ["rest at 0", "rest at 15 deg", "first mode at -10 deg"])
def test_tip_of_the_drawn_link_is_the_erls_tip(name):
    model, states = _states()
    x = states[name]
    u, q = x[:model.n_elastic], x[model.n_elastic]
    expected = _erls_tip(model.params, u, q)
    shape = LinkShape(model.params, 8)
    assert np.max(np.abs(shape.points(u, q)[:, -1] - expected)) < TOL
    assert np.max(np.abs(tip_position(model.params, u, q) - expected)) < TOL
    # The displayed (base-frame) tip is that point mapped into the vertical x-z plane.
    display = LinkDisplay(model.params, 8)
    tip3 = display.points(x)[:, -1]
    # "below": plane x (the link at q = 0) is base -z, plane y is base +x.
    assert np.max(np.abs(tip3 - [expected[1], 0.0, -expected[0]])) < TOL


def test_points_between_nodes_are_the_model_hermite_cubic():
    model, states = _states()
    x = states["first mode at -10 deg"]
    p = model.params
    u, q = x[:model.n_elastic], x[model.n_elastic]
    shape = LinkShape(p, 7)
    local = _rot(q).T @ shape.points(u, q)          # back to the ERLS frame
    full = np.concatenate([np.zeros(3), u])
    le = p.element_length
    for i, xa in enumerate(shape.abscissae):
        e = min(int(xa / le + 1e-12), p.n_elements - 1)
        if xa > 0 and abs(xa / le - round(xa / le)) < 1e-12:
            e = int(round(xa / le)) - 1                # a node: end of the element before it
        w1, t1, w2, t2 = full[3 * e + 1], full[3 * e + 2], full[3 * e + 4], full[3 * e + 5]
        # cubic w(s) = c0 + c1 s + c2 s^2 + c3 s^3 on s in [0, le] from w, w' at both ends
        a = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [1, le, le**2, le**3], [0, 1, 2 * le, 3 * le**2]])
        c = np.linalg.solve(a, [w1, t1, w2, t2])
        s = xa - e * le
        w = c @ [1, s, s**2, s**3]
        axial = full[3 * e] + (full[3 * e + 3] - full[3 * e]) * s / le
        assert abs(local[1, i] - w) < TOL and abs(local[0, i] - (xa + axial)) < TOL
    # and the same as the model's own displacement field
    field = displacement_field(p, u, shape.abscissae)
    assert np.max(np.abs(local - np.vstack([shape.abscissae, np.zeros(shape.n_points)]) - field)) < TOL


@pytest.mark.parametrize("mounting", ["below", "above"])
def test_gravity_points_down_in_the_base_frame_and_the_link_sags_towards_it(mounting):
    p = LinkParameters(mounting=mounting)
    axes = plane_axes(mounting)
    assert np.allclose(axes.T @ axes, np.eye(3)) and np.linalg.det(axes) == pytest.approx(1.0)
    g_base = axes[:, :2] @ gravity_vector(p)
    assert np.allclose(g_base, [0.0, 0.0, -p.gravity])
    model = FlexibleLinkModel(p)
    x = model.equilibrium(math.radians(20.0)).x
    display = LinkDisplay(p, 4)
    rigid = x.copy()
    rigid[:model.n_elastic] = 0.0
    sag = display.points(x)[:, -1] - display.points(rigid)[:, -1]
    # Own-weight tip deflection of a cantilever tilted 20 deg from the vertical: the weight's
    # component across the link is m g sin(20 deg), so w L^4 / (8 EJ) with w = m g sin 20 deg.
    expected = (p.mass_per_length * p.gravity * math.sin(math.radians(20.0)) * p.length ** 4
                / (8.0 * p.flexural_stiffness))
    assert sag[2] < 0.0                               # downwards
    # Hermite beam elements with consistent loads give exact nodal displacements for a
    # uniformly loaded Euler-Bernoulli cantilever; what differs is the axial stretch under the
    # weight's other component, m g cos20 L^2 / (2 EA) = 4e-7 m, 4e-5 of the sag: 1e-3 relative.
    assert np.linalg.norm(sag) == pytest.approx(expected, rel=1e-3)


def test_magnification_scales_only_the_elastic_part():
    model, states = _states()
    x = states["first mode at -10 deg"]
    rigid = x.copy()
    rigid[:model.n_elastic] = 0.0
    one = LinkDisplay(model.params, 5, magnification=1.0)
    fifty = LinkDisplay(model.params, 5, magnification=50.0)
    d1 = one.points(x) - one.points(rigid)
    assert np.max(np.abs((fifty.points(x) - one.points(rigid)) - 50.0 * d1)) < 1e-12 * 50


def test_strain_colours_follow_the_sign_of_the_curvature():
    model, states = _states()
    x = states["first mode at -10 deg"]
    shape = LinkShape(model.params, 9)             # points at eighths of each element
    strain = shape.strain(x[:model.n_elastic])
    # Off the nodes the display's strain is the model's own strain row evaluated there: check
    # at a quarter of the first element against the model's gauge formula moved to that point.
    p = model.params.replace(sensor_position=model.params.element_length / 4)
    gauge = FlexibleLinkModel(p).strain(x)
    quarter = int(np.argmin(np.abs(shape.abscissae - p.sensor_position)))
    assert shape.abscissae[quarter] == pytest.approx(p.sensor_position)
    assert strain[quarter] == pytest.approx(gauge, rel=1e-12, abs=1e-18)
    display = LinkDisplay(model.params, 9, strain_full_scale=float(np.max(np.abs(strain))))
    rgb = display.colors(x)
    assert rgb.shape == (shape.n_points, 3)
    red = strain > 0.5 * np.max(np.abs(strain))
    blue = strain < -0.5 * np.max(np.abs(strain))
    assert np.all(rgb[red, 0] > rgb[red, 2]) and np.all(rgb[blue, 2] > rgb[blue, 0])


def test_bad_inputs_are_refused_with_what_is_allowed():
    p = LinkParameters()
    with pytest.raises(ValueError, match="points_per_element"):
        LinkShape(p, 1)
    with pytest.raises(ValueError, match=r"u must have shape \(12,\)"):
        LinkShape(p).points(np.zeros(11), 0.0)
    with pytest.raises(ValueError, match="finite"):
        LinkShape(p).points(np.zeros(12), float("nan"))
    with pytest.raises(ValueError, match="magnification"):
        LinkDisplay(p, magnification=0.0)
    with pytest.raises(ValueError, match=r"state must have shape \(26,\)"):
        LinkDisplay(p).points(np.zeros(25))
    with pytest.raises(ValueError, match="mounting"):
        plane_axes("sideways")
    with pytest.raises(ValueError, match=r"\(2, P\)"):
        to_base_frame(np.zeros((3, 4)), "below")
    with pytest.raises(ValueError, match="angle_limit"):
        DescriptionSettings(angle_limit=4.0)
    with pytest.raises(ValueError, match="velocity_limit"):
        DescriptionSettings(velocity_limit=0.0)


# ---------------------------------------------------------------- URDF
def _parse(urdf: str):
    root = ET.fromstring(urdf)
    links = {l.get("name"): l for l in root.findall("link")}
    joints = {j.get("name"): j for j in root.findall("joint")}
    return root, links, joints


@pytest.mark.parametrize("changes", [{}, {"length": 1.2, "torque_limit": 6.5, "sensor_position": 0.4}])
def test_urdf_parses_and_matches_the_link_file(changes, tmp_path):
    params = load_parameters(LINK_FILE).replace(**changes)
    settings = DescriptionSettings(angle_limit=math.radians(25.0))
    root, links, joints = _parse(make_urdf(params, settings))
    assert root.tag == "robot"
    assert set(links) == {"base", "link", "gauge"}
    hub = joints["hub"]
    assert hub.get("type") == "revolute"
    assert hub.find("parent").get("link") == "base" and hub.find("child").get("link") == "link"
    limit = hub.find("limit")
    assert float(limit.get("lower")) == pytest.approx(-math.radians(25.0), abs=1e-15)
    assert float(limit.get("upper")) == pytest.approx(math.radians(25.0), abs=1e-15)
    assert float(limit.get("effort")) == params.torque_limit
    assert float(limit.get("velocity")) == settings.velocity_limit
    assert [float(v) for v in hub.find("axis").get("xyz").split()] == [0.0, 0.0, 1.0]
    box = links["link"].find("visual/geometry/box")
    size = [float(v) for v in box.get("size").split()]
    assert size == [params.length, params.thickness, params.width]
    origin = [float(v) for v in links["link"].find("visual/origin").get("xyz").split()]
    assert origin == [params.length / 2, 0.0, 0.0]      # the box starts at the hub
    mass = float(links["link"].find("inertial/mass").get("value"))
    assert mass == pytest.approx(params.mass_per_length * params.length, rel=1e-15)
    gauge = joints["gauge_mount"]
    assert gauge.get("type") == "fixed"
    xyz = [float(v) for v in gauge.find("origin").get("xyz").split()]
    assert xyz[0] == params.sensor_position
    static = urdf_joints(make_urdf(params))["gauge_mount"].transform()
    assert (static.parent, static.child) == ("link", "gauge")
    assert np.array_equal(static.translation, xyz)
    assert np.array_equal(static.rotation, [0.0, 0.0, 0.0, 1.0])


def _quat_rotate(quat, v):
    x, y, z, w = quat
    qv = np.array([x, y, z])
    v = np.asarray(v, float)
    return v + 2.0 * np.cross(qv, np.cross(qv, v) + w * v)


def _urdf_joint_rotation(urdf: str, joint: str) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) from the URDF's rpy (the URDF convention), written here."""
    _, _, joints = _parse(urdf)
    r, p, y = (float(v) for v in joints[joint].find("origin").get("rpy").split())
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


@pytest.mark.parametrize("mounting", ["below", "above", "horizontal"])
@pytest.mark.parametrize("q", [0.0, 0.3, -1.2])
def test_hub_transform_is_the_urdf_joint_turned_by_q(mounting, q):
    params = LinkParameters(mounting=mounting)
    urdf = make_urdf(params)
    origin = _urdf_joint_rotation(urdf, "hub")
    rz = np.array([[math.cos(q), -math.sin(q), 0], [math.sin(q), math.cos(q), 0], [0, 0, 1]])
    expected = origin @ rz
    tf = urdf_joints(urdf)["hub"].transform(q)
    assert tf.parent == "base" and tf.child == "link"
    assert np.allclose(tf.translation, 0.0)
    got = np.column_stack([_quat_rotate(tf.rotation, e) for e in np.eye(3)])
    assert np.max(np.abs(got - expected)) < 1e-12
    # and the rigid link's tip along the link frame's x is where the markers put a rigid link
    x = np.zeros(26)
    x[12] = q
    tip = LinkDisplay(params, 2).points(x)[:, -1]
    assert np.max(np.abs(got @ [params.length, 0, 0] - tip)) < TOL


@pytest.mark.parametrize("joint, problem", [
    ('<joint name="slide" type="prismatic"><parent link="a"/><child link="b"/></joint>',
     "type 'prismatic' is not supported; allowed: revolute, continuous, fixed"),
    ('<joint name="hub" type="revolute"><parent link="a"/><child link="b"/>'
     '<axis xyz="0 0 0"/></joint>', "axis [0.0, 0.0, 0.0] is zero"),
])
def test_urdf_joints_refuses_what_it_cannot_turn_into_a_transform(joint, problem):
    with pytest.raises(ValueError, match=re.escape(problem)):
        urdf_joints(f'<robot name="r">{joint}</robot>')
