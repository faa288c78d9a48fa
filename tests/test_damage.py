"""Damage during a trial (dynamics.damage, evolution.trial.injury, evolution.trial.recovery): the grammar and
its refusals, each kind's physics on the Mantis and on solo12 in both backends (the two held
together as the parity tests hold them), a damaged trial killed and resumed bit for bit, and the
recovery figures on a log made by hand."""
import contextlib
import re
import io
import json

import numpy as np
import pytest
import torch

import dynamics
from dynamics.damage import LOST_RADIUS, parse, resolve
from benchmarks import ablate
from evolution.trial import run as trial
from evolution.trial.config import DEFAULTS, ConfigError, TrialConfig, diff
from evolution.trial.logs import read_log
from evolution.trial.recovery import LEVEL, SHARE, WINDOW, figures
from evolution.trial.run import run_trial

FRAMES, STRIKE = 20, 6            # a 0.64 s walk, damaged before frame 6
TINY = dict(population=6, generations=5, checkpoint_every=1)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One torch thread: these small tensors run no faster on more, and a loaded machine much slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# --- the grammar ------------------------------------------------------------------------------

def test_the_grammar_reads_each_kind_and_when():
    assert parse("") is None
    d = parse("weak:RA:0.3@t=300")
    assert (d.kind, d.part, d.factor, d.seconds, d.generation) == ("weak", "RA", 0.3, 300.0, None)
    d = parse("lost:LM@gen=1000")
    assert (d.kind, d.part, d.generation) == ("lost", "LM", 1000)
    assert d.strike_frame(100, 470, 0.032) == (100 + 2000) * 470
    assert parse("locked:RAF@t=1.6").strike_frame(100, 470, 0.032) == 50   # 1.6 s = 50 frames of 32 ms
    assert parse("limp:LPT@t=1.61").strike_frame(100, 470, 0.032) == 51    # the first frame starting after


@pytest.mark.parametrize("text, message", [
    ("lost:LM", "is not KIND:PART"), ("broken:LM@gen=3", "unknown kind 'broken'"),
    ("weak:RA@gen=3", "needs its factor"), ("limp:RA:0.5@gen=3", "takes no factor"),
    ("weak:RA:1.5@gen=3", "must lie in [0, 1]"), ("lost:LM@gen=2.5", "whole number"),
    ("weak:RA:inf@gen=3", "is not KIND:PART"), ("lost:LM@gen=-1", "whole number"), ("lost:LM@t=-1", "must be >= 0"),
])
def test_bad_damage_text_is_refused_naming_it(text, message):
    with pytest.raises(ConfigError, match=re.escape(message)) as err:
        TrialConfig.of(damage=text)
    assert err.value.field == "damage" and "\n" not in str(err.value) and repr(text) in str(err.value)


def test_a_damage_naming_no_leg_or_joint_is_refused_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match="'L2' is no leg or joint of robot mantis") as err:
        TrialConfig.of(damage="lost:L2@gen=1000").validate()
    assert "legs RP, RM, RA, LP, LM, LA" in str(err.value) and "\n" not in str(err.value)
    for main, argv, part in ((trial.main, ["--damage", "lost:L2@gen=1000", "--check", "--out", str(tmp_path / "t")], "L2"),
                             (ablate.main, ["--preset", "damage", "--damage", "none,weak:FL:0.5@gen=3", "--check"], "FL")):
        code, stderr = command(main, argv)
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert code not in (0, None) and len(lines) == 1 and f"'{part}' is no leg or joint" in lines[0], stderr


def command(main, argv) -> tuple:
    """(exit status, stderr) of a command's main(argv), run in this process."""
    errors = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(errors):
        try:
            code = main(argv)
        except SystemExit as exit_:
            code = exit_.code
    return code, errors.getvalue()


def test_an_undamaged_configuration_stores_what_it_stored_before():
    stored = TrialConfig().to_dict()
    assert "damage" not in stored and TrialConfig.from_dict(stored).damage == "" and DEFAULTS["damage"] == ""
    damaged = TrialConfig.of(damage="lost:LM@gen=3").to_dict()
    assert damaged["damage"] == "lost:LM@gen=3"
    # a resume compares it either way round
    assert "damage" in diff(damaged, stored) and "damage" in diff(stored, damaged) and not diff(stored, stored)


# --- each kind's physics, both backends ---------------------------------------------------------

def swing(robot) -> np.ndarray:
    """(n_joints, 3) a gait for any robot: every joint swings 0.2 rad about its stance, each leg a
    quarter period after the last."""
    leg = np.concatenate([[k] * len(joints) for k, joints in enumerate(robot.legs)])
    return np.stack([leg * np.pi / 2, np.full(robot.n_joints, 0.2), robot.stance], axis=1)


