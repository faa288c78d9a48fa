"""A robot named package://NAME/PATH (dynamics.urdf.robot_file): found under ROS_PACKAGE_PATH,
then in the installed cmeel packages (example-robot-data), read as its file is, kept as a name
where a study names it, and refused in one line where it names nothing."""
import importlib.metadata
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dynamics import MANTIS_URDF, load_robot
from dynamics.urdf import robot_file
from evolution.trial.config import robot_hash
from scope.arms import build_policy

ROOT = Path(__file__).resolve().parents[1]
SOLO12 = "package://example-robot-data/robots/solo_description/robots/solo12.urdf"
INSTALLED = Path(importlib.metadata.distribution("example-robot-data").locate_file("")) \
    / "cmeel.prefix/share/example-robot-data/robots/solo_description/robots/solo12.urdf"


def test_an_installed_package_robot_is_the_file_it_names():
    assert robot_file(SOLO12).samefile(INSTALLED)
    by_name, by_path = load_robot(SOLO12), load_robot(INSTALLED)
    assert Path(by_name.path).samefile(INSTALLED)
    assert by_name.joint_names == by_path.joint_names and by_name.leg_names == by_path.leg_names
    assert np.array_equal(by_name.stance, by_path.stance) and by_name.mass == by_path.mass
    assert robot_hash(SOLO12) == robot_hash(str(INSTALLED))


def test_ros_package_path_is_looked_in_first(tmp_path, monkeypatch):
    mine = tmp_path / "packages" / "example-robot-data" / "robots" / "solo_description" / "robots"
    mine.mkdir(parents=True)
    shutil.copy(MANTIS_URDF, mine / "solo12.urdf")   # a package of the same name, earlier on the path
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "elsewhere") + ":" + str(tmp_path / "packages"))
    assert robot_file(SOLO12) == mine / "solo12.urdf"
    assert load_robot(SOLO12).n_legs == 6


@pytest.mark.parametrize("name, says", [
    ("package://no-such-package/robot.urdf", "no package 'no-such-package' with robot.urdf in"),
    ("package://example-robot-data/robots/none.urdf", "no package 'example-robot-data' with robots/none.urdf"),
    ("package://../etc/robot.urdf", "PATH inside the package"),
    ("package://example-robot-data/../../robot.urdf", "PATH inside the package"),
    ("package://example-robot-data", "PATH inside the package"),
])
def test_a_package_name_that_names_no_file_is_refused_saying_so(name, says):
    with pytest.raises(FileNotFoundError, match="URDF not found: ") as error:
        robot_file(name)
    assert says in str(error.value) and "\n" not in str(error.value)
    run = subprocess.run([sys.executable, "-m", "evolution.trial", "--robot", name, "--generations", "1",
                          "--out", "unused"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert run.stderr.count("\n") == 1 and name in run.stderr and says in run.stderr


def test_a_study_keeps_a_package_name_and_adapts_the_arm_scope_to_each_robot(tmp_path):
    from benchmarks.harness.study import load_study

    study_file = tmp_path / "study.toml"
    study_file.write_text(f'arms = ["scope", "current"]\ntrials = 1\n[settings]\ngenerations = 0\npopulation = 6\n'
                          f'robot = ["{MANTIS_URDF}", "{SOLO12}"]\n')
    study = load_study(config=study_file)
    assert study.settings["robot"] == (str(MANTIS_URDF), SOLO12)
    tasks = study.tasks(tmp_path / "run")
    assert sorted({t.setting for t in tasks}) == ["robot=mantis", "robot=solo12"]
    genes = {}
    for t in tasks:
        t.config.validate()   # the robot loads and the arm fits it
        robot = t.config.load_robot()
        genes[t.setting, t.config.arm] = build_policy(t.config.arm, robot.n_legs, robot.joints_per_leg).genome_size
    assert genes["robot=mantis", "scope"] == 108 and genes["robot=solo12", "scope"] == 72   # 6x9 and 4x9 keeps
