"""The native laws (the C++ functions each substep calls) against the torch twin's, law by law,
on random inputs that visit every branch: spheres above and in the ground, pushing and not,
new and old contacts; servos saturated and not; joints inside and past both stops; end torques
inside and at their limits; points sticking and slipping, normal forces pushing and released.
Then the substep's stages (physics.cpp's namespace stage), each from the same random states
(feet in the ground and above it, joints near and past their stops, far targets) against its
torch twin's counterpart, so that a mismatch names its stage: kinematics (M, nle), broadphase,
the spheres' Jacobians and laws, the joint terms, the solve, the line search, the integrator;
then one whole substep. float64 throughout; the laws are the same arithmetic, so they agree to
rounding (1e-12 relative). These tests build both Simulators directly: they compare the
backends on one substep, not a trial's physics."""
import numpy as np
import pytest
import torch

from dynamics import ContactParams, Simulator
from dynamics import native_backend as native
from dynamics import torch_contact as twin
from dynamics import torch_rigid_body as rb
from dynamics import torch_servo as twin_servo
from dynamics.parameters import contact_params
from dynamics.servo import ServoParams
from dynamics.torch_backend import _line_search

N, H = 400, 0.016
CONTACT, SERVO = ContactParams(), ServoParams()


def close(a, b, rtol=1e-12):
    a, b = np.asarray(a, float), np.asarray(torch.as_tensor(b).numpy(), float)
    scale = max(np.abs(b).max(), 1.0)
    np.testing.assert_allclose(a, b, rtol=0, atol=rtol * scale)


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def T(x):
    return torch.as_tensor(np.asarray(x))


def test_contact_law(rng):
    pos = rng.uniform(-0.05, 0.05, (N, 3))
    pos[:, 2] = rng.uniform(-0.02, 0.03, N)                 # some spheres above the ground
    vel = rng.normal(0, 0.5, (N, 3))
    vel[::7, 2] = 5.0                                       # leaving fast: in the ground but not pushing
    radius = np.full(N, 0.01)
    anchor = pos[:, :2] + rng.normal(0, 0.003, (N, 2))
    touching = rng.random(N) < 0.5
    force, gain, fn, new_anchor, now = native.contact_law(CONTACT, H, pos, vel, radius, anchor, touching)
    t_force, t_gain, t_fn, t_anchor, t_now = twin.contact_forces(CONTACT, H, T(pos), T(vel), T(radius), T(anchor),
                                                                 T(touching))
    assert np.array_equal(now, t_now.numpy()) and 0 < now.sum() < N
    assert 0 < (fn > 0).sum() < now.sum()                   # some in the ground do not push
    for a, b in ((force, t_force), (gain, t_gain), (fn, t_fn), (new_anchor, t_anchor)):
        close(a, b)


def test_speculative_normal_law(rng):
    """Every sphere in the solve gets the normal law's full gain c + h k, above the ground too
    (speculative contact) and in it while leaving at the start: at the end of the substep its
    normal force is k d_end - c u in the ground at the start (u its end velocity, d_end = d - h u
    its end depth) and (k + c / h) d_end above it (the damper on the depth gained within the
    substep), each held at >= 0. So a sphere above the ground pushes only where it would end
    in it, and the law is continuous at d = 0."""
    pos = rng.uniform(-0.05, 0.05, (N, 3))
    pos[:, 2] = rng.uniform(-0.02, 0.03, N)
    vel = rng.normal(0, 1.0, (N, 3))
    radius, anchor, touching = np.full(N, 0.01), pos[:, :2].copy(), rng.random(N) < 0.5
    du = rng.normal(0, 1.0, (N, 3))
    for p in (CONTACT, ContactParams.webots()):
        force, gain, fn, _, _ = native.contact_law(p, H, pos, vel, radius, anchor, touching)
        end = native.end_contact(p, force, gain, fn, du)[0][:, 2]
        d, u = radius - pos[:, 2], vel[:, 2] + du[:, 2]
        d_end = d - H * u
        expected = np.where(d > 0, p.stiffness * d_end - p.damping * u, (p.stiffness + p.damping / H) * d_end)
        close(end, np.maximum(expected, 0.0))
        np.testing.assert_array_equal(gain[:, 2], p.damping + H * p.stiffness)
        leaving = (d > 0) & (fn == 0)
        assert (end[d <= 0] > 0).any() and (end[d <= 0] == 0).any() and (end[leaving] > 0).any()
        assert ((end > 0) == (expected > 0)).all() and (d_end[(d <= 0) & (end > 0)] > 0).all()


