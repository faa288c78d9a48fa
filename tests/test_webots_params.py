"""The Webots parameter sets (ContactParams.webots, ServoParams.webots): derived from the
authors' world, a motor that holds its joint within 1 mm, and where they are stable."""
import numpy as np
import pinocchio as pin
import pytest

from dynamics import ContactParams, ServoParams, Simulator
from evolution.controller import GaitController
from evolution.protocols import get_protocol
from evolution.ssga import SSGA
from evolution.trial import TrialConfig


def test_webots_values_follow_ode():
    c, s = ContactParams.webots(), ServoParams.webots()
    assert (c.stiffness, c.damping, c.friction, c.whole_body) == pytest.approx((0.2 / (0.032 * 1e-5), 0.8 / 1e-5, 12, True))
    assert (s.position_gain, s.velocity_gain, s.max_velocity) == pytest.approx((10.0, 1e5, 10.0))
    assert ContactParams.webots(friction=1.0).friction == 1.0


def foot_deflection(robot, servo, contact):
    """Largest distance (m) of a foot from where the commanded angles would put it, after 3 s
    standing at the stance (a Simulator of the sets compared, built directly)."""
    sim = Simulator(robot, servo=servo, contact=contact)
    for _ in range(round(3.0 / sim.frame)):
        sim.step(robot.stance)
    q = np.asarray(sim.state.q[0]).copy()
    data = robot.model.createData()
    feet = []
    for angles in (q[robot.q_index], robot.stance):
        q[robot.q_index] = angles
        pin.framesForwardKinematics(robot.model, data, q)
        feet.append(np.array([data.oMf[f].translation for f in robot.foot_frames]))
    return np.linalg.norm(feet[0] - feet[1], axis=1).max()


def test_webots_motor_holds_within_a_millimetre(mantis):
    assert foot_deflection(mantis, ServoParams.webots(), ContactParams.webots()) < 1e-3
    assert foot_deflection(mantis, ServoParams(), ContactParams()) > 5e-3   # the project's servo gives


def random_genome_refinements(robot, substep, n=50):
    """Frames redone by the runaway guard over one 15 s evaluation of n random genomes."""
    preset = get_protocol("reference")
    controller = GaitController(robot, "scope-6x9", preset, n)
    genomes = SSGA(controller.policy.genome_size, n, seeds=range(n), batch=n).ask()
    sim = TrialConfig(substep=substep).simulator(n, robot=robot)   # a trial's: the Webots sets on the Mantis
    for frame in range(preset.evaluation_frames):
        sim.step(controller.control(sim, frame, genomes))
    return int(sim.refined_frames.sum()), n * preset.evaluation_frames


def test_webots_parameters_are_stable_at_2_ms(mantis):
    """50 random genomes of the trial loop, 15 s at 2 ms substeps: almost no frame redone
    (measured 4 of 23,500)."""
    redone, frames = random_genome_refinements(mantis, 0.002)
    assert redone < 0.001 * frames


def test_webots_parameters_need_few_frames_redone_at_16_ms(mantis):
    """At the study's 16 ms the guard redoes a frame where a fast foot would end a substep more
    than 1.5 cm in the ground (state.SUSPECT_DEPTH); that stays rare: under 2 % of the frames
    (measured 1.5 %), and nothing diverges."""
    redone, frames = random_genome_refinements(mantis, 0.016)
    assert redone < 0.02 * frames
