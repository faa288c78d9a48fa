"""Leg discovery and home stance on the legged robots of example-robot-data."""
import importlib.metadata
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from dynamics import Simulator, URDFError, load_robot
from scope.arms import default_arm

ROBOTS = Path(importlib.metadata.distribution("example-robot-data").locate_file("")) \
    / "cmeel.prefix/share/example-robot-data/robots"
# URDF -> (legs, joints per leg), as the robots are built.
LEGGED = {
    "a1_description/urdf/a1.urdf": (4, 3),
    "go1_description/urdf/go1.urdf": (4, 3),
    "go2_description/urdf/go2.urdf": (4, 3),
    "b1_description/urdf/b1.urdf": (4, 3),
    "laikago_description/urdf/laikago.urdf": (4, 3),
    "anymal_b_simple_description/robots/anymal.urdf": (4, 3),
    "anymal_c_simple_description/urdf/anymal.urdf": (4, 3),
    "hyq_description/robots/hyq_no_sensors.urdf": (4, 3),
    "solo_description/robots/solo12.urdf": (4, 3),
    "solo_description/robots/solo.urdf": (4, 2),
    "bolt_description/robots/bolt.urdf": (2, 3),
    "talos_data/robots/talos_reduced.urdf": (2, 6),
    "b1_description/urdf/b1-z1.urdf": (4, 3),                    # with a Z1 arm on its back
    "anymal_b_simple_description/robots/anymal-kinova.urdf": (4, 3),   # with a Kinova arm
}
# Bolt stands on two point feet: a line of support, not an area, so no stance of a robot that
# only holds its joints stands still (the real one balances actively); it is not in the standing
# test. Talos stands on its soles (whole-body contact on their collision boxes).
POINT_FOOT_BIPEDS = {"bolt_description/robots/bolt.urdf"}
ROOT = Path(__file__).resolve().parents[1]


def tree(path):
    root = ET.parse(path).getroot()
    parent = {j.find("child").get("link"): j for j in root.findall("joint")}
    return root, parent


@pytest.mark.parametrize("name", sorted(LEGGED))
def test_legs_end_on_distal_feet_and_use_each_joint_once(name):
    path = ROBOTS / name
    robot = load_robot(path)
    legs, per_leg = LEGGED[name]
    assert (robot.n_legs, robot.joints_per_leg, robot.n_joints) == (legs, per_leg, legs * per_leg)
    assert len(set(robot.joint_names)) == robot.n_joints
    root, parent = tree(path)
    moving_parents = {j.find("parent").get("link") for j in root.findall("joint") if j.get("type") != "fixed"}
    for leg, foot in zip(robot.legs, robot.feet):
        # Distal: no actuated joint below the foot link; the leg is the chain down to it.
        below = [l for l in moving_parents if foot in _ancestors(l, parent) or l == foot]
        assert below == [], f"{foot} has actuated joints below it"
        chain = [j.get("name") for j in _path(foot, parent) if j.get("type") != "fixed"]
        assert tuple(chain[-len(leg):]) == leg
    assert np.all((robot.lower <= robot.stance) & (robot.stance <= robot.upper))


def _path(link, parent):
    out = []
    while link in parent:
        out.append(parent[link])
        link = parent[link].find("parent").get("link")
    return out[::-1]


def _ancestors(link, parent):
    return [j.find("parent").get("link") for j in _path(link, parent)]


def _stand(robot, seconds=5.0):
    sim = Simulator(robot, backend="native")
    start = float(sim.base_pose()[0, 2])
    for _ in range(round(seconds / sim.frame)):
        sim.step(robot.stance)
    pose = sim.base_pose()[0].numpy()
    up = 1 - 2 * (pose[3] ** 2 + pose[4] ** 2)   # z of the base's z axis, from its quaternion
    return (start - pose[2]) / start, np.degrees(np.arccos(np.clip(up, -1, 1)))


@pytest.mark.parametrize("name", sorted(LEGGED) + ["mantis"])
def test_the_reset_pose_touches_the_ground_with_no_sphere_below_it(name):
    """talos's soles reach 0.108 m below its ankle frames, bolt's and solo12's foot meshes 2 cm
    below their foot frames: placed by the feet alone they started in the ground and popped up."""
    robot = load_robot() if name == "mantis" else load_robot(ROBOTS / name)
    sim = Simulator(robot)
    bottoms = sim.physics.point_positions(sim.state)[0, :, 2] - sim.physics.points.radius
    assert abs(bottoms.min()) < 1e-9