def test_servo_and_stop_laws(rng):
    lower, upper = np.full(N, -0.4), np.full(N, 0.4)
    q = rng.uniform(-0.45, 0.45, N)                         # some past each stop
    qd = rng.normal(0, 3, N)
    target = rng.uniform(-1.5, 1.5, N)                      # far targets saturate the velocity command
    tau, gain = native.servo_law(SERVO, H, target, q, qd)
    t_tau, t_gain = twin_servo.servo_torques(SERVO, H, T(target), T(q), T(qd))
    saturated = np.abs(SERVO.position_gain * (target - q)) > SERVO.max_velocity
    assert 0 < saturated.sum() < N
    close(tau, t_tau), close(gain, t_gain)
    s_tau, s_gain = native.stop_law(SERVO, H, q, qd, lower, upper)
    t_stau, t_sgain = twin_servo.stop_torques(SERVO, H, T(q), T(qd), T(lower), T(upper))
    assert 0 < (s_gain > 0).sum() < N
    close(s_tau, t_stau), close(s_gain, t_sgain)


def test_end_torque_law(rng):
    """The servo torque at the end of the substep: tau - g dqd within the limit, the limit
    beyond it, and its curvature minus the torque's derivative (by differences)."""
    tau, gain = rng.normal(0, 3000, N), np.full(N, 1e4)
    dqd, effort = rng.normal(0, 0.2, N), np.full(N, 2000.0)
    torque, curvature = native.end_torques(tau, gain, effort, dqd)
    t_torque, t_curvature = twin_servo.end_torques(T(tau), T(gain), T(effort), T(dqd))
    close(torque, t_torque), close(curvature, t_curvature)
    free = np.abs(tau - gain * dqd) < effort
    assert 0 < free.sum() < N
    np.testing.assert_allclose(torque[free], (tau - gain * dqd)[free], rtol=1e-12)
    np.testing.assert_array_equal(np.abs(torque[~free]), effort[~free])
    step = 1e-7
    numeric = -(native.end_torques(tau, gain, effort, dqd + step)[0] - torque) / step
    np.testing.assert_allclose(numeric[free], curvature[free], rtol=1e-6)


def test_torques_continued_from_pieces(rng):
    """The first Newton step's model of a servo torque: continued from a given piece it is that
    piece's own law wherever dqd is (tau - g dqd within the limit, +effort, -effort), and on
    the piece it is on (torque_pieces) it is end_torques itself."""
    tau, gain = T(rng.normal(0, 3000, N)), T(np.full(N, 1e4))
    dqd, effort = T(rng.normal(0, 0.2, N)), T(np.full(N, 2000.0))
    own = twin_servo.torque_pieces(tau, gain, effort, dqd)
    assert sorted(own.unique().tolist()) == [0, 1, 2]
    torque, curvature = twin_servo.end_torques(tau, gain, effort, dqd)
    assert torch.equal(torque, (tau - gain * dqd).clamp(-effort, effort))
    assert torch.equal(twin_servo.torques_on_pieces(tau, gain, effort, dqd, own)[0], torque)
    assert torch.equal(twin_servo.torques_on_pieces(tau, gain, effort, dqd, own)[1], curvature)
    for piece, expected, bend in ((0, tau - gain * dqd, gain), (1, effort, 0 * gain), (2, -effort, 0 * gain)):
        t, c = twin_servo.torques_on_pieces(tau, gain, effort, dqd, torch.full_like(own, piece))
        assert torch.equal(t, expected) and torch.equal(c, bend)


