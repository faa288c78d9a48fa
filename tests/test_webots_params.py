"""The Webots parameter sets (ContactParams.webots, ServoParams.webots): derived from the
authors' world, a motor that holds its joint within 1 mm, and where they are stable."""
import numpy as np
import pinocchio as pin
import pytest

from dynamics import ContactParams, ServoParams, Simulator
from evolution.trial.controller import GaitController
from evolution.trial.protocols import get_protocol
from evolution.optimizers.ssga import SSGA
from evolution.trial.run import TrialConfig


# The authors' world as its file sets it (mantis.wbt, WorldInfo; SPEC.md, "World"): one
# ContactProperties with softCFM 1e-05 and coulombFriction 12 and no softERP (Webots' default
# 0.2); no basicTimeStep (Webots' default 32 ms).
WORLD_STEP, WORLD_SOFT_ERP, WORLD_SOFT_CFM, WORLD_FRICTION = 0.032, 0.2, 1e-5, 12.0


def test_the_webots_contact_sinks_as_odes_soft_contact(mantis):
    """ODE holds a resting contact where its soft row balances the load: CFM f / h = ERP e / h^2
    (ODE manual, "Soft constraint and constraint force mixing"), so under the robot's weight its
    feet sink in all e = m g h softCFM / softERP, 3.70 mm for the Mantis in the authors' world.
    Ours on the Webots sets, standing 3 s: the same sink (measured to 1.1e-10 relative)."""
    sim = Simulator(mantis, servo=ServoParams.webots(), contact=ContactParams.webots())
    for _ in range(round(3.0 / sim.frame)):
        sim.step(mantis.middle_configuration())
    sink = (mantis.foot_radius - sim.foot_positions()[0, :, 2].numpy()).sum()
    ode = mantis.mass * 9.81 * WORLD_STEP * WORLD_SOFT_CFM / WORLD_SOFT_ERP
    assert sink == pytest.approx(ode, rel=1e-8)
    assert (sim.contact.friction, sim.contact.whole_body) == (WORLD_FRICTION, True)   # every Webots solid collides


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
    sim = TrialConfig.of(substep=substep).simulator(n, robot=robot)   # a trial's: the Webots sets on the Mantis
    for frame in range(preset.evaluation_frames):
        sim.step(controller.control(sim, frame, genomes))
    return int(sim.refined_frames.sum()), n * preset.evaluation_frames


def test_webots_parameters_are_stable_at_2_ms(mantis):
    """50 random genomes of the trial loop, 15 s at 2 ms substeps: almost no frame redone
    (measured none of 23,500; 4 before the speculative broadphase)."""
    redone, frames = random_genome_refinements(mantis, 0.002)
    assert redone < 0.001 * frames


@pytest.mark.parametrize("substep", [0.016, 0.032])
def test_webots_parameters_need_almost_no_frame_redone(mantis, substep):
    """At 16 and 32 ms the guard would redo a frame where a sphere ends a substep more than
    1.5 cm in the ground (state.SUSPECT_DEPTH): with the speculative broadphase that stays under
    1 in 1,000 (measured none at either; 1.5 % at 16 ms before it), and nothing diverges."""
    redone, frames = random_genome_refinements(mantis, substep)
    assert redone < 0.001 * frames
