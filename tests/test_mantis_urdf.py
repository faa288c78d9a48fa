"""The Mantis URDF's mass properties are those Webots derives for the authors' world.

In the authors' Webots world every part has `Physics { density -1 mass M }` and no
centerOfMass or inertiaMatrix, so Webots takes both from the part's boundingObject: a solid
box (or sphere) of mass M at the bounding object's pose. The sizes and poses below are read
off that world (the DEF names are its nodes):

- body: the BODY solid (mass 200), translation 0 0 0.065 in the robot frame, Box 2.4 x 1 x 0.25.
  The coxa hinges are anchored at z = 0, so the body's centre of mass lies 0.065 m above the
  plane of the coxa axes. BODY has no joint to the robot node, so Webots merges the robot
  node's own Physics (mass 0.1, no boundingObject) into the same body; the URDF leaves those
  0.1 kg out (they move the centre of mass by 0.03 mm; the robot's total stays the 236 kg of
  the specification).
- coxa: COXA_P (mass 1), boundingObject RAC_Shape, Box 0.3 x 0.1 x 0.1 at 0.15 0 0.
- femur: FEMUR_P (mass 2), RAF_Shape, Box 1.5 x 0.25 x 0.15 at 0.75 0 0.
- tibia: TIBIA_P (mass 2), RAT_Shape, Box 1.5 x 0.15 x 0.1 at 0.75 0 0.
- foot: FOOT_P (mass 1), FOOT_C, Sphere r 0.15, a solid on the tibia about 1.6 m out (the saved
  world has 1.581 to 1.597 m: force TouchSensors hang on ODE fixed joints, which drift).

Each segment's Webots frame has x along the segment, y up at rest and z along the hinge axis
of the femur and tibia joints; the URDF frames have x along the segment, z up and the hinge
about -y. So a Webots size (x, y, z) is a URDF size (x, z, y).
"""
import re
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from dynamics import MANTIS_URDF, load_robot

LEGS = ("RP", "RM", "RA", "LP", "LM", "LA")
# (mass, Webots box size (x, y, z), centre in the URDF link frame)
WEBOTS_BOXES = {
    "coxa": (1.0, (0.3, 0.1, 0.1), (0.15, 0.0, 0.0)),
    "femur": (2.0, (1.5, 0.25, 0.15), (0.75, 0.0, 0.0)),
    "tibia": (2.0, (1.5, 0.15, 0.1), (0.75, 0.0, 0.0)),
}
BODY = (200.0, (2.4, 1.0, 0.25), (0.0, 0.0, 0.065))
FOOT_MASS, FOOT_RADIUS, FOOT_AT = 1.0, 0.15, 1.6
REL = 1e-8                      # the URDF writes 10 significant digits


def urdf_size(webots_size):
    """Webots (along, up, hinge) -> URDF (along, hinge, up)."""
    x, y, z = webots_size
    return (x, z, y)


def box_inertia(mass, size):
    """Diagonal inertia of a solid box about its centre: m (b^2 + c^2) / 12, ..."""
    a, b, c = size
    return mass / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])


def sphere_inertia(mass, radius):
    return np.full(3, 0.4 * mass * radius * radius)


@pytest.fixture(scope="module")
def links():
    raw = MANTIS_URDF.read_bytes()
    assert not re.search(rb"<!DOCTYPE|<!ENTITY", raw)   # nothing to resolve: parse as plain XML
    return {link.get("name"): link for link in ET.fromstring(raw).findall("link")}


def _floats(element, attribute):
    return np.array([float(t) for t in element.get(attribute).split()])


