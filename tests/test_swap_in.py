"""Swapping in another robot: falls are detected, logged, counted and can score
zero; a robot's file is refused only for what the physics needs (visuals and missing meshes are
notes), efforts can be given like limits, and a closed linkage is refused in one line."""
import importlib.metadata
import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch

from dynamics import URDFError, load_robot
from evolution.trial import logs
from evolution.trial.run import LoopObserver, TrialConfig, run_trials

# example-robot-data is a declared test dependency (pyproject's test extra): a missing copy
# fails at collection, as the conftest's solo12 fixture does, rather than skipping these tests.
ROBOTS = Path(importlib.metadata.distribution("example-robot-data").locate_file("")) \
    / "cmeel.prefix/share/example-robot-data/robots"
GO1 = ROBOTS / "go1_description/urdf/go1.urdf"
SOLO12 = ROBOTS / "solo_description/robots/solo12.urdf"
ROOT = Path(__file__).resolve().parents[1]


def copy_of(urdf: Path, tmp_path: Path, edit) -> Path:
    """A copy of an example-robot-data URDF changed by edit(root), inside a copy of its package
    (a robot reads meshes only under its package or its own folder) and its SRDF beside it."""
    package, description = ROBOTS.parent, urdf.parents[1]   # package://example-robot-data/robots/NAME/...
    shutil.copytree(description, tmp_path / package.name / description.relative_to(package))
    root = ET.fromstring(urdf.read_text())
    edit(root)
    path = tmp_path / package.name / urdf.relative_to(package)
    path.write_text(ET.tostring(root, encoding="unicode"))
    srdf = urdf.parent.parent / "srdf" / urdf.with_suffix(".srdf").name
    if srdf.is_file():
        path.with_suffix(".srdf").write_text(srdf.read_text())
    return path


def command(*argv):
    return subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True)


# --- the robot's file --------------------------------------------------------------------------

def test_a_bad_visual_is_a_note_and_the_rest_is_drawn(tmp_path):
    from evolution.replay.viewer import robot_parts

    def zero_sphere(root):
        visual = root.find("link[@name='FL_UPPER_LEG']/visual")
        visual.find("geometry").remove(visual.find("geometry")[0])
        ET.SubElement(visual.find("geometry"), "sphere", radius="0")

    path = copy_of(SOLO12, tmp_path, zero_sphere)
    robot = load_robot(path)
    assert robot.n_joints == 12 and len(robot.notes) == 1
    assert "link 'FL_UPPER_LEG' <visual> 0 <sphere>: radius='0' must be > 0 (left out" in robot.notes[0]
    parts = robot_parts(robot)   # the link is drawn from its collision shapes instead, as one without visuals
    assert len(parts) == len(ET.fromstring(path.read_text()).findall("link/visual"))
    assert {p.link for p in parts} == {link.get("name") for link in ET.fromstring(path.read_text()).findall("link")
                                       if link.find("visual") is not None}
    ok = command("dynamics.robot", str(path))
    assert ok.returncode == 0 and ok.stderr.count("\n") == 1 and ok.stderr.startswith("warning: ")


def test_missing_meshes_are_named_in_one_note_and_left_undrawn(tmp_path):
    from evolution.replay.viewer import robot_parts

    def lose_meshes(root):
        for link in ("base_link", "FL_LOWER_LEG"):
            for mesh in root.findall(f"link[@name='{link}']/*/geometry/mesh"):
                mesh.set("filename", f"meshes/{link}.obj")

    path = copy_of(SOLO12, tmp_path, lose_meshes)
    robot = load_robot(path)
    assert len(robot.notes) == 1
    assert robot.notes[0].startswith("2 collision mesh(es) not found, so left out of the ground contact: ")
    assert "link 'base_link' 'meshes/base_link.obj'" in robot.notes[0] and "FL_LOWER_LEG" in robot.notes[0]
    drawn = {p.link for p in robot_parts(robot)}      # before: "Mesh meshes/... could not be found"
    assert "base_link" not in drawn and "FR_LOWER_LEG" in drawn


def without_effort(root):
    for joint in root.findall("joint"):
        if joint.get("type") == "revolute":
            del joint.find("limit").attrib["effort"]


def test_leg_joints_without_effort_take_the_option(tmp_path):
    path = copy_of(SOLO12, tmp_path, without_effort)
    with pytest.raises(URDFError, match="'FL_HAA' <limit> has no effort .*effort=N .*--effort N") as err:
        load_robot(path)
    assert str(err.value).startswith(str(path))
    robot = load_robot(path, effort=2.5)
    np.testing.assert_array_equal(robot.effort, 2.5)
    assert "effort of FL_HAA given by the default effort 2.5 (the URDF has none)" in robot.summary()
    table = tmp_path / "effort.toml"
    table.write_text("default = 2.0\n[joints]\nFL_KFE = 3.0\n")
    robot = load_robot(path, effort=table)
    assert robot.effort[robot.joint_names.index("FL_KFE")] == 3.0 and robot.effort[0] == 2.0
    assert command("dynamics.robot", str(path), "--effort", "2.5").returncode == 0
    config = TrialConfig.of(robot=str(path), arm="scope-4x9", effort="2.5")
    config.validate()
    from benchmarks.harness.study import StudyError, load_study
    with pytest.raises(StudyError, match="has no effort"):
        load_study(overrides={"settings.robot": (str(path), "--robot")})
    assert load_study(overrides={"settings.robot": (str(path), "--robot"),
                                 "settings.effort": ("2.5", "--effort")}).settings["effort"] == "2.5"