def walk(robot, backend, damage=None):
    """(base path (frames, 3), joint angles (frames, n_joints), foot heights and forces) of a walk
    of `swing`, the damage striking before frame STRIKE."""
    sim = dynamics.Simulator(robot, backend=backend, substep=0.016)
    cpg = dynamics.PatternGenerator(robot, frequency=2.0)
    gait = torch.as_tensor(swing(robot))[None]
    impairment = resolve(parse(damage), robot, sim.contact_points()) if damage else None
    held = None
    path, joints, feet, forces = [], [], [], []
    for k in range(FRAMES):
        if impairment is not None and k == STRIKE:
            sim.impair(impairment.effort, impairment.lost)
            held = sim.joint_positions()[0].double().numpy().copy()
        targets = cpg(gait, sim.time, sim.joint_positions()).double().numpy().copy()
        if held is not None:
            targets[:, impairment.locked] = held[impairment.locked]
        sim.step(targets)
        path.append(sim.base_pose()[0, :3].double().numpy())
        joints.append(sim.joint_positions()[0].double().numpy())
        feet.append(sim.foot_positions()[0, :, 2].double().numpy())
        forces.append(sim.contact_forces()[0].double().numpy())
    return np.array(path), np.array(joints), np.array(feet), np.array(forces), impairment


# weak at 1 %: solo12's URDF gives every motor 1,000 N m, which its 2.5 kg never needs a tenth of
KINDS = {"limp": "limp:{leg}@t=1", "locked": "locked:{joint}@t=1", "weak": "weak:{leg}:0.01@t=1",
         "lost": "lost:{leg}@t=1"}


@pytest.fixture(scope="module")
def intact(legged):
    return walk(legged, "native")


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_is_the_same_physics_in_both_backends(legged, intact, kind):
    leg = legged.leg_names[1]
    text = KINDS[kind].format(leg=leg, joint=legged.legs[1][1])
    native = walk(legged, "native", text)
    twin = walk(legged, "torch", text)
    assert np.abs(native[0] - twin[0]).max() < 1e-6              # as the intact walks agree
    assert np.abs(native[1] - twin[1]).max() < 1e-6
    assert np.abs(native[0] - intact[0]).max() > 1e-4             # and the damage changed the walk
    path, joints, feet, forces, impairment = native
    index = [legged.joint_names.index(j) for j in impairment.joints]
    after = slice(STRIKE + 1, None)
    if kind == "locked":
        # held by its servo within 0.02 rad of where it was (the stiff velocity loop), the intact one swings
        assert np.abs(joints[after, index] - joints[STRIKE - 1, index]).max() < 0.02
        assert np.ptp(intact[1][after, index]) > 0.05
    if kind == "lost":
        assert (forces[after, 1] == 0).all()                     # its foot no longer pushes
        assert (impairment.lost.sum() >= 1) and impairment.effort[index].max() == 0
    if kind in ("limp", "weak"):
        factor = 0.0 if kind == "limp" else 0.01
        assert np.array_equal(impairment.effort[index], factor * np.asarray(legged.effort)[index])


def test_lost_takes_every_sphere_below_the_joint_and_no_other(mantis):
    points = dynamics.Simulator(mantis).contact_points()
    impairment = resolve(parse("lost:LMF@gen=1"), mantis, points)
    subtree = set(mantis.model.subtrees[mantis.model.getJointId("LMF")])
    assert impairment.joints == ("LMF", "LMT") and impairment.legs == ("LM",)
    assert [bool(x) for x in impairment.lost] == [int(j) in subtree for j in points.joint]
    assert impairment.lost[mantis.leg_names.index("LM")]        # the foot, and body spheres of its links
    assert impairment.lost.sum() > 1
    held = dynamics.Simulator(mantis)
    held.impair(impairment.effort, impairment.lost)
    radius = held.contact_points().radius
    assert (radius[impairment.lost] == LOST_RADIUS).all() and (radius[~impairment.lost] == points.radius[~impairment.lost]).all()


# --- a damaged trial --------------------------------------------------------------------------

class Stop(Exception):
    pass


def stop_after(n):
    calls = []

    def progress(_):
        calls.append(1)
        if len(calls) == n:
            raise Stop
    return progress


@pytest.fixture(scope="module", params=["lost:LM@gen=2", "locked:RAF@t=150"])
def damaged(request, tmp_path_factory):
    config = TrialConfig.of(damage=request.param, **TINY)
    d = tmp_path_factory.mktemp("damaged")
    return config, d, run_trial(config, d)


