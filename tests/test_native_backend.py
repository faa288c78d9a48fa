"""The native backend (C++ on Pinocchio) held against the torch twin in float64, and the
unilateral contact: the ground never pulls, at any substep, on the trial loop's own gaits, and
the runaway guard almost never redoes a frame.
The parity tests build both backends' Simulators directly, on the same parameters: they compare
the backends, not a trial's physics (TrialConfig.simulator, which the trial-loop gaits use)."""
import numpy as np
import pinocchio as pin
import pytest
import torch

import dynamics
from dynamics.collision import CollisionGeometry, contact_points
from dynamics.native_backend import NativeBackend
from dynamics.state import KEYS
from dynamics.torch_backend import TorchBackend
from evolution.trial.controller import GaitController
from evolution.trial.protocols import get_protocol
from evolution.optimizers.ssga import SSGA
from evolution.trial.run import TrialConfig


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def backends(robot, batch, substep=0.016):
    args = (robot, batch, dynamics.ContactParams(), dynamics.ServoParams(), substep)
    return NativeBackend(*args), TorchBackend(*args)


def folded(robot):
    """Joint angles with every leg lifted and folded up (femur at its upper stop, tibia at its
    least folded): the Mantis then rests on its body box, feet in the air."""
    lift = np.array([name.endswith("F") for name in robot.joint_names])
    fold = np.array([name.endswith("T") for name in robot.joint_names])
    return np.where(lift, robot.upper, np.where(fold, robot.upper, robot.stance))


def body_height(robot, joints):
    """The base height at which the lowest collision primitive just touches the ground."""
    sim = dynamics.Simulator(robot)
    q = sim.standing_configuration(joints)
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    return q[2] - CollisionGeometry(robot.path, robot.model).lowest(data)[0]


def mixed_states(robot, n, seed=0, body=False):
    """n states from the standing pose with feet pressed in, sliding and lifting, joints past
    their stops and targets that saturate the servos (and some that do not). body: from the
    folded pose with the body box's corners (and some coxae) pressed in and lifting instead."""
    rng = np.random.default_rng(seed)
    joints = folded(robot) if body else None
    q0 = dynamics.Simulator(robot).standing_configuration(joints)
    if body:
        q0[2] = body_height(robot, joints)
    nv, nf = robot.model.nv, len(contact_points(robot))
    q = np.tile(q0, (n, 1))
    q[:, 2] += rng.uniform(-0.004, 0.002, n)                 # some feet in, some just above
    if body:
        q[:, 3:5] = rng.normal(size=(n, 2)) * 0.003          # tilted: some corners in, some out
        q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
    q[:, robot.q_index] += rng.normal(size=(n, robot.n_joints)) * 0.05
    at_stop = rng.random((n, robot.n_joints)) < 0.15            # pressed 10 mrad past a stop
    q[:, robot.q_index] = np.where(at_stop, np.where(rng.random(at_stop.shape) < 0.5, robot.lower - 0.01,
                                                     robot.upper + 0.01), q[:, robot.q_index])
    v = rng.normal(size=(n, nv)) * 0.3                          # feet slide, press and lift
    v[:, 2] += rng.uniform(-0.3, 0.3, n)
    targets = q[:, robot.q_index] + rng.normal(size=(n, robot.n_joints)) * np.where(
        rng.random((n, robot.n_joints)) < 0.5, 2.0, 0.3)        # |Kp e| > max velocity for about half
    anchor = np.zeros((n, nf, 2))
    touching = rng.random((n, nf)) < 0.5                        # half the feet were down last substep
    arrays = {"q": q, "v": v, "anchor": anchor, "touching": touching,
              "base_force": rng.normal(size=(n, 3)) * 200, "last_force": np.zeros((n, nf, 3))}
    return arrays, targets


def relative(a, b):
    a, b = np.asarray(a, float).reshape(len(a), -1), np.asarray(b, float).reshape(len(b), -1)
    return np.linalg.norm(a - b, axis=1) / np.maximum(np.linalg.norm(b, axis=1), 1e-300)


@pytest.mark.parametrize("body", [False, True], ids=["feet", "body"])
def test_one_substep_matches_torch(mantis, body):
    """One substep from 200 mixed states, on the feet or on the body box: q, v and the anchors
    within 1e-12 relative, the forces derived from them within 1e-11."""
    arrays, targets = mixed_states(mantis, 200, body=body)
    native, twin = backends(mantis, 200)
    ours = native.step(native.initial_state(arrays), targets, 1)
    theirs = twin.step(twin.initial_state(arrays), torch.as_tensor(targets), 1)
    n_feet = native.points.n_feet
    forces = np.asarray(ours.last_force)[:, n_feet:] if body else np.asarray(ours.last_force)[:, :n_feet]
    # the premise: the states cover pushing, slipping, lifting and released feet
    assert (forces[..., 2] > 0).any() and (forces[..., 2] == 0).any()
    assert (np.linalg.norm(forces[..., :2], axis=-1) > 0).any()
    for key in ("q", "v", "anchor"):
        assert relative(getattr(ours, key), getattr(theirs, key).numpy()).max() < 1e-12, key
    # The end forces f_e - g (v_next - v) carry v's rounding times g |v| / |f| (g = 7,200 N s/m on
    # the Mantis): measured 1.4e-12 on one state of 200, 2e-14 typically.
    assert relative(ours.last_force, theirs.last_force.numpy()).max() < 1e-11
    assert np.array_equal(ours.touching, theirs.touching.numpy())
    assert np.allclose(ours.min_normal, theirs.min_normal.numpy(), rtol=1e-12, atol=1e-9)