def test_a_closed_linkage_is_refused_in_one_line(tmp_path):
    def close_loop(root):   # the lower leg hangs from the base too: a four-bar-like loop
        joint = ET.SubElement(root, "joint", name="FL_LOOP", type="revolute")
        ET.SubElement(joint, "parent", link="base_link")
        ET.SubElement(joint, "child", link="FL_LOWER_LEG")
        ET.SubElement(joint, "limit", lower="-1", upper="1", effort="2", velocity="10")

    path = copy_of(SOLO12, tmp_path, close_loop)
    with pytest.raises(URDFError, match="closed linkage: link 'FL_LOWER_LEG' is the child of joints 'FL_KFE' "
                                        "and 'FL_LOOP'; the project simulates kinematic trees"):
        load_robot(path)
    bad = command("dynamics.robot", str(path))
    assert bad.returncode == 2 and len(bad.stderr.splitlines()) == 1 and "Traceback" not in bad.stderr


# --- falls -------------------------------------------------------------------------------------

class Steer(LoopObserver):
    """Steps the trial's simulator its own way: turned upside down after its first frame, or
    holding the stance whatever the policy asks."""

    def __init__(self, how: str):
        self.how, self.frames = how, 0

    def timed(self, stage, fn):
        if stage != "physics":
            return fn
        sim = fn.__self__

        def step(targets, check=True):
            if self.how == "stand":
                targets = np.tile(sim.robot.stance, (sim.batch, 1))
            fn(targets, check)
            self.frames += 1
            if self.how == "flip" and self.frames == 1:
                state = sim.state_dict()
                state["q"][:, 3:7] = torch.tensor([1.0, 0.0, 0.0, 0.0])   # half a turn about x
                sim.load_state_dict(state)
        return step


def trial(tmp_path, name, how=None, **settings):
    config = TrialConfig.of(robot=str(GO1), arm="scope-4x9", population=5, generations=1, **settings)
    out = tmp_path / name
    result = run_trials([config], [out], observer=Steer(how) if how else None)[0]
    return result, logs.read_log(out / "log.csv")


def test_a_flipped_robot_falls_and_a_standing_one_does_not(tmp_path):
    result, log = trial(tmp_path, "flipped", "flip")
    assert log["Fell"][0] == 1 and result["falls"] == int(log["Fell"].sum())
    assert log["DistanceDifference"][0] > 0                    # counted as it is, by default
    result, log = trial(tmp_path, "standing", "stand")
    assert log["Fell"].tolist() == [0] * 7 and result["falls"] == 0


def test_fallen_evaluations_can_score_zero(tmp_path):
    _, raw = trial(tmp_path, "flipped", "flip")
    zero, log = trial(tmp_path, "flipped-zero", "flip", fall_scores_zero=True)
    first = slice(0, 5)    # the initial population: the same genomes in both (the GA then parts)
    assert log["Fell"][first].tolist() == raw["Fell"][first].tolist() and log["Fell"][0] == 1
    fell = log["Fell"] == 1
    assert np.all(log["DistanceDifference"][fell] == 0) and np.all(log["Fitness"][fell] == 0)
    kept = ~fell[first]
    assert log["DistanceDifference"][first][kept].tolist() == raw["DistanceDifference"][first][kept].tolist()
    assert zero["config"]["fall_scores_zero"] is True


def test_falls_option_and_log_column_leave_the_mantis_trial_as_it_was(tmp_path):
    # Fell is a column after the authors' five, which are written exactly as before; a log
    # without it reads, with falls unknown (not 0).
    out = tmp_path / "mantis"
    result = run_trials([TrialConfig.of(population=5, generations=0)], [out])[0]
    lines = (out / "log.csv").read_text().splitlines()
    assert lines[0] == ",".join(logs.COLUMNS) + ",Fell" and all(line.endswith(",0") for line in lines[1:])
    assert result["falls"] == 0
    old = tmp_path / "old.csv"
    old.write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n")
    log = logs.read_log(old)
    assert logs.falls(log) is None and logs.final_best(log) == result["final_best"]


def test_the_flag_reaches_the_trial(tmp_path):
    out = tmp_path / "t"
    done = command("evolution.trial", "--robot", str(GO1), "--population", "5", "--generations", "0",
                   "--fall-scores-zero", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "result.json").read_text())["config"]["fall_scores_zero"] is True
    study = command("benchmarks.ablate", "--fall-scores-zero", "--check", "--out", str(tmp_path / "s"))
    assert study.returncode == 0 and "fall_scores_zero = true" in study.stdout


@pytest.mark.slow
def test_a_short_study_on_a_quadruped_ends_with_a_report_that_counts_falls(tmp_path):
    out = tmp_path / "study"
    done = command("benchmarks.ablate", "--preset", "quick", "--robot", str(GO1), "--arms", "scope-4x9",
                   "--trials", "1", "--generations", "0", "--population", "5", "--workers", "1", "--out", str(out))
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr[-2000:]
    falls = logs.falls(logs.read_log(out / "trials/scope-4x9/trial-0/log.csv"))
    assert "| - | `scope-4x9` | 1 |" in (report := (out / "report.md").read_text())
    assert f"| {falls} of 5 |" in report and "fallen evaluations" in report
    assert (out / "results.csv").read_text().splitlines()[1].split(",")[16] == str(falls)
