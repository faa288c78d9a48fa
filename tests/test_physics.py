"""Whole-robot physics of the native backend (the default) on the Mantis: free fall, standing, friction, walking.
The tripod walks on a trial's physics (TrialConfig.simulator); the other tests build their
Simulators directly, on the parameters each law is tested with (friction 1, other substeps)."""
from pathlib import Path

import numpy as np
import pytest
import torch

from dynamics import FRAME, ContactParams, PatternGenerator, Simulator, tripod_gait
from evolution.trial.run import TrialConfig

G = 9.81


def hold(sim, frames, record=lambda sim: None):
    """Step with the targets held at mid-range; returns what `record` gives after each frame."""
    targets = sim.robot.middle_configuration()
    out = []
    for _ in range(frames):
        sim.step(targets)
        out.append(record(sim))
    return out


def up_z(pose: torch.Tensor) -> torch.Tensor:
    """z component of the body's up axis from (..., 7) poses with quaternion xyzw."""
    x, y = pose[..., 3], pose[..., 4]
    return 1 - 2 * (x * x + y * y)


# --- free fall -----------------------------------------------------------------------------------

def fall(robot, substep):
    """(t, z) of the base over the frames before any foot touches, dropped from 1 m up."""
    sim = Simulator(robot, substep=substep)
    sim.reset(height_offset=1.0)
    z0 = float(sim.base_pose()[0, 2])
    rows = hold(sim, 25, lambda s: (s.time, float(s.base_pose()[0, 2]),
                                    (s.foot_positions()[0, :, 2].numpy() - robot.foot_radius).min(),
                                    float(s.contact_forces().abs().max())))
    t, z, clearance, force = np.array(rows).T
    airborne = np.cumprod(clearance > 0).astype(bool)
    assert not force[airborne].any()
    return z0, t[airborne], z[airborne]


@pytest.mark.parametrize("substep", [0.016, 0.008])
def test_free_fall_follows_semi_implicit_euler(mantis, substep):
    z0, t, z = fall(mantis, substep)
    assert len(t) >= 12                      # 0.45 s to fall 1 m: 14 frames
    error = (z0 - G * t ** 2 / 2) - z
    # Semi-implicit Euler under constant gravity lags the exact fall by exactly g h t / 2
    # (measured to 1e-13 relative): the servos hold the legs, so nothing else moves.
    np.testing.assert_allclose(error, G * substep * t / 2, rtol=1e-9)


def test_free_fall_error_halves_with_the_substep(mantis):
    z0, t, z = fall(mantis, 0.008)
    z0_half, t_half, z_half = fall(mantis, 0.004)
    n = min(len(t), len(t_half))
    assert z0 == z0_half and np.array_equal(t[:n], t_half[:n])
    ratio = (z0 - G * t[:n] ** 2 / 2 - z[:n]) / (z0 - G * t[:n] ** 2 / 2 - z_half[:n])
    np.testing.assert_allclose(ratio, 2.0, rtol=1e-6)


# --- standing ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def standing(mantis):
    sim = Simulator(mantis)
    hold(sim, 94)                             # settle for 3 s
    return sim


def test_standing_carries_the_weight(standing, mantis):
    """After 3 s the feet carry m g, and by Hooke's law: the springs' stiffness times the feet's
    summed sink is the weight (measured on the Mantis's Webots sets: both to 2e-10 relative,
    0.617 mm per foot; the body's own spheres carry nothing)."""
    weight = mantis.mass * G
    assert standing.all_contact_forces()[0, :, 2].sum().item() == pytest.approx(weight, rel=1e-8)
    assert standing.contact_forces()[0, :, 2].sum().item() == pytest.approx(weight, rel=1e-8)
    depth = mantis.foot_radius - standing.foot_positions()[0, :, 2].numpy()
    assert np.all(depth > 0) and standing.contact.stiffness * depth.sum() == pytest.approx(weight, rel=1e-8)


def test_standing_stays_put(standing):
    start = standing.base_pose()[0, :3].clone()
    path = torch.stack(hold(standing, 313, lambda s: s.base_pose()[0, :3].clone()))   # 10 s
    # Measured: 1.5e-13 m (the Mantis's Webots sets).
    assert (path - start).abs().max().item() < 1e-11


# --- friction ------------------------------------------------------------------------------------

MU = 1.0


def push(robot, ratio, seconds=2.5):
    """Standing robot pushed along x with ratio mu m g from t = 0; (t, x) of the base."""
    sim = Simulator(robot, contact=ContactParams(friction=MU))
    hold(sim, 31)                             # settle for 1 s
    start = sim.time
    sim.apply_base_force([ratio * MU * robot.mass * G, 0.0, 0.0])
    x = hold(sim, int(round(seconds / FRAME)), lambda s: (s.time - start, float(s.base_pose()[0, 0])))
    return np.array(x).T


