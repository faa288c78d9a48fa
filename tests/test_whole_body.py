"""Whole-body ground contact: every URDF collision primitive touches the ground with
the feet's law, in both backends; no part sinks, a falling biped lands, a body at rest is held.
Random gaits run on a trial's physics (TrialConfig.simulator); the other tests build a Simulator
of the robot's default sets, or of foot-only contact, to test the contact itself."""
import importlib.metadata
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import dynamics
from dynamics import ContactParams, Simulator, load_robot
from dynamics.collision import CollisionGeometry
from evolution.trial.controller import GaitController
from evolution.trial.protocols import get_protocol
from evolution.optimizers.ssga import SSGA
from evolution.trial.run import TrialConfig
from tests.test_native_backend import body_height, folded

ROBOTS = Path(importlib.metadata.distribution("example-robot-data").locate_file("")) \
    / "cmeel.prefix/share/example-robot-data/robots"
G = 9.81


def lowest_below_ground(robot, q):
    """The deepest any collision primitive of each robot (rows of q) reaches below z = 0 (m),
    from Pinocchio's kinematics."""
    geometry, data = CollisionGeometry(robot.path, robot.model), robot.model.createData()
    out = []
    for row in np.asarray(q):
        pin.forwardKinematics(robot.model, data, row)
        out.append(-geometry.lowest(data)[0])
    return np.array(out)


def test_contact_points_are_the_feet_then_every_collision_primitive(mantis):
    points = dynamics.collision.contact_points(mantis)
    geometry = CollisionGeometry(mantis.path, mantis.model)
    assert points.n_feet == 6 and points.link[:6] == mantis.feet
    # the foot spheres are not repeated: the 19 boxes' corners follow the 6 feet
    assert len(points) == 6 + 19 * 8 == len(geometry)
    assert len(dynamics.collision.contact_points(mantis, whole_body=False)) == 6


# Measured (16 random genomes, 16 ms, the Webots sets): 1.48 cm at the deepest. A foot swung
# down at 4 m/s is seen above the ground at a substep's start and ends it 6 cm in; the runaway
# guard redoes such a frame at 4 ms (state.SUSPECT_DEPTH, 1.5 cm: 115 of these 7,520 frames).
def test_no_part_of_the_mantis_sinks_over_15_s_of_random_gaits(mantis):
    """16 random genomes of the trial loop, 15 s: no collision primitive ever ends a frame more
    than 2 cm below the ground (checked on every frame by Pinocchio's kinematics)."""
    preset = get_protocol("reference")
    controller = GaitController(mantis, "scope-6x9", preset, 16)
    genomes = SSGA(controller.policy.genome_size, 16, seeds=range(16), batch=16).ask()
    sim = TrialConfig().simulator(16, robot=mantis)   # the trials' physics
    deepest = np.zeros(16)
    for frame in range(preset.evaluation_frames):
        sim.step(controller.control(sim, frame, genomes))
        deepest = np.maximum(deepest, lowest_below_ground(mantis, sim.state.q))
    assert deepest.max() < 0.02, deepest


@pytest.mark.slow
def test_the_biped_falls_onto_the_ground_not_through_it():
    """bolt (example-robot-data) on its point feet cannot stand: it topples. Its body and legs
    (mesh collision shapes, as their bounding boxes) land on the ground and stay above -3 cm
    (foot-only, its base ended 0.415 m below the ground; with the contact scaled to its 1.25 kg,
    ContactParams.for_robot, the landing sinks a corner 2.4 cm; under 2 cm with the Mantis's stiffer values)."""
    robot = load_robot(ROBOTS / "bolt_description/robots/bolt.urdf")
    sim = Simulator(robot, substep=0.002)
    base, deepest = [], 0.0
    for _ in range(round(3.0 / sim.frame)):
        sim.step(robot.stance)
        base.append(float(sim.base_pose()[0, 2]))
        deepest = max(deepest, float(lowest_below_ground(robot, sim.state.q)[0]))
    assert deepest < 0.03 and min(base) > 0.0
    body = sim.all_contact_forces()[0, sim.contact_points().n_feet:, 2].numpy()
    assert body.sum() > 0.0          # it lies on parts other than its feet


@pytest.mark.parametrize("backend", ["native", "torch"])
def test_the_body_at_rest_is_held_by_body_contacts(mantis, backend):
    """Legs folded up, the Mantis rests on its body box: after 3 s the body's contacts carry
    m g within 1 % and the feet nothing."""
    joints = folded(mantis)
    sim = Simulator(mantis, backend=backend)
    sim.reset(joints, height_offset=body_height(mantis, joints) - sim.standing_configuration(joints)[2])
    for _ in range(round(3.0 / sim.frame)):
        sim.step(joints)
    forces = sim.all_contact_forces()[0].numpy()
    n_feet = sim.contact_points().n_feet
    assert not forces[:n_feet].any()
    body = [i for i, link in enumerate(sim.contact_points().link) if link == "base_link"]
    assert forces[body, 2].sum() == pytest.approx(mantis.mass * G, rel=0.01)
    assert forces[:, 2].sum() == pytest.approx(mantis.mass * G, rel=0.01)


def test_without_whole_body_the_folded_mantis_sinks(mantis):
    """The same rest with foot-only contact: nothing holds the body, which sinks (so the test
    above measures the body contacts)."""
    joints = folded(mantis)
    sim = Simulator(mantis, contact=ContactParams(whole_body=False))
    sim.reset(joints, height_offset=body_height(mantis, joints) - sim.standing_configuration(joints)[2])
    for _ in range(round(1.0 / sim.frame)):
        sim.step(joints)
    assert lowest_below_ground(mantis, sim.state.q)[0] > 0.2
