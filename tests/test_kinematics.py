"""Foot positions from Pinocchio (the robot's foot frames) against two independent URDF readers."""
import numpy as np
import pinocchio as pin
import pytest
import pytorch_kinematics as pk
import torch
import yourdfpy

# The link whose origin is the foot: the Mantis' foot sphere centre, solo12's foot point.
FOOT_LINK = {"mantis": "{}_foot", "solo": "{}_FOOT"}


@pytest.fixture(scope="module")
def feet(legged):
    """100 random joint configurations (within the limits, at most one turn) and the feet that
    Pinocchio puts there, base at the identity. Returns (configs, feet (100, n_feet, 3), links)."""
    robot = legged
    rng = np.random.default_rng(1)
    configs = rng.uniform(np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi),
                          (100, robot.n_joints))
    data, q = robot.model.createData(), pin.neutral(robot.model)
    out = []
    for config in configs:
        q[robot.q_index] = config
        pin.framesForwardKinematics(robot.model, data, q)
        out.append([data.oMf[f].translation.copy() for f in robot.foot_frames])
    links = [FOOT_LINK[robot.name].format(leg) for leg in robot.leg_names]
    return configs, np.array(out), links


def test_feet_match_yourdfpy(legged, feet):
    configs, expected, links = feet
    # Meshes are never needed: none are loaded.
    urdf = yourdfpy.URDF.load(str(legged.path), load_meshes=False, build_collision_scene_graph=False,
                              load_collision_meshes=False)
    got = []
    for config in configs:
        urdf.update_cfg(dict(zip(legged.joint_names, config)))
        got.append([urdf.get_transform(link, urdf.base_link)[:3, 3] for link in links])
    # Measured: 9e-16 m (Mantis), 1e-16 m (solo12): both are float64 products of the same transforms.
    np.testing.assert_allclose(np.array(got), expected, rtol=0, atol=1e-9)


def test_feet_match_pytorch_kinematics(legged, feet):
    configs, expected, links = feet
    chain = pk.build_chain_from_urdf(legged.path.read_bytes()).to(dtype=torch.float64)
    order = [legged.joint_names.index(n) for n in chain.get_joint_parameter_names()]
    poses = chain.forward_kinematics(torch.as_tensor(configs[:, order]))
    got = np.stack([poses[link].get_matrix()[:, :3, 3].numpy() for link in links], axis=1)
    # pytorch-kinematics builds its joint offsets in float32 even when asked for float64:
    # measured 5e-8 m on the Mantis (3 m legs), 8e-9 m on solo12.
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)