@pytest.mark.parametrize("ratio", [0.5, 0.9])
def test_friction_holds_below_the_cone(mantis, ratio):
    t, x = push(mantis, ratio)
    # Legs and tangential contact springs first yield elastically (measured by 0.5 s: 6.4 mm
    # at 0.5 mu m g, 15.6 mm at 0.9); after that the feet hold: measured creep over the next
    # 2 s 0.03 mm (0.5) and 0.04 mm (0.9).
    settled = x[t >= 0.5]
    assert len(settled) >= 62 and np.ptp(settled) < 1e-3


@pytest.mark.parametrize("ratio", [1.1, 1.5])
def test_friction_slides_above_the_cone(mantis, ratio):
    t, x = push(mantis, ratio)
    later = t >= 0.5
    acceleration = 2 * np.polyfit(t[later], x[later], 2)[0]
    # Measured 0.995 vs 0.981 (1.1) and 4.919 vs 4.905 m/s^2 (1.5).
    assert acceleration == pytest.approx((ratio - 1) * MU * G, rel=0.05)


# --- walking -------------------------------------------------------------------------------------

def tripod_walk(robot, substep=0.016, friction=12.0, frames=470):
    """Hand-set tripod for one evaluation (15.04 s): horizontal distance, lowest up-axis z, and
    the feet's mean horizontal path relative to the body (how far each foot swept, in metres)."""
    sim = TrialConfig.of(substep=substep, friction=friction).simulator(robot=robot)
    cpg, gait = PatternGenerator(robot), torch.as_tensor(tripod_gait(robot))[None]
    start, lowest, swept = sim.base_pose()[0, :2].clone(), 1.0, 0.0
    relative = lambda: sim.foot_positions()[0, :, :2] - sim.base_pose()[0, :2]
    feet = relative()
    for _ in range(frames):
        sim.step(cpg(gait, sim.time, sim.joint_positions()))
        lowest = min(lowest, up_z(sim.base_pose()[0]).item())
        now = relative()
        swept += (now - feet).norm(dim=-1).mean().item()
        feet = now
    return (sim.base_pose()[0, :2] - start).norm().item(), lowest, swept


@pytest.fixture(scope="module")
def walk(mantis):
    return tripod_walk(mantis)


def test_tripod_walks(walk):
    distance, lowest, _ = walk
    # Measured 12.00 m (12.11 at 8 ms, 12.23 at 4 ms), the up axis never below 0.99990 (0.8 deg).
    assert distance == pytest.approx(12.0, rel=0.02) and lowest > 0.9995


def test_tripod_distance_converges_in_the_substep(mantis, walk):
    half, lowest, _ = tripod_walk(mantis, substep=0.008)
    # Measured 12.00 m at 0.016 s, 12.11 m at 0.008 s (0.9 %).
    assert half == pytest.approx(walk[0], rel=0.02) and lowest > 0.9995


def test_tripod_needs_friction(mantis, walk):
    distance, _, swept = tripod_walk(mantis, friction=0.0)
    # Measured 0.003 m: the feet slide under the body, which only rocks; the legs still swing as
    # with friction (each foot sweeps 11.9 m relative to the body, against 12.2 m with friction).
    assert distance < 0.02
    assert swept == pytest.approx(walk[2], rel=0.1)


@pytest.mark.parametrize("suspect_speed", [None, float("inf")])
def test_the_guard_stops_a_runaway_that_builds_over_frames(mantis, monkeypatch, suspect_speed):
    """95 frames of a pilot study's `sum` trial (its state at t = 6319 s and the targets its
    controller gave, at 16 ms), where a hop grew frame by frame into a flight 80 m high and a
    non-finite state while the base's linear velocity turned with its frame. At 4 ms the base
    rises at most to 1.47 m. With the guard as built the robot stays below 2.5 m and every frame
    ends slower than the guard's speed; with no guard at all (the second case) it now hops to
    3.0 m (measured) and no higher: the integrator itself no longer runs away."""
    from dynamics import state as backend

    if suspect_speed is not None:
        monkeypatch.setattr(backend, "SUSPECT_SPEED", suspect_speed)   # read when a backend is built
    with np.load(Path(__file__).parent / "data" / "runaway_frames.npz") as saved:
        data = {k: saved[k] for k in saved.files}
    targets = data.pop("targets")[:95]
    sim = Simulator(mantis, contact=ContactParams.for_robot(mantis, friction=12.0))
    sim.load_state_dict({k: torch.as_tensor(v) for k, v in data.items()})
    highest = fastest = 0.0
    for frame_targets in targets:
        sim.step(frame_targets, check=False)
        highest = max(highest, float(sim.state.q[0, 2]))
        fastest = max(fastest, float(np.abs(sim.state.v[0]).max()))
    if suspect_speed is None:
        assert highest < 2.5 and fastest < backend.SUSPECT_SPEED
    else:
        assert np.isfinite(highest) and highest < 5.0