def test_end_contact_law(rng):
    """The contact force at the end of the substep: the normal never pulls, the tangential
    stays inside the friction disc, and the stiffness is minus the force's Jacobian in du
    (by differences) and symmetric and positive semi-definite: the force is minus the gradient
    of a convex function, which makes the substep's solve a convex minimisation."""
    force = rng.normal(0, 500, (N, 3))
    force[:, 2] = rng.uniform(-200, 2000, N)
    gain = np.repeat(np.abs(rng.normal(0, 1e4, (N, 1))), 3, axis=1)
    gain[::9] = 0.0                                          # in the ground but not pushing at the start
    fn = np.abs(force[:, 2]) * (gain[:, 0] > 0)
    du = rng.normal(0, 0.1, (N, 3))
    p = ContactParams(friction=0.5)
    f, stiffness, slipping = native.end_contact(p, force, gain, fn, du)
    t_f, t_stiffness, t_slipping = twin.end_contact(p, T(force), T(gain), T(fn), T(du))
    close(f, t_f), close(stiffness, t_stiffness)
    assert np.array_equal(slipping, t_slipping.numpy()) and 0 < slipping.sum() < N
    pushing = force[:, 2] - gain[:, 2] * du[:, 2] > 0
    assert (f[:, 2] >= 0).all() and 0 < pushing.sum() < N
    assert (np.hypot(f[:, 0], f[:, 1]) <= p.friction * fn * (1 + 1e-12)).all()
    np.testing.assert_allclose(stiffness, stiffness.transpose(0, 2, 1), atol=1e-9)
    assert (np.linalg.eigvalsh(stiffness) > -1e-6).all()
    step = 1e-7
    for axis in range(3):
        moved = du.copy()
        moved[:, axis] += step
        numeric = -(native.end_contact(p, force, gain, fn, moved)[0] - f) / step
        np.testing.assert_allclose(numeric, stiffness[:, :, axis], atol=1e-3 * np.abs(gain).max())


def random_states(mantis, sim, rng, B):
    """A state dict of B robots with feet lifted or pressed in, moving, joints near and past their
    stops, and far targets (B, n_joints)."""
    state = sim.state_dict()
    q = state["q"].numpy().copy()
    q[:, 2] -= rng.uniform(-0.01, 0.02, B)                  # feet lifted or pressed in
    joints = q[:, mantis.q_index] + rng.normal(0, 0.05, (B, mantis.n_joints))
    q[:, mantis.q_index] = np.clip(joints, mantis.lower - 0.02, mantis.upper + 0.02)
    v = rng.normal(0, 0.3, state["v"].shape)
    v[:, 6:] = rng.normal(0, 3, (B, mantis.n_joints))
    state["q"], state["v"] = torch.as_tensor(q), torch.as_tensor(v)
    targets = rng.uniform(mantis.lower, mantis.upper, (B, mantis.n_joints))
    state["base_force"] = torch.as_tensor(rng.normal(0, 20, (B, 3)))
    return state, targets


B = 16


@pytest.fixture(scope="module")
def stages(mantis):
    """The two backends of one substep (the Mantis's contact set with a friction low enough that
    some spheres slip), random states and the twin's kinematics of them."""
    rng = np.random.default_rng(11)
    contact = contact_params(mantis, friction=0.01)
    sims = [Simulator(mantis, backend=name, batch=B, frame=H, substep=H, contact=contact) for name in ("native", "torch")]
    state, targets = random_states(mantis, sims[0], rng, B)
    # old contacts, their anchors a few mm from the spheres (stretched springs: some slip)
    pos = sims[0].physics.point_positions(sims[0].physics.initial_state(state))
    state["anchor"] = torch.as_tensor(pos[..., :2] + rng.normal(0, 0.005, pos[..., :2].shape))
    state["touching"] = torch.as_tensor(rng.random(pos.shape[:2]) < 0.5)
    a = {k: state[k].numpy() for k in ("q", "v", "anchor", "touching", "base_force", "last_force")}
    t = sims[1].physics
    kin = rb.kinematics(t.tree, state["q"], state["v"])
    return sims[0].physics, t, a, targets, kin


def test_kinematics_stage(stages):
    native_b, t, a, _, kin = stages
    M, nle = native_b.kinematics(a["q"], a["v"])
    t_M, t_nle = rb.mass_matrix_and_bias(t.tree, kin)
    close(M, t_M), close(nle, t_nle)
    np.testing.assert_array_equal(M, M.transpose(0, 2, 1))


def test_broadphase_stage(stages):
    """The native broadphase against its rule on the twin's sphere kinematics, in the ground at
    the start or carried in by the start velocity within the substep (the twin ranks its
    gather by the same reach: test_gathered_solve_widens_as_the_native_admits)."""
    native_b, t, a, _, kin = stages
    pos, inside = native_b.broadphase(a["q"], a["v"])
    t_pos, t_vel, _ = rb.point_kinematics(t.tree, kin)
    close(pos, t_pos)
    depth = native_b.points.radius - t_pos[..., 2].numpy()
    expected = (depth > 0) | (depth - H * t_vel[..., 2].numpy() > 0)
    np.testing.assert_array_equal(inside, expected)
    assert (inside & (depth <= 0)).any() and (~inside).any() and (depth > 0).any()