def test_a_damaged_trial_records_its_damage_and_figures(damaged):
    config, d, result = damaged
    figures_ = result["damage"]
    assert result["config"]["damage"] == config.damage
    assert json.loads((d / "manifest.json").read_text())["config"]["damage"] == config.damage
    assert figures_["struck"] and figures_["strike_evaluation"] in (10, 9)   # 6 + 2 x 2; 150 s in evaluation 9
    log = read_log(d / "log.csv")["DistanceDifference"]
    assert figures_["best_after"] == log[figures_["strike_evaluation"]:].max()
    assert figures_["reactivity_intact"] > 0 and figures_["reactivity"] == pytest.approx(
        figures_["reactivity_damaged"] / figures_["reactivity_intact"], rel=1e-15)


@pytest.mark.parametrize("stop", [7, 11, 13])   # checkpoints before, at and after the strike
def test_a_damaged_trial_killed_resumes_bit_for_bit(damaged, stop, tmp_path):
    config, whole, result = damaged
    out = tmp_path / "killed"
    with pytest.raises(Stop):
        run_trial(config, out, progress=stop_after(stop))
    again = run_trial(config, out)
    assert (out / "log.csv").read_bytes() == (whole / "log.csv").read_bytes()
    assert (out / "best.npz").read_bytes() == (whole / "best.npz").read_bytes()
    assert again["damage"] == result["damage"]


def test_a_resume_refuses_another_damage(damaged, tmp_path):
    config, whole, _ = damaged
    out = tmp_path / "other"
    with pytest.raises(Stop):
        run_trial(config, out, progress=stop_after(8))
    with pytest.raises(ValueError, match="damage"):
        run_trial(config.replace(damage="weak:RA:0.5@gen=2"), out)
    with pytest.raises(ValueError, match="damage"):
        run_trial(config.replace(damage=""), out)


# --- the figures on a hand-made log -----------------------------------------------------------

def test_recovery_figures_on_a_hand_made_log():
    E = 470
    before = np.r_[np.full(50, 9.0), np.linspace(1.0, 3.0, LEVEL)]     # level: the median of the last LEVEL
    after = np.r_[np.full(30, 0.5), np.full(40, 1.9), np.full(30, 2.5)]
    distance = np.r_[before, after]
    strike = len(before) * E + 100          # within the first evaluation after
    out = figures(distance, strike, E, 0.032)
    level = 2.0
    assert out["level_before"] == pytest.approx(level) and out["best_before"] == 9.0
    assert out["first_after"] == 0.5 and out["best_after"] == 2.5
    # the rolling median of WINDOW reaches SHARE x 2 = 1.6 once more than half the window is 1.9:
    # the window ending at after[30 + WINDOW // 2] (its 11th 1.9 of 20)
    assert SHARE * level == pytest.approx(1.6) and WINDOW == 20
    last = 30 + WINDOW // 2
    assert out["recovery_evaluations"] == last + 1
    assert out["recovery_minutes"] == pytest.approx(((len(before) + last + 1) * E - strike) * 0.032 / 60)
    never = figures(np.r_[before, np.full(40, 0.5)], len(before) * E, E, 0.032)
    assert never["recovery_evaluations"] is None and never["recovery_minutes"] is None
    assert figures(before, len(before) * E, E, 0.032)["best_after"] is None   # not reached


# --- the replay ---------------------------------------------------------------------------------

def test_the_viewer_marks_the_damaged_leg(mantis):
    from dynamics.damage import frames_below
    from evolution.replay.viewer import replay_html

    frames = frames_below(mantis, ("LMC",))
    names = {mantis.model.frames[f].name for f in frames}
    assert names and all(n.startswith("LM") for n in names)
    assert {"LM_foot"} <= names and not any(n.startswith("RM") for n in names)
    recording = {"times": np.zeros(1), "base_pose": np.array([[0, 0, 1.0, 0, 0, 0, 1]]),
                 "joint_positions": mantis.stance[None]}
    assert replay_html(mantis, recording, damaged=("LMC",)) != replay_html(mantis, recording)


def test_a_damaged_replay_runs_the_damaged_robot(damaged):
    from evolution.replay.walk import replay

    config, d, _ = damaged
    genome = np.load(d / "best.npz")["genome"]
    intact, hurt = replay(config, genome, 3.0), replay(config, genome, 3.0, damaged=True)
    assert not np.array_equal(intact["base_pose"], hurt["base_pose"])
    if config.injury.kind == "locked":   # RAF held at its standing angle
        j = config.load_robot().joint_names.index("RAF")
        assert np.abs(hurt["joint_positions"][:, j] - hurt["joint_positions"][0, j]).max() < 0.02
    else:                                # LM's foot pushes no more
        assert (hurt["contact_forces"][:, config.load_robot().leg_names.index("LM")] == 0).all()
