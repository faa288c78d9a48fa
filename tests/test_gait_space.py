"""Gait spaces, the fall policy and distances across bodies: the stance space keeps every
offset and swing inside the joint limits of a non-Mantis robot, the Mantis keeps the authors'
raw mapping, a righted robot stands in its stance where it fell, resets are counted and resume
exactly after a kill, and a study whose robots mostly fell says so in its report."""
import dataclasses
import importlib.metadata
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dynamics import MANTIS_URDF, Simulator, load_robot
from dynamics.body import body_length, leg_length
from dynamics.gait_space import OFFSET_FRACTION, ROOM, SWING, SWING_SHARE, GaitSpace, mantis_leg_length
from evolution.trial import logs
from evolution.trial.config import TrialConfig
from evolution.trial.run import run_trials
from test_trial_parts import Kill

ROBOTS = Path(importlib.metadata.distribution("example-robot-data").locate_file("")) \
    / "cmeel.prefix/share/example-robot-data/robots"
A1 = ROBOTS / "a1_description/urdf/a1.urdf"
SOLO12 = ROBOTS / "solo_description/robots/solo12.urdf"


@pytest.mark.parametrize("path, near_limit", [(A1, False), (SOLO12, False), (A1, True)],
                         ids=["a1", "solo12", "a1-stance-near-its-limits"])
def test_stance_space_keeps_random_gaits_inside_the_limits(path, near_limit):
    robot = load_robot(path)
    if near_limit:   # a stance 2 % of the range from a limit: the swing must be cut to fit
        shift = np.where(np.arange(robot.n_joints) % 2, 0.02, 0.98)
        robot = dataclasses.replace(robot, stance=robot.lower + shift * (robot.upper - robot.lower))
    space = GaitSpace(robot, "stance")
    raw = torch.as_tensor(np.random.default_rng(0).normal(0.0, 3.0, (2000, robot.n_joints, 3)))
    phase, amplitude, offset = space.map(raw).unbind(-1)
    lower, upper = torch.as_tensor(robot.lower), torch.as_tensor(robot.upper)
    assert torch.equal(phase, raw[..., 0])
    assert bool((offset - amplitude.abs() >= lower - 1e-12).all() and (offset + amplitude.abs() <= upper + 1e-12).all())
    stance = torch.as_tensor(robot.stance)
    # a zero output is the stance, still; the offsets reach at most OFFSET_FRACTION of the room
    assert torch.allclose(space.map(torch.zeros(1, robot.n_joints, 3, dtype=torch.float64))[0, :, 2], stance)
    room = torch.minimum(torch.maximum(upper - stance, stance - lower), torch.tensor(ROOM))
    assert bool(((offset - stance).abs() <= OFFSET_FRACTION * room + 1e-12).all())
    swing = torch.minimum(SWING_SHARE * 0.5 * (upper - lower), torch.tensor(SWING))
    assert bool((amplitude.abs() <= swing + 1e-12).all())
    if not near_limit:   # and the amplitudes span their range where the stance leaves the room
        assert bool((amplitude.abs().amax(0) > 0.9 * torch.minimum(swing, torch.minimum(
            offset - lower, upper - offset).amax(0))).all())
    # and the mapping spans its range: the largest offsets come close to it
    assert bool(((offset - stance).abs().amax(0) > 0.9 * OFFSET_FRACTION * torch.minimum(
        torch.minimum(upper - stance, stance - lower), torch.tensor(ROOM))).all())


def test_the_mantis_keeps_the_raw_mapping_and_its_frequency():
    mantis = TrialConfig()
    # raw, and stored as before gait spaces existed (the key is left out at its stored default)
    assert mantis.gait.space == "raw" and "gait_space" not in mantis.to_dict()
    assert TrialConfig.from_dict(mantis.to_dict()) == mantis
    space = mantis.gait_space()
    gait = torch.randn(3, 18, 3, dtype=torch.float64)
    assert space.map(gait) is gait and space.frequency(0.5) == 0.5 and space.frequency(1.0) == 1.0
    # a stored configuration written before gait spaces ran the raw mapping, on any robot
    assert TrialConfig.from_dict({"robot": str(A1)}).gait.space == "raw"
    assert TrialConfig.of(robot=str(A1)).gait.space == "stance"
    assert TrialConfig().replace(robot=str(A1)).gait.space == "stance"