def test_contact_terms_stage(stages):
    """Every sphere's Jacobian, velocity and start-of-substep law as it enters the solve."""
    native_b, t, a, _, kin = stages
    jac, vel, force, gain, fn, anchor, touching = native_b.contact_terms(a["q"], a["v"], a["anchor"], a["touching"])
    t_pos, t_vel, t_jac = rb.point_kinematics(t.tree, kin)
    t_force, t_gain, t_fn, t_anchor, t_touching = twin.contact_forces(
        t.contact, H, t_pos, t_vel, t.point_radius, T(a["anchor"]), T(a["touching"]))
    for x, y in ((jac, t_jac), (vel, t_vel), (force, t_force), (gain, t_gain), (fn, t_fn), (anchor, t_anchor)):
        close(x, y)
    np.testing.assert_array_equal(touching, t_touching.numpy())
    assert 0 < (fn > 0).sum() < fn.size


def test_joint_terms_stage(stages):
    native_b, t, a, targets, kin = stages
    rhs0, lhs0, tau, gain = native_b.joint_terms(a["q"], a["v"], targets, a["base_force"])
    M, nle = rb.mass_matrix_and_bias(t.tree, kin)
    t_tau, t_gain, t_rhs0, t_lhs0 = t.joint_terms(kin, M, nle, T(a["q"]), T(a["v"]), T(targets), T(a["base_force"]), H)
    for x, y in ((rhs0, t_rhs0), (lhs0, t_lhs0), (tau, t_tau), (gain, t_gain)):
        close(x, y)


def test_solve_stage(stages):
    """The solve's velocity change and its end forces, anchors and torque pieces: the native
    solve over the spheres its broadphase admits against the twin's over every sphere, the first
    step continuing each torque from the same random pieces (a frame's start, all 0, is the
    whole substep's test below). The twin's solve here is over every sphere (its jac), as it
    is where compiled. On 8 of the robots: that solve with slipping points is slow."""
    native_b, t, a, targets, kin = stages
    n = 8
    a, targets = {k: x[:n] for k, x in a.items()}, targets[:n]
    kin = rb.kinematics(t.tree, T(a["q"]), T(a["v"]))
    pieces = np.random.default_rng(3).integers(0, 3, targets.shape).astype(np.int8)
    out = native_b.solve(native_b.initial_state(a), targets, pieces)
    M, nle = rb.mass_matrix_and_bias(t.tree, kin)
    q, v = T(a["q"]), T(a["v"])
    pos, vel, jac = rb.point_kinematics(t.tree, kin)
    force, gain, fn, anchor, touching = twin.contact_forces(t.contact, H, pos, vel, t.point_radius, T(a["anchor"]),
                                                            T(a["touching"]))
    tau, servo_gain, rhs0, lhs0 = t.joint_terms(kin, M, nle, q, v, T(targets), T(a["base_force"]), H)
    x, du, dqd = t.solve(H, lhs0, rhs0, jac, force, gain, fn, tau, servo_gain, T(pieces))
    last_force, _, slipping = twin.end_contact(t.contact, force, gain, fn, du, stiffness=False)
    close(out["x"], x)
    close(out["last_force"], last_force)
    close(out["anchor"], twin.dragged_anchors(t.contact, pos, last_force, slipping, anchor))
    assert np.array_equal(out["touching"], touching.numpy()) and not out["touching"][~out["inside"]].any()
    assert np.array_equal(out["torque_pieces"], twin_servo.torque_pieces(tau, servo_gain, t.effort, dqd).numpy())
    assert (out["last_force"][..., 2] > 0).any(-1).sum() >= n // 2 and slipping.any()


