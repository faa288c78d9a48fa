"""Contact primitives from URDF collision elements, against geometry worked out by hand."""
import numpy as np
import pinocchio as pin
import pytest

from dynamics import MANTIS_URDF, load_robot
from dynamics.collision import CollisionError, CollisionGeometry, read_collision

HALF_PI = "1.5707963267948966"
SHAPES = f"""<?xml version="1.0"?>
<robot name="shapes">
  <link name="a">
    <inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <collision><origin xyz="1 0 0" rpy="0 0 {HALF_PI}"/><geometry><box size="2 4 6"/></geometry></collision>
    <collision><origin xyz="0 0 1" rpy="{HALF_PI} 0 0"/><geometry><cylinder radius="0.5" length="2"/></geometry></collision>
    <collision><geometry><capsule radius="0.2" length="1"/></geometry></collision>
    <collision><origin xyz="0 2 0"/><geometry><sphere radius="0.3"/></geometry></collision>
    <collision><geometry><mesh filename="package://shapes/a.stl"/></geometry></collision>
  </link>
  <joint name="j" type="revolute">
    <parent link="a"/><child link="b"/><origin xyz="1 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <link name="b">
    <inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <collision><origin xyz="1 0 0"/><geometry><sphere radius="0.1"/></geometry></collision>
  </link>
  <joint name="fixed" type="fixed"><parent link="b"/><child link="c"/><origin xyz="0 0 -1"/></joint>
  <link name="c">
    <inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <collision><geometry><box size="0.2 0.2 0.2"/></geometry></collision>
  </link>
</robot>
"""


def as_set(points):
    return sorted(tuple(np.round(p, 9) + 0.0) for p in points)


@pytest.fixture
def shapes(tmp_path):
    path = tmp_path / "shapes.urdf"
    path.write_text(SHAPES)
    return path


def test_shapes_reduce_to_hand_computed_primitives(shapes):
    links, ignored = read_collision(shapes, rim_points=4)
    a = links["a"]
    assert a.kinds == ("box corner",) * 8 + ("cylinder rim",) * 8 + ("capsule end",) * 2 + ("sphere",)
    # Box (+-1, +-2, +-3) turned a quarter about z, (x, y) -> (-y, x), then moved 1 along x.
    assert as_set(a.centres[:8]) == as_set([(1 + x, y, z) for x in (-2, 2) for y in (-1, 1) for z in (-3, 3)])
    # Cylinder axis z turned a quarter about x, (x, y, z) -> (x, -z, y): rims at y = -+1, around (0, ., 1).
    rim = [(x, -h, 1 + y) for h in (-1, 1) for x, y in ((0.5, 0), (0, 0.5), (-0.5, 0), (0, -0.5))]
    assert as_set(a.centres[8:16]) == as_set(rim)
    assert np.allclose(a.centres[16:18], [(0, 0, -0.5), (0, 0, 0.5)]) and np.allclose(a.radii[16:18], 0.2)
    assert np.allclose(a.centres[18], (0, 2, 0)) and a.radii[18] == 0.3
    assert np.all(a.radii[:16] == 0)
    assert ignored == ("link 'a' <collision> 4: mesh 'package://shapes/a.stl' ignored",)


def test_cylinder_rim_points_lie_on_the_rims(shapes):
    a = read_collision(shapes, rim_points=12)[0]["a"]
    rim = a.centres[8:32]
    assert np.allclose(np.abs(rim[:, 1]), 1.0)
    assert np.allclose(rim[:, 0] ** 2 + (rim[:, 2] - 1) ** 2, 0.25)


