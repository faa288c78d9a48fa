"""Free rigid-body dynamics (no contact, no servo) against MuJoCo loading the same URDF."""
import mujoco
import numpy as np
import pinocchio as pin
import pytest

from dynamics.validation import mujoco_address, mujoco_spec, mujoco_state


@pytest.fixture(scope="module")
def mujoco_model(legged):
    model = mujoco_spec(legged.path).compile()
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT | mujoco.mjtDisableBit.mjDSBL_CONTACT
    return model


def test_import_keeps_the_dynamics(legged, mujoco_model):
    # MuJoCo fuses the fixed foot links into the tibiae: the same masses, fewer bodies.
    assert mujoco_model.body_mass.sum() == pytest.approx(legged.mass, rel=1e-12)
    assert mujoco_model.nv == legged.model.nv
    for field in ("dof_armature", "dof_damping", "dof_frictionloss", "jnt_stiffness"):
        assert not getattr(mujoco_model, field).any(), field
    assert mujoco_model.opt.gravity[2] == legged.model.gravity.linear[2]


def test_accelerations_match_mujoco(legged, mujoco_model):
    robot, model = legged, mujoco_model
    data, pdata = mujoco.MjData(model), robot.model.createData()
    _, vadr = mujoco_address(robot, model)
    rng = np.random.default_rng(2)
    lower, upper = np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi)
    for _ in range(100):
        quaternion = rng.normal(size=4)
        q = np.concatenate([rng.normal(size=3), quaternion / np.linalg.norm(quaternion),
                            np.zeros(robot.n_joints)])
        q[robot.q_index] = rng.uniform(lower, upper)
        v = rng.normal(size=robot.model.nv)
        tau = np.zeros(robot.model.nv)
        tau[robot.v_index] = rng.normal(scale=robot.mass, size=robot.n_joints)
        a = pin.aba(robot.model, pdata, q, v, tau)

        data.qpos[:], data.qvel[:] = mujoco_state(robot, model, q, v)
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[vadr] = tau[robot.v_index]
        mujoco.mj_forward(model, data)
        # Pinocchio's base v is (linear, angular) in the base frame and a its time derivative;
        # MuJoCo's linear part is the world-frame velocity R v_lin, whose derivative is
        # R (a_lin + w x v_lin).
        rotation = data.xmat[1].reshape(3, 3)
        expected = np.concatenate([rotation @ (a[:3] + np.cross(v[3:6], v[:3])), a[3:6], a[robot.v_index]])
        got = np.concatenate([data.qacc[:6], data.qacc[vadr]])
        # Measured: 7e-15 (Mantis) and 2e-14 (solo12) of the largest acceleration.
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