def random_gaits(robot, n, seed=1):
    """Pattern-generator parameters (n, n_joints, 3) around the tripod: phases moved by
    N(0, 0.3) rad, amplitudes scaled by U(0.7, 1.3), offsets kept. (Moving the offsets too makes
    these 3,750 N m motors throw the robot into the air, where it tumbles: chaotic, and a
    float64 rounding difference then grows to metres, as it would between any two builds.)"""
    rng = np.random.default_rng(seed)
    gaits = np.repeat(dynamics.tripod_gait(robot)[None], n, 0)
    gaits[..., 0] += rng.normal(0.0, 0.3, gaits.shape[:2])
    gaits[..., 1] *= rng.uniform(0.7, 1.3, gaits.shape[:2])
    return torch.as_tensor(gaits)


@pytest.mark.slow
def test_random_gait_trajectories_match_torch(mantis):
    """15 s (470 frames) of four random gaits: base positions within 1e-7 m all along."""
    gaits = random_gaits(mantis, 4)
    sims = [dynamics.Simulator(mantis, backend=name, batch=len(gaits)) for name in ("native", "torch")]
    cpg = dynamics.PatternGenerator(mantis)
    worst = 0.0
    for _ in range(470):
        targets = cpg(gaits, sims[0].time, sims[0].joint_positions())
        for sim in sims:
            sim.step(targets)
        worst = max(worst, float((sims[0].base_pose()[:, :3] - sims[1].base_pose()[:, :3]).abs().max()))
    moved = (sims[0].base_pose()[:, :2] - torch.as_tensor(sims[0].standing_configuration()[:2])).norm(dim=1)
    assert moved.max() > 1.0                                   # the gaits walk
    assert sims[0].refined_frames.tolist() == sims[1].refined_frames.tolist()   # the guard alike
    # rounding-level differences of the two solves (1e-14 per substep) grow over 15 s of
    # contact switching: measured 9e-9 m
    assert worst < 1e-7


@pytest.mark.parametrize("sets", ["project", "webots"])
def test_the_ground_carries_the_robot_over_100_random_genome_evaluations(mantis, sets):
    """The trial loop's controller with 100 random genomes (100 GAs' first individuals), one
    15 s evaluation each. The forces the simulator reports are the forces that carry the robot:
    on average over the frames the spheres' normal forces add up to its weight (within 2 %;
    measured 0.6 % short on the project's sets, 0.9 % on the Webots sets, each frame's last
    substep standing for the frame). A reported normal force is never negative by construction
    (the contact law's clamp, end_contact in dynamics/native/physics.cpp), so its sign is not
    tested here: a solve that pulled on the feet while its report clamps the pull away would show
    as reported forces that carry more than the weight. The runaway guard redoes under 1 frame
    in 1,000 (measured: none on the Webots sets, 23 of 47,000 on the project's softer contact;
    1.5 % were redone on the Webots sets before the speculative broadphase)."""
    from dynamics import state as contract
    preset = get_protocol("reference")
    controller = GaitController(mantis, "scope-6x9", preset, 100)
    genomes = SSGA(controller.policy.genome_size, 100, seeds=range(100), batch=100).ask()   # first individuals
    sim = TrialConfig.of(contact=sets, servo=sets).simulator(100, robot=mantis)
    fastest, carried = 0.0, 0.0
    for frame in range(preset.evaluation_frames):
        sim.step(controller.control(sim, frame, genomes))
        carried += float(sim.all_contact_forces()[..., 2].sum()) / (100 * preset.evaluation_frames)
        fastest = max(fastest, float(np.abs(sim.state.v).max()))
    assert carried == pytest.approx(mantis.mass * 9.81, rel=0.02)
    assert fastest < contract.SUSPECT_SPEED
    assert sim.refined_frames.sum() < 0.001 * 100 * preset.evaluation_frames


def test_random_sinusoidal_gaits_redo_almost_no_frame(mantis):
    """20 random sinusoidal gaits (dynamics.RandomSinusoids, as benchmarks.speed.redo drives
    them) straight through a trial's Simulator, with no pattern generator and no rate limit,
    10 s at 16 and 32 ms: under 1 frame in 1,000 redone by the runaway guard (measured none;
    128 and 213 per 1,000 before the speculative broadphase)."""
    frames = 312
    for substep in (0.016, 0.032):
        sim = TrialConfig.of(substep=substep).simulator(20, robot=mantis)
        gaits = dynamics.RandomSinusoids(mantis, 20, seed=0)
        for _ in range(frames):
            sim.step(gaits.targets(sim.time))
        assert sim.refined_frames.sum() < 0.001 * 20 * frames, substep