def test_world_positions_through_joints_and_fixed_links(shapes):
    model = pin.buildModelFromUrdf(str(shapes), pin.JointModelFreeFlyer())
    geometry = CollisionGeometry(shapes, model, rim_points=4)
    data = model.createData()
    q = pin.neutral(model)
    q[:3] = (0, 0, 2)                 # base 2 m up, level
    q[7] = np.pi / 2                  # joint j a quarter turn about z
    pin.forwardKinematics(model, data, q)
    world = geometry.world_centres(data)
    links = np.array(geometry.link_of)
    # b's sphere: 1 m along b's x, b turned a quarter about z at (1, 0, 2) -> (1, 1, 2).
    assert np.allclose(world[links == "b"], [(1, 1, 2)])
    assert np.allclose(geometry.lowest_points(data)[links == "b"], [(1, 1, 1.9)])
    # c's box corners (+-0.1, +-0.1, -1 +- 0.1) in b's frame, turned and moved the same way.
    corners = [(1 - y, x, 1 + z) for x in (-0.1, 0.1) for y in (-0.1, 0.1) for z in (-0.1, 0.1)]
    assert as_set(world[links == "c"]) == as_set(corners)
    # a's box reaches 3 m below its centre: the lowest point of the robot, at z = 2 - 3.
    assert geometry.lowest(data) == (pytest.approx(-1.0), "a")


def test_mantis_primitives_are_its_bounding_objects():
    links, ignored = read_collision(MANTIS_URDF)
    assert ignored == ()
    assert as_set(links["base_link"].centres) == as_set(
        [(x, y, 0.065 + z) for x in (-1.2, 1.2) for y in (-0.5, 0.5) for z in (-0.125, 0.125)])
    for leg in ("RP", "RM", "RA", "LP", "LM", "LA"):
        assert as_set(links[f"{leg}_tibia"].centres) == as_set(
            [(x, y, z) for x in (0, 1.5) for y in (-0.05, 0.05) for z in (-0.075, 0.075)])
        assert links[f"{leg}_coxa"].centres.shape == links[f"{leg}_femur"].centres.shape == (8, 3)
        foot = links[f"{leg}_foot"]
        assert foot.kinds == ("sphere",) and foot.radii[0] == 0.15 and np.allclose(foot.centres, 0)


def test_mantis_world_positions_agree_with_pinocchio_frames():
    robot = load_robot()
    model, data = robot.model, robot.model.createData()
    geometry = CollisionGeometry(MANTIS_URDF, model)
    for _ in range(5):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        pin.framesForwardKinematics(model, data, q)
        world = geometry.world_centres(data)
        for name, prims in geometry.links.items():
            placement = data.oMf[model.getFrameId(name, pin.BODY)]
            expected = prims.centres @ placement.rotation.T + placement.translation
            assert np.allclose(world[np.array(geometry.link_of) == name], expected, atol=1e-12)
        feet = np.array([data.oMf[f].translation for f in robot.foot_frames])
        assert np.allclose(world[np.array(geometry.kinds) == "sphere"], feet, atol=1e-12)


@pytest.mark.parametrize("change, message", [
    ('<box size="2 4 6"/>', None),
    ('<box size="2 4"/>', "link 'a' <collision> 0 <box>: size='2 4' is not 3 finite number(s)"),
    ('<box size="2 -4 6"/>', "size='2 -4 6' must be > 0"),
    ('<cone radius="1"/>', "geometry <cone> is not a sphere, box, cylinder, capsule or mesh"),
])
def test_bad_shapes_are_refused_by_name(tmp_path, change, message):
    path = tmp_path / "bad.urdf"
    path.write_text(SHAPES.replace('<box size="2 4 6"/>', change))
    if message is None:
        read_collision(path)
        return
    with pytest.raises(CollisionError, match=message.replace("(", r"\(").replace(")", r"\)")):
        read_collision(path)


def test_entities_are_refused_not_resolved(tmp_path):
    path = tmp_path / "entity.urdf"
    path.write_text('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY e "1">]><robot name="r"/>')
    with pytest.raises(CollisionError, match="DOCTYPE"):
        read_collision(path)
    with pytest.raises(CollisionError, match="rim_points"):
        read_collision(MANTIS_URDF, rim_points=2)