def test_stance_frequency_follows_leg_length_at_the_mantis_froude_number():
    a1 = load_robot(A1)
    f = GaitSpace(a1, "stance").frequency(0.5)
    # the same Froude number f^2 L / g as the Mantis at 0.5 Hz
    assert f ** 2 * leg_length(a1) == pytest.approx(0.5 ** 2 * mantis_leg_length(), rel=1e-12)
    assert GaitSpace(load_robot(MANTIS_URDF), "stance").frequency(0.5) == pytest.approx(0.5, rel=1e-12)
    assert GaitSpace(a1, "stance", frequency=1.25).frequency(0.5) == 1.25
    # hip height and length of the standing a1 (its datasheet: about 0.3 m and 0.37 m standing)
    assert 0.2 < leg_length(a1) < 0.35 and 0.3 < body_length(a1) < 0.45


@pytest.mark.parametrize("backend", ["native", "torch"])
def test_a_righted_robot_stands_in_its_stance_where_it_lay(backend):
    robot = load_robot(A1)
    sim = Simulator(robot, backend=backend, batch=2)
    stand = sim.standing_configuration()
    yaw = 0.7
    for _ in range(3):    # tip robot 1 over onto its side, turned by yaw, and let it move
        state = sim.state_dict()
        q = state["q"].clone()
        q[1, :3] = torch.tensor([0.4, -0.3, 0.15])
        q[1, 3:7] = torch.tensor([math.sin(0.6), 0.0, 0.0, math.cos(0.6)])   # rolled 69 degrees
        turn = torch.tensor([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
        q[1, 3:7] = torch.as_tensor((Rotation.from_quat(turn.numpy()) * Rotation.from_quat(q[1, 3:7].numpy())).as_quat())
        sim.load_state_dict({**state, "q": q})
        sim.step(np.tile(robot.stance, (2, 1)))
    before = sim.state_dict()
    sim.right([1])
    after = sim.state_dict()
    assert torch.equal(after["q"][0], before["q"][0]) and torch.equal(after["v"][0], before["v"][0])
    q = after["q"][1].numpy()
    assert np.array_equal(q[:2], before["q"][1, :2].numpy())
    x, y, z, w = before["q"][1, 3:7].tolist()
    heading = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert np.allclose(q[3:7], [0, 0, math.sin(heading / 2), math.cos(heading / 2)], atol=1e-15)
    assert q[2] == pytest.approx(stand[2], abs=1e-12) and np.array_equal(q[7:], stand[7:])
    assert float(after["v"][1].abs().max()) == 0.0 and after["time"] == before["time"]
    for _ in range(20):   # it stands there
        sim.step(np.tile(robot.stance, (2, 1)))
    assert abs(float(sim.base_pose()[1, 2]) - stand[2]) < 0.03


def test_resets_are_counted_and_a_killed_trial_resumes_exactly(tmp_path):
    # the a1 on the raw mapping falls in most evaluations (random radians tip it over)
    config = TrialConfig.of(robot=str(A1), arm="scope-4x9", gait_space="raw", on_fall="right", population=4,
                            tournament=2, generations=3, checkpoint_every=1, seed=1)
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    run_trials([config], [whole])
    frames = config.protocol.rules().evaluation_frames
    with pytest.raises(KeyboardInterrupt):   # after the checkpoint of evaluation 8, within evaluation 9
        run_trials([config], [killed], observer=Kill(8 * frames + 200))
    assert not (killed / "result.json").exists()
    checkpointed = logs.read_log(killed / "log.csv")[:8]
    run_trials([config], [killed])
    assert (killed / "log.csv").read_bytes() == (whole / "log.csv").read_bytes()
    log = logs.read_log(whole / "log.csv")
    assert log["Reset"].tolist() == log["Fell"].tolist()
    assert checkpointed["Reset"].sum() > 0 and log["Reset"][8:].sum() > 0   # resets on both sides of the kill
    result = json.loads((whole / "result.json").read_text())
    assert result["resets"] == int(log["Reset"].sum()) == result["falls"]


def test_never_reset_stays_the_default_and_its_log_has_no_reset_column(tmp_path):
    config = TrialConfig.of(robot=str(A1), arm="scope-4x9", gait_space="raw", population=2, tournament=2,
                            generations=1, checkpoint_every=10)
    assert config.protocol.on_fall == "stay"
    run_trials([config], [tmp_path / "t"])
    assert logs.log_columns(tmp_path / "t" / "log.csv")[-1] == "Fell"
    assert json.loads((tmp_path / "t" / "result.json").read_text())["resets"] == 0


def test_a_study_whose_robot_mostly_fell_says_so_in_its_report(tmp_path):
    import subprocess
    import sys

    # the a1 on the raw mapping, never reset: it falls in its first evaluations and stays down
    study = tmp_path / "fallen.toml"
    study.write_text(f'trials = 1\narms = ["scope-4x9"]\n[settings]\nrobot = "{A1}"\ngait_space = "raw"\n'
                     'generations = 2\npopulation = 4\ntournament = 2\n')
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "benchmarks.ablate", "--config", str(study), "--out", str(out),
                           "--workers", "1"], cwd=Path(__file__).resolve().parents[1], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    log = logs.read_log(next(out.glob("trials/**/log.csv")))
    assert log["Fell"].mean() > 0.5
    report = (out / "report.md").read_text()
    findings = report.split("## Findings", 1)[1].split("##", 1)[0]
    assert findings.lstrip().startswith(f"> **Most evaluations fell: {int(log['Fell'].sum())} of {len(log)}")
    figures = report.split("## Figures", 1)[1]
    assert "walking" not in figures and "not a walk" in figures and "moved in the replay" in figures
    distances = report.split("## Distances across bodies", 1)[1].split("##", 1)[0]
    body = body_length(load_robot(A1))
    best = float(json.loads(next(out.glob("trials/**/result.json")).read_text())["final_best"])
    assert f"| a1 | `raw` at 0.5 Hz | {body:.3f} | {best:.3f} | {best / body:.2f} |" in distances


def test_a_study_that_stands_is_not_flagged():
    from benchmarks.analysis import bodies

    table = [{"falls": "3", "evaluations": "100"}, {"falls": "", "evaluations": "100"}]
    assert not bodies.mostly_fell(table) and bodies.warning(table) == []
    assert bodies.mostly_fell([{"falls": "51", "evaluations": "100"}])


def test_the_swap_in_benchmark_prints_its_figures_per_robot(capsys):
    from benchmarks.validation import swapin

    assert swapin.main([str(SOLO12), "--trials", "1", "--population", "2", "--generations", "1"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("CPU: ") and "solo: " in out and "legs found          4 x 3 (FL, FR, HL, HR)" in out
    for figure in ("stance margin", "fallen evaluations", "body lengths per 15 s evaluation", "ms of CPU per evaluation"):
        assert figure in out
    robot = load_robot(SOLO12)
    margin, joint = swapin.stance_margin(robot)
    k = robot.joint_names.index(joint)
    assert margin == pytest.approx(min(robot.stance[k] - robot.lower[k], robot.upper[k] - robot.stance[k])
                                   / (robot.upper[k] - robot.lower[k]))
    with pytest.raises(SystemExit):
        swapin.main([str(SOLO12), "--trials", "0"])


@pytest.mark.parametrize("on_numpy", [True, False], ids=["native", "torch"])
def test_a_righted_robots_motors_hold_its_stance(on_numpy):
    from dynamics.arrays import NumpyArrays, TorchArrays
    from evolution.trial.controller import GaitController
    from evolution.trial.protocols import get_protocol

    robot = load_robot(A1)
    arrays = NumpyArrays() if on_numpy else TorchArrays("cpu", torch.float64)
    controller = GaitController(robot, "scope-4x9", get_protocol("reference"), 3, arrays=arrays)
    before = np.full((3, robot.n_joints), 0.3)
    controller.targets = before.copy() if on_numpy else torch.as_tensor(before)
    controller.hold(np.array([2, 0]), robot.stance)
    held = np.asarray(controller.targets)
    assert np.array_equal(held[[0, 2]], np.tile(robot.stance, (2, 1))) and np.array_equal(held[1], before[1])


def test_results_csv_counts_resets_where_the_study_rights_its_robots(tmp_path):
    from benchmarks.analysis.tables import results_row
    from benchmarks.analysis.bodies import reset_columns
    from benchmarks.harness.study import load_study

    assert reset_columns(load_study("quick")) == ()    # the published tables keep their columns
    study = load_study("quick", overrides={"settings.on_fall": ("right", "--on-fall")})
    assert reset_columns(study) == ("resets",)
    task = study.tasks(tmp_path)[0]
    result = {"final_best": 1.0, "best_fitness": 1.0, "evaluations": 22, "wall_seconds": 1.0,
              "seconds_per_evaluation": 0.1, "falls": 3, "resets": 3}
    assert results_row(task, result, tmp_path)["resets"] == 3