def _inertial(link):
    inertial = link.find("inertial")
    inertia = inertial.find("inertia")
    values = {k: float(inertia.get(k)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    matrix = np.array([[values["ixx"], values["ixy"], values["ixz"]],
                       [values["ixy"], values["iyy"], values["iyz"]],
                       [values["ixz"], values["iyz"], values["izz"]]])
    return float(inertial.find("mass").get("value")), _floats(inertial.find("origin"), "xyz"), matrix


def test_box_formula_agrees_with_pinocchio():
    mass, size, _ = WEBOTS_BOXES["femur"]
    assert np.allclose(np.diag(pin.Inertia.FromBox(mass, *size).inertia), box_inertia(mass, size), rtol=1e-12)


@pytest.mark.parametrize("part", sorted(WEBOTS_BOXES))
def test_segment_links_are_their_bounding_boxes(links, part):
    mass, size, centre = WEBOTS_BOXES[part]
    for leg in LEGS:
        m, com, inertia = _inertial(links[f"{leg}_{part}"])
        assert m == pytest.approx(mass, rel=REL)
        assert np.allclose(com, centre, atol=1e-12)
        assert np.allclose(inertia, np.diag(box_inertia(mass, urdf_size(size))), rtol=REL, atol=0)


def test_foot_link_is_its_sphere(links):
    for leg in LEGS:
        m, com, inertia = _inertial(links[f"{leg}_foot"])
        assert m == FOOT_MASS and np.allclose(com, 0)
        assert np.allclose(inertia, np.diag(sphere_inertia(FOOT_MASS, FOOT_RADIUS)), rtol=REL)


def test_body_is_its_box_above_the_coxa_axes(links):
    mass, size, centre = BODY
    m, com, inertia = _inertial(links["base_link"])
    assert m == pytest.approx(mass, rel=REL)
    assert np.allclose(com, centre, atol=1e-12)
    assert np.allclose(inertia, np.diag(box_inertia(mass, size)), rtol=REL, atol=0)


def test_collision_boxes_are_the_bounding_objects(links):
    def boxes(link):
        return [(tuple(_floats(c.find("geometry/box"), "size")), tuple(_floats(c.find("origin"), "xyz")))
                for c in link.findall("collision") if c.find("geometry/box") is not None]
    assert boxes(links["base_link"]) == [(BODY[1], BODY[2])]
    for leg in LEGS:
        for part, (_, size, centre) in WEBOTS_BOXES.items():
            assert boxes(links[f"{leg}_{part}"]) == [(urdf_size(size), centre)]


def test_hinge_axis_runs_along_the_webots_z_extent():
    # Guards the frame mapping: the box's extent along each femur/tibia joint axis is the
    # Webots z size (0.15 femur, 0.1 tibia), and the moment about the axis is the Webots Izz.
    robot = load_robot()
    model = robot.model
    for leg in LEGS:
        for part, letter in (("femur", "F"), ("tibia", "T")):
            mass, size, _ = WEBOTS_BOXES[part]
            j = model.getJointId(f"{leg}{letter}")
            axis = np.abs(_axis(model, j))
            extent = np.abs(np.array(urdf_size(size))) @ axis
            assert extent == pytest.approx(size[2])
            if part == "femur":   # the tibia's body also carries the foot
                about_axis = axis @ model.inertias[j].inertia @ axis
                assert about_axis == pytest.approx(box_inertia(mass, size)[2], rel=REL)


def _axis(model, j):
    """Unit axis of revolute joint j in its own frame (Pinocchio RX/RY/RZ or unaligned)."""
    joint = model.joints[j]
    name = joint.shortname()
    if name.startswith("JointModelR") and name[-1] in "XYZ":
        return np.eye(3)["XYZ".index(name[-1])]
    return np.asarray(joint.extract().axis, dtype=float)


def test_pinocchio_bodies_equal_the_webots_bodies():
    """The rigid bodies Pinocchio simulates (fixed links merged) against the Webots parts."""
    robot = load_robot()
    model = robot.model
    coxa_anchors = [model.jointPlacements[model.getJointId(f"{leg}C")].translation[2] for leg in LEGS]
    assert np.allclose(coxa_anchors, 0.0)   # the plane the body's centre of mass is 0.065 m above
    base = pin.Inertia.FromBox(BODY[0], *BODY[1])
    base = pin.SE3(np.eye(3), np.array(BODY[2])).act(base)
    _same(model.inertias[model.getJointId("root_joint")], base)
    for leg in LEGS:
        for part, letter in (("coxa", "C"), ("femur", "F"), ("tibia", "T")):
            mass, size, centre = WEBOTS_BOXES[part]
            expected = pin.SE3(np.eye(3), np.array(centre)).act(pin.Inertia.FromBox(mass, *urdf_size(size)))
            if part == "tibia":
                foot = pin.Inertia.FromSphere(FOOT_MASS, FOOT_RADIUS)
                expected = expected + pin.SE3(np.eye(3), np.array([FOOT_AT, 0, 0])).act(foot)
            _same(model.inertias[model.getJointId(f"{leg}{letter}")], expected)


def _same(actual, expected):
    assert actual.mass == pytest.approx(expected.mass, rel=REL)
    assert np.allclose(actual.lever, expected.lever, rtol=REL, atol=1e-10)
    assert np.allclose(actual.inertia, expected.inertia, rtol=REL, atol=1e-9)