@pytest.mark.parametrize("name", sorted(set(LEGGED) - POINT_FOOT_BIPEDS) + ["mantis"])
def test_stands_five_seconds_from_its_stance(name):
    robot = load_robot() if name == "mantis" else load_robot(ROBOTS / name)
    drop, tilt = _stand(robot)
    assert drop < 0.10 and tilt < 5.0, (robot.stance_source, drop, tilt)


def test_stance_sources():
    assert load_robot().stance_source.startswith("mid-range")
    assert load_robot(ROBOTS / "go1_description/urdf/go1.urdf").stance_source == "SRDF go1.srdf 'standing'"
    computed = load_robot(ROBOTS / "go1_description/urdf/go1.urdf", srdf=False)   # mid-range tips over
    assert computed.stance_source.startswith("computed")
    drop, tilt = _stand(computed)
    assert drop < 0.10 and tilt < 5.0
    given = load_robot(ROBOTS / "go1_description/urdf/go1.urdf", srdf=False, stance=computed.stance)
    assert given.stance_source == "given by the user" and np.array_equal(given.stance, computed.stance)


def test_arms_and_upper_bodies_are_locked_at_the_srdf_stance():
    b1 = load_robot(ROBOTS / "b1_description/urdf/b1-z1.urdf")
    assert b1.locked == tuple(f"joint{k}" for k in range(1, 7)) + ("jointGripper",) and b1.stance_source == "SRDF b1-z1.srdf 'standing_with_arm_up'"
    talos = load_robot(ROBOTS / "talos_data/robots/talos_reduced.urdf")
    assert {"arm_left_1_joint", "torso_1_joint", "head_1_joint"} <= set(talos.locked)
    assert talos.stance_source == "SRDF talos.srdf 'half_sitting'"


def test_named_feet_and_the_candidates_in_the_error():
    go1 = ROBOTS / "go1_description/urdf/go1.urdf"
    robot = load_robot(go1, feet=["FL_foot", "FR_foot"])
    assert robot.feet == ("FL_foot", "FR_foot") and robot.n_joints == 6 and len(robot.locked) == 6
    with pytest.raises(URDFError, match="candidates: .*FR_foot") as err:
        load_robot(go1, feet=["FL_paw"])
    assert str(go1) in str(err.value)


def continuous_solo(tmp_path):
    text = (ROBOTS / "solo_description/robots/solo12.urdf").read_text()
    root = ET.fromstring(text)
    for j in root.findall("joint"):
        if j.get("name").endswith("KFE"):
            j.set("type", "continuous")
            del j.find("limit").attrib["lower"], j.find("limit").attrib["upper"]
    path = tmp_path / "solo12_continuous.urdf"
    path.write_text(ET.tostring(root, encoding="unicode"))
    return path


def test_continuous_joints_need_the_option_and_then_run(tmp_path):
    path = continuous_solo(tmp_path)
    with pytest.raises(URDFError, match="4 joints have no position limits \\('FL_KFE'.*joint_limits=R") as err:
        load_robot(path)
    assert str(path) in str(err.value)
    robot = load_robot(path, joint_limits=3.0)
    i = robot.joint_names.index("FL_KFE")
    assert (robot.lower[i], robot.upper[i]) == (-3.0, 3.0)
    assert [j for j, _ in robot.given_limits] == ["FL_KFE", "FR_KFE", "HL_KFE", "HR_KFE"]
    assert "limits of FL_KFE given by" in robot.summary()
    limits = tmp_path / "limits.toml"
    # symmetric, so the computed stance keeps four feet down (with FL_KFE in [-1.5, 0.5] the FL
    # foot is lifted and solo, on a diagonal pair, tips over once the contact is scaled to its mass)
    limits.write_text('default = [-2.0, 2.0]\n[joints]\nFL_KFE = [-1.5, 1.5]\n')
    robot = load_robot(path, srdf=False, joint_limits=limits)
    assert (robot.lower[i], robot.upper[i]) == (-1.5, 1.5)
    drop, tilt = _stand(robot, seconds=1.0)
    assert drop < 0.10 and tilt < 5.0