@pytest.mark.parametrize("trigger", ["speed", "depth"])
def test_runaway_guard_is_the_frame_at_finer_substeps(mantis, monkeypatch, trigger):
    """Alike in both backends: a frame ending faster than SUSPECT_SPEED, or with a sphere
    deeper than SUSPECT_DEPTH in the ground, is redone from its start at h / REFINE, and that
    equals stepping the frame at h / REFINE directly."""
    from dynamics import state as contract
    arrays, targets = mixed_states(mantis, 2)
    if trigger == "speed":
        arrays["q"][0, 2] += 1.0                                # robot 0 in the air, flung; robot 1 not
        arrays["v"][0, :3] = 3 * contract.SUSPECT_SPEED
        monkeypatch.setattr(contract, "SUSPECT_DEPTH", float("inf"))
    else:
        arrays["q"][:, 2] += [0.05, 0.3]                       # robot 0 just above the ground,
        arrays["v"][:, :3] = 0.0
        arrays["v"][0, 2] = -4.0                                # falling at 4 m/s; robot 1 well above
        monkeypatch.setattr(contract, "SUSPECT_SPEED", float("inf"))
    coarse = backends(mantis, 2, 0.032)
    monkeypatch.setattr(contract, "SUSPECT_SPEED", float("inf"))
    monkeypatch.setattr(contract, "SUSPECT_DEPTH", float("inf"))
    fine = backends(mantis, 2, 0.032 / contract.REFINE)
    for guarded, direct in zip(coarse, fine):
        convert = (lambda x: x) if isinstance(guarded, NativeBackend) else torch.as_tensor
        out = guarded.step(guarded.initial_state(arrays), convert(targets), 1)
        alone = direct.step(direct.initial_state(arrays), convert(targets), contract.REFINE)
        assert out.refined.tolist() == [1, 0]
        assert np.array_equal(np.asarray(out.q[0]), np.asarray(alone.q[0]))


def test_bad_input_is_a_python_error(mantis):
    native = NativeBackend(mantis, 2, dynamics.ContactParams(), dynamics.ServoParams(), 0.016)
    arrays, targets = mixed_states(mantis, 2)
    state = native.initial_state(arrays)
    bad = targets.copy()
    bad[1, 3] = np.nan
    out = native.step(state, bad, 2)          # unchecked: that robot's frame is undefined
    assert np.isnan(out.q[1]).all() and np.isfinite(out.q[0]).all()
    with pytest.raises(ValueError, match="targets"):
        native.step(state, targets[:, :5], 2)
    with pytest.raises(ValueError, match="q"):
        native.step(state.replace(q=np.zeros((2, 3))), targets, 2)
    sim = dynamics.Simulator(mantis, batch=2)
    with pytest.raises(ValueError, match=r"targets contain NaN or infinite values \(robots \[1\]\)"):
        sim.step(bad)
    sim.step(bad, check=False)
    with pytest.raises(dynamics.SimulationDiverged, match=r"robot 1: non-finite state"):
        sim.check()
    # one name per backend: the native backend's former name is no longer taken
    with pytest.raises(ValueError, match=r"^unknown backend 'pinocchio'; choose one of native, torch$"):
        dynamics.Simulator(mantis, backend="pinocchio")


def test_threads_give_the_same_frames(mantis):
    arrays, targets = mixed_states(mantis, 7)
    args = (mantis, 7, dynamics.ContactParams(), dynamics.ServoParams(), 0.016)
    one, two = NativeBackend(*args, threads=1), NativeBackend(*args, threads=2)
    a, b = one.step(one.initial_state(arrays), targets, 2), two.step(two.initial_state(arrays), targets, 2)
    for key in KEYS:
        assert np.array_equal(getattr(a, key), getattr(b, key)), key


@pytest.mark.parametrize("redone", [False, True])
def test_the_feet_of_a_frame_are_its_end_kinematics(mantis, redone, monkeypatch):
    """The feet a frame hands the trial loop come from its end-of-frame kinematics (the depth
    guard's): Pinocchio's frame placements of the end state, bit for bit as a second forward
    kinematics would give them, also for a frame redone with finer substeps; a state with other
    positions reads its feet again."""
    from dynamics import state as contract
    if redone:   # every frame is then redone
        monkeypatch.setattr(contract, "SUSPECT_DEPTH", -1.0)
    sim = dynamics.Simulator(mantis, batch=3)
    for k in range(10):
        sim.step(mantis.stance + 0.05 * np.sin(k))
    state, n = sim.state, len(mantis.foot_frames)
    assert (state.refined > 0).all() == redone
    assert np.array_equal(state.feet, sim.physics.point_positions(state, n))
    data = mantis.model.createData()
    for b in range(3):
        pin.framesForwardKinematics(mantis.model, data, state.q[b])
        assert np.array_equal(state.feet[b], [data.oMf[f].translation for f in mantis.foot_frames])
    lifted = state.q.copy()
    lifted[:, 2] += 1.0
    np.testing.assert_allclose(sim.physics.foot_positions(state.replace(q=lifted))[..., 2], state.feet[..., 2] + 1.0,
                               atol=1e-12)
