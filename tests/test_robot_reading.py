"""Reading robots the project has never seen: legs wherever their chains start, unique leg
names, a computed stance that is symmetric, level, inside the limits and stands, and short
errors. The robots are small hexapods written here."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from dynamics import Simulator, URDFError, load_robot
from dynamics.stance import KEEP, asymmetry, margins, mirror_pairs

ROOT = Path(__file__).resolve().parents[1]
INERTIAL = '<inertial><mass value="{m}"/><inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{i}"/></inertial>'
BOX = '<collision><geometry><box size="{} {} {}"/></geometry></collision>'
# (x, side, yaw) of each hip: front, middle and hind legs, left then right
HIPS = [(0.12, 1, math.pi / 4), (0.0, 1, math.pi / 2), (-0.12, 1, 3 * math.pi / 4),
        (0.12, -1, -math.pi / 4), (0.0, -1, -math.pi / 2), (-0.12, -1, -3 * math.pi / 4)]


def link(name, mass=None, geometry=""):
    inertial = INERTIAL.format(m=mass, i=mass * 1e-4) if mass else ""
    return f'<link name="{name}">{inertial}{geometry}</link>'


def joint(name, kind, parent, child, xyz="0 0 0", rpy="0 0 0", axis="0 1 0", limits=(-1.0, 1.0)):
    limit = (f'<axis xyz="{axis}"/><limit lower="{limits[0]}" upper="{limits[1]}" effort="2" velocity="6"/>'
             if kind != "fixed" else "")
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/>{limit}</joint>')


def hexapod(tmp_path, turned=False, femur=(-1.0, 1.0), tibia=(-1.0, 1.0), name="hexapod"):
    """Six legs, each behind a massless mount frame and a servo body on fixed joints, joints
    named servo_0 ... servo_17 (as servo-built robots name them). turned: the right legs' mounts
    are turned over (roll pi), so those feet point up at the zero pose and their knee ranges
    are shifted by pi; else the tibia lies along the femur at zero and the foot is at its end."""
    parts = [link("body", 1.0, BOX.format(0.3, 0.16, 0.04))]
    for k, (x, side, yaw) in enumerate(HIPS):
        over = turned and side < 0
        parts += [joint(f"mount_{k}", "fixed", "body", f"frame_{k}", f"{x} {side * 0.08} 0",
                        f"{math.pi if over else 0} 0 {yaw}"), link(f"frame_{k}"),
                  joint(f"servo_fix_{k}", "fixed", f"frame_{k}", f"servo_body_{k}", "0.02 0 0"),
                  link(f"servo_body_{k}", 0.05, BOX.format(0.03, 0.02, 0.02))]
        knee = (tibia[0] + math.pi, tibia[1] + math.pi) if over else tibia
        for n, (parent, child, xyz, axis, limits) in enumerate([
                (f"servo_body_{k}", f"coxa_{k}", "0.02 0 0", "0 0 1", (-0.5, 0.5)),
                (f"coxa_{k}", f"femur_{k}", "0.03 0 0", "0 1 0", femur),
                (f"femur_{k}", f"tibia_{k}", "0.08 0 0", "0 1 0", knee)]):
            parts += [joint(f"servo_{3 * k + n}", "revolute", parent, child, xyz, axis=axis, limits=limits),
                      link(child, 0.03, BOX.format(0.02, 0.02, 0.02))]
        tip = "0 0 -0.1" if turned else "0.1 0 0"
        parts += [joint(f"tip_{k}", "fixed", f"tibia_{k}", f"foot_{k}", tip),
                  link(f"foot_{k}", 0.005, '<collision><geometry><sphere radius="0.01"/></geometry></collision>')]
    path = tmp_path / f"{name}.urdf"
    path.write_text(f'<?xml version="1.0"?><robot name="{name}">{"".join(parts)}</robot>')
    return path


def held(robot, seconds=3.0):
    """(sink as a fraction of the centre of mass's height, tilt in degrees) of the base after
    holding the stance for `seconds` in the project's simulator."""
    sim = Simulator(robot, backend="native")
    q = sim.standing_configuration()
    height = pin.centerOfMass(robot.model, robot.model.createData(), q)[2]
    start = float(sim.base_pose()[0, 2])
    for _ in range(round(seconds / sim.frame)):
        sim.step(robot.stance)
    pose = sim.base_pose()[0].numpy()
    up = 1 - 2 * (pose[3] ** 2 + pose[4] ** 2)   # z of the base's z axis, from its quaternion
    return (start - pose[2]) / height, math.degrees(math.acos(min(1.0, up)))


def test_legs_behind_fixed_links_massless_frames_and_servo_bodies_are_all_found(tmp_path):
    """Half the legs are built turned over: at the zero pose their feet point up, and a search
    for the lowest feet alone found 3 legs of 6 and locked the other nine joints."""
    robot = load_robot(hexapod(tmp_path, turned=True))
    assert robot.n_legs == 6 and robot.joints_per_leg == 3 and robot.locked == ()
    assert robot.feet == tuple(f"foot_{k}" for k in range(6))
    assert robot.legs == tuple(tuple(f"servo_{3 * k + n}" for n in range(3)) for k in range(6))
    assert robot.leg_starts[0] == ("on link 'servo_body_0', behind fixed joints 'mount_0', 'servo_fix_0' "
                                   "from link 'body' (massless: frame_0)")


def test_leg_names_are_unique_and_readable(tmp_path):
    """servo_0 ... servo_17 share the prefix 'servo' (and 'servo_1' for legs 4 and 5): the legs
    are named after their feet, and each has its own contact frame."""
    robot = load_robot(hexapod(tmp_path))
    assert robot.leg_names == tuple(f"foot_{k}" for k in range(6))
    assert len(set(robot.foot_frames)) == 6
    assert "its foot link" in robot.leg_naming
    mantis = load_robot()
    assert mantis.leg_names == ("RP", "RM", "RA", "LP", "LM", "LA")


def test_computed_stance_on_an_odd_mid_range_is_symmetric_level_inside_the_limits_and_stands(tmp_path):
    """The femur's range [-1.05, 4.19] rad has its middle at 1.57 rad (the leg straight down):
    no stance. The computed one mirrors across the body, puts every foot in one plane, keeps
    each joint a tenth of its range from its limits and holds still in the simulator."""
    robot = load_robot(hexapod(tmp_path, femur=(-1.05, 4.19), tibia=(-0.3, 2.6)))
    assert robot.stance_source.startswith("computed") and "no placement" not in robot.stance_source
    assert margins(robot).min() >= KEEP - 1e-9
    assert sorted(mirror_pairs(robot)) == [(0, 3), (1, 4), (2, 5)]
    assert asymmetry(robot) < 1e-6
    data = robot.model.createData()
    q = pin.neutral(robot.model)
    q[robot.q_index] = robot.stance
    pin.framesForwardKinematics(robot.model, data, q)
    bottoms = [data.oMf[f].translation[2] - r for f, r in zip(robot.foot_frames, robot.foot_radius)]
    assert np.ptp(bottoms) < 1e-6    # a level body
    sink, tilt = held(robot)
    assert sink < 0.02 and tilt < 1.0, (sink, tilt)
    assert any("span more than half a turn" in w and "is not taken" in w for w in robot.warnings)


def test_a_joint_and_a_link_of_one_name_load(tmp_path):
    """Pinocchio's buildReducedModel looks frames up by name alone and refuses a name that a
    joint and a link share ("Several frames match the filter"); the legs lock nothing here, so
    one foot named leaves the other legs' joints to be locked."""
    path = hexapod(tmp_path)
    path.write_text(path.read_text().replace('"femur_0"', '"servo_1"'))   # the link after joint servo_1
    robot = load_robot(path, feet=["foot_0", "foot_1", "foot_2"])
    assert robot.n_legs == 3 and len(robot.locked) == 9
    assert "servo_1" in robot.joint_names and robot.model.existFrame("servo_1", pin.BODY)


def test_many_joints_without_limits_are_named_in_one_short_line(tmp_path):
    path = hexapod(tmp_path)
    text = path.read_text()
    for k in range(18):
        text = text.replace(f'<joint name="servo_{k}" type="revolute">', f'<joint name="servo_{k}" type="continuous">')
    path.write_text(text)
    with pytest.raises(URDFError) as err:
        load_robot(path)
    message = str(err.value)
    assert "18 joints" in message and "'servo_0', 'servo_1', 'servo_2' and 15 more" in message
    assert "\n" not in message and len(message) < 400 and message.count("joint_limits=R") == 1
    bad = subprocess.run([sys.executable, "-m", "dynamics.robot", str(path)], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and len(bad.stderr.splitlines()) == 1 and "Traceback" not in bad.stderr


def test_the_command_says_what_it_decided_and_why(tmp_path):
    path = hexapod(tmp_path, femur=(-1.05, 4.19), tibia=(-0.3, 2.6))
    png = tmp_path / "stance.png"
    ok = subprocess.run([sys.executable, "-m", "dynamics.robot", str(path), "--hold", "2", "--png", str(png)],
                        cwd=ROOT, capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stderr == "", ok.stderr
    out = ok.stdout
    assert "legs named after its foot link (its joints' common prefixes ['servo', 'servo_1'] are not unique)" in out
    assert "  leg foot_3: foot on link foot_3 (sphere r = 0.01 m)\n    chain starts on link 'servo_body_3', behind" in out
    assert "stance: computed: feet " in out and "nearest a limit: " in out
    margin_of = {line.split()[0]: float(line.rsplit("margin ", 1)[1].rstrip("%")) for line in out.splitlines()
                 if line.startswith("    servo_")}
    robot = load_robot(path)
    np.testing.assert_allclose([margin_of[n] for n in robot.joint_names], 100 * margins(robot), atol=0.5)
    assert "warning: 'servo_1', 'servo_4', 'servo_7' and 3 more span more than half a turn" in out
    sink = float(out.split("the base sinks ")[1].split(" mm")[0])
    assert 0 <= sink < 5   # mm, on a body 0.16 m up
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_trial_says_the_values_to_question_once_on_stderr(tmp_path):
    path = hexapod(tmp_path, femur=(-1.05, 4.19), tibia=(-0.3, 2.6))
    run = subprocess.run([sys.executable, "-m", "evolution.trial", "--robot", str(path), "--generations", "0",
                          "--population", "6", "--tournament", "3", "--out", str(tmp_path / "t")],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    lines = run.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"warning: {path}: 'servo_1', 'servo_4', 'servo_7' and 3 more "
                                                   "span more than half a turn")