def test_summary_command(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "dynamics.robot", str(ROBOTS / "go1_description/urdf/go1.urdf")],
                        cwd=ROOT, capture_output=True, text=True)
    assert ok.returncode == 0 and "stance: SRDF go1.srdf 'standing'" in ok.stdout and ok.stderr == ""
    assert "leg FR: foot on link FR_foot" in ok.stdout and "mass 13.1" in ok.stdout
    for argv in ([str(continuous_solo(tmp_path))], [str(tmp_path / "none.urdf")],
                 [str(ROBOTS / "go1_description/urdf/go1.urdf"), "--feet", "nope"]):
        bad = subprocess.run([sys.executable, "-m", "dynamics.robot", *argv], cwd=ROOT, capture_output=True, text=True)
        assert bad.returncode != 0 and len(bad.stderr.splitlines()) == 1 and "Traceback" not in bad.stderr


GO1 = ROBOTS / "go1_description/urdf/go1.urdf"


def test_preset_arms_adapt_to_the_robot():
    from benchmarks.harness.study import load_study
    study = load_study(overrides={"settings.robot": (str(GO1), "--robot")})
    assert study.arms == ("scope-4x9", "scope-4x9-p50", "scope-2x18", "scope-2x18-p50", "first54", "sum", "current")
    assert load_study().arms[:4] == ("scope-6x9", "scope-6x9-p50", "scope-3x18", "scope-3x18-p50")


def test_default_arm_follows_the_robot(capsys, tmp_path):
    from evolution.trial.run import main
    assert main(["--robot", str(GO1), "--out", str(tmp_path / "t"), "--check"]) == 0
    assert capsys.readouterr().out.startswith("ok: scope-4x9 trial 0")


# The contact and servo parameters are tuned for the 236 kg Mantis: on go1 (13 kg, legs of a
# few hundred grams) a trial's gaits make the state diverge within seconds, at 16 ms and even
# The contact and servo defaults scaled to the robot (ContactParams.for_robot,
# ServoParams.for_robot); with the Mantis's values unscaled this diverged within 1.1 s at 16 ms.
def test_short_trial_with_the_default_arm_on_a_quadruped(tmp_path):
    from evolution.trial.run import TrialConfig, run_trial
    config = TrialConfig.of(robot=str(GO1), arm=default_arm(4, 3), population=6, generations=2, checkpoint_every=1)
    result = run_trial(config, tmp_path)
    assert result["evaluations"] == 6 + 2 * 2 and json.loads((tmp_path / "manifest.json").read_text())["genome_size"] == 2 * 4 * 9   # as scope-6x9's 108
    distances = [float(r.split(",")[2]) for r in (tmp_path / "log.csv").read_text().splitlines()[1:]]
    assert all(0 <= d < 5 for d in distances)   # a 0.4 m robot covers well under 5 m in 15 s


def test_contact_and_servo_defaults_scale_with_the_robot():
    from dynamics import ContactParams, ServoParams
    mantis, go1 = load_robot(), load_robot(GO1)
    assert ContactParams.for_robot(mantis) == ContactParams() and ServoParams.for_robot(mantis) == ServoParams()
    contact, servo = ContactParams.for_robot(go1, friction=1.0), ServoParams.for_robot(go1)
    assert contact.stiffness == pytest.approx(2e5 * go1.mass / 236) and contact.friction == 1.0
    assert contact.damping / contact.stiffness == pytest.approx(ContactParams().damping / ContactParams().stiffness)
    assert servo.velocity_gain == pytest.approx(1e4 * go1.effort.max() / 3750)
    assert Simulator(go1).contact == ContactParams.for_robot(go1)          # any robot but the Mantis
    assert (Simulator(mantis).contact, Simulator(mantis).servo) == (ContactParams.webots(), ServoParams.webots())


def test_unequal_legs_are_refused_clearly():
    from benchmarks.harness.study import StudyError, load_study
    robot = load_robot(GO1, feet=["FL_foot", "FR_thigh_rotor"])   # a 3-joint and a 1-joint "leg"
    with pytest.raises(ValueError, match=r"different joint counts \(FL 3, FR_hip_joint 1\).*--feet"):
        robot.joints_per_leg
    with pytest.raises(StudyError, match="different joint counts"):
        load_study(overrides={"settings.robot": (str(GO1), "--robot"), "settings.feet": ("FL_foot,FR_thigh_rotor", "--feet")})