def test_gathered_solve_widens_as_the_native_admits(mantis, stages):
    """The twin solves over each robot's `gather` spheres of largest reach. With 4 here, fewer
    than some robots' spheres by the broadphase's rule (up to 5), and some robots whose spheres
    fit have one left out that the answer carries into the ground (which the native solve
    admits): those robots solve again wider, and the answer is the native solve's."""
    from dynamics.torch_backend import TorchBackend
    native_b, t, a, targets, kin = stages
    narrow = TorchBackend(mantis, B, t.contact, t.servo, H, gather=4)
    q, v = T(a["q"]), T(a["v"])
    M, nle = rb.mass_matrix_and_bias(t.tree, kin)
    tau, servo_gain, rhs0, lhs0 = t.joint_terms(kin, M, nle, q, v, T(targets), T(a["base_force"]), H)
    pieces = np.random.default_rng(3).integers(0, 3, targets.shape).astype(np.int8)
    depth = t.point_radius - rb.point_heights(t.tree, kin.placement)
    reach = torch.maximum(depth, depth - H * rb.point_vertical_velocities(t.tree, kin))
    terms = (lhs0, rhs0, tau, servo_gain, T(pieces))
    left_out = narrow.gathered_solve(H, kin, v, depth, reach, T(a["anchor"]), T(a["touching"]), *terms, 4)[-1]
    fits = (reach > 0).sum(1) <= 4
    assert (~fits).any() and (left_out & fits).any()           # the premise: both cases
    x, dqd, last_force, anchor, touching = narrow.contact_solve(H, kin, v, depth, T(a["anchor"]), T(a["touching"]),
                                                                *terms)
    out = native_b.solve(native_b.initial_state(a), targets, pieces)
    close(out["x"], x)
    close(out["last_force"], last_force, rtol=1e-11)
    close(out["anchor"], anchor)
    assert np.array_equal(out["touching"], touching.numpy())


def test_line_search_stage():
    """The step along a Newton direction, on slopes linear with a kink (as phi's are, piecewise):
    the root in (0, 1), 1 where the slope at 1 is still < 0, 0 where the slope at 0 is not
    negative, and the last point below the root when the tries run out."""
    start = np.array([-1.0, -2.0, -0.5, -20.0, 1.0, -1e3])
    kink = np.array([0.1, 0.5, 0.9, 0.3, 0.3, 0.999])
    bend = np.array([9.0, 9.0, 9.0, 9.0, 9.0, 1e9])
    slope = lambda b, t: start[b] + t + bend[b] * max(t - kink[b], 0.0)
    t_slope = lambda alphas: T(start)[:, None] + alphas + T(bend)[:, None] * (alphas - T(kink)[:, None]).clamp_min(0.0)
    alpha = [native.line_search(start[b], slope(b, 1.0), lambda t, b=b: slope(b, t)) for b in range(len(start))]
    close(alpha, _line_search(T(start), t_slope), rtol=0)
    assert alpha[3] == 1.0 and alpha[4] == 0.0 and 0 < alpha[5] < 1


def test_advance_stage(stages):
    native_b, t, a, _, _ = stages
    v_next = a["v"] + np.random.default_rng(5).normal(0, 0.5, a["v"].shape)
    q, v = native_b.advance(a["q"], a["v"], v_next)
    t_q, t_v = rb.advance(T(a["q"]), T(a["v"]), T(v_next), H)
    close(q, t_q), close(v, t_v)


def test_one_substep_from_random_states(mantis, rng, monkeypatch):
    """Feet in the ground or lifted, moving, joints near and past their stops, far targets:
    one 16 ms substep (the frame is one substep) in both backends. (Feet pressed 2 cm in
    would have the runaway guard redo the frame: its depth test is off here.)"""
    from dynamics import state as contract
    monkeypatch.setattr(contract, "SUSPECT_DEPTH", float("inf"))
    sims = [Simulator(mantis, backend=name, batch=B, frame=H, substep=H) for name in ("native", "torch")]
    state, targets = random_states(mantis, sims[0], rng, B)
    state["base_force"].zero_()
    for sim in sims:
        sim.load_state_dict(state)
        sim.step(torch.as_tensor(targets) if sim.physics.takes_tensors else targets)
    a, b = (sim.state_dict() for sim in sims)
    assert sims[0].refined_frames.tolist() == [0] * B
    assert (a["last_force"][..., 2] > 0).any(-1).sum() >= B // 2   # most robots touch the ground
    for key in ("q", "v", "last_force", "anchor"):
        close(a[key], b[key], rtol=1e-12)
    assert torch.equal(a["touching"], b["touching"])