def test_a_runaway_frame_is_redone_with_finer_substeps(mantis, monkeypatch):
    """A frame that ends faster than SUSPECT_SPEED is recomputed from its start at h / 4: the
    result is exactly the frame stepped at h / 4 (without a check), and the simulator counts it."""
    from dynamics import state as backend

    coarse = Simulator(mantis, substep=0.032)
    state = coarse.state_dict()
    state["v"][0, 6:] = 3 * backend.SUSPECT_SPEED      # every joint flung far past the motors' speed
    coarse.load_state_dict(state)
    coarse.step(mantis.middle_configuration())
    monkeypatch.setattr(backend, "SUSPECT_SPEED", float("inf"))   # read when a backend is built
    fine = Simulator(mantis, substep=0.032 / backend.REFINE)
    fine.load_state_dict(state)
    fine.step(mantis.middle_configuration())
    assert coarse.refined_frames.tolist() == [1] and fine.refined_frames.tolist() == [0]
    assert torch.equal(coarse.base_pose(), fine.base_pose())
    assert torch.equal(coarse.joint_positions(), fine.joint_positions())


def _spinning_high(robot, substep: float) -> Simulator:
    """The robot 100 m up, drifting at 2 m/s and tumbling at 13 rad/s about no principal axis."""
    sim = Simulator(robot, substep=substep)
    state = sim.state_dict()
    state["q"][0, 2] = 100.0
    state["v"][0, 0] = 2.0
    state["v"][0, 3:6] = torch.tensor([3.0, 5.0, 12.0])          # rad/s, base frame
    sim.load_state_dict(state)
    return sim


def _com_velocity_error_in_flight(robot, substep: float) -> float:
    """A spinning, drifting robot high in the air with its joints held, 1 s (31 frames): how far
    its centre of mass's velocity ends from v0 + g t (m/s). With no contact only gravity can
    change the robot's momentum."""
    import pinocchio as pin

    sim, data = _spinning_high(robot, substep), robot.model.createData()

    def com_velocity():
        pin.centerOfMass(robot.model, data, sim.state.q[0], sim.state.v[0])
        return data.vcom[0].copy()

    start, t0 = com_velocity(), sim.time
    targets = np.asarray(robot.stance, float)[None, :]
    for _ in range(31):
        sim.step(targets, check=False)
    return float(np.linalg.norm(com_velocity() - (start + np.array([0.0, 0.0, -9.81]) * (sim.time - t0))))


def test_momentum_in_flight_converges_with_the_substep(mantis):
    """Measured: 0.26 m/s off at 16 ms, 0.052 at 4 ms, 0.012 at 1 ms: first order in h."""
    coarse, fine = (_com_velocity_error_in_flight(mantis, h) for h in (0.004, 0.001))
    assert fine < 0.5 and coarse / fine > 3


def test_momentum_in_flight_at_16_ms(mantis):
    """The base's linear velocity carried in world axes (docs/method.md): 0.26 m/s off after 1 s
    of tumbling at 13 rad/s (12 m/s when it turned with the base frame); what is left comes from
    the explicit rotational terms, through the centre of mass's offset from the base origin."""
    assert _com_velocity_error_in_flight(mantis, 0.016) < 0.5


def _angular_momentum_change_in_flight(robot, substep):
    """Relative change of the angular momentum about the centre of mass over the same flight."""
    import pinocchio as pin

    sim, data = _spinning_high(robot, substep), robot.model.createData()

    def momentum():
        pin.computeCentroidalMomentum(robot.model, data, sim.state.q[0], sim.state.v[0])
        return data.hg.angular.copy()

    start = momentum()
    for _ in range(31):
        sim.step(np.asarray(robot.stance, float)[None, :], check=False)
    return float(np.linalg.norm(momentum() - start) / np.linalg.norm(start))


@pytest.mark.xfail(strict=True, reason="the rotational gyroscopic term is explicit: 14 % in 1 s at 16 ms "
                   "(2.2 % at 4 ms, 0.5 % at 1 ms; docs/method.md, known limits)")
def test_angular_momentum_in_flight_is_kept_at_16_ms(mantis):
    assert _angular_momentum_change_in_flight(mantis, 0.016) < 0.01
