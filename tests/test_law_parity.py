"""The native laws (the C++ functions each substep calls) against the torch twin's, law by law,
on random inputs that visit every branch: spheres above and in the ground, pushing and not,
new and old contacts; servos saturated and not; joints inside and past both stops; end torques
inside and at their limits; points sticking and slipping, normal forces pushing and released. Then one whole substep from random states. float64 throughout;
the laws are the same arithmetic, so they agree to rounding (1e-12 relative). The whole-substep
test builds both Simulators directly: it compares the backends on one substep, not a trial's
physics."""
import numpy as np
import pytest
import torch

from dynamics import ContactParams, Simulator
from dynamics import native_backend as native
from dynamics import torch_contact as twin
from dynamics import torch_servo as twin_servo
from dynamics.servo import ServoParams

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


def test_one_substep_from_random_states(mantis, rng, monkeypatch):
    """Feet in the ground or lifted, moving, joints near and past their stops, far targets:
    one 16 ms substep (the frame is one substep) in both backends. (Feet pressed 2 cm in
    would have the runaway guard redo the frame: its depth test is off here.)"""
    from dynamics import state as contract
    monkeypatch.setattr(contract, "SUSPECT_DEPTH", float("inf"))
    B = 16
    sims = [Simulator(mantis, backend=name, batch=B, frame=H, substep=H) for name in ("native", "torch")]
    state = sims[0].state_dict()
    q = state["q"].numpy().copy()
    q[:, 2] -= rng.uniform(-0.01, 0.02, B)                  # feet lifted or pressed in
    joints = q[:, mantis.q_index] + rng.normal(0, 0.05, (B, mantis.n_joints))
    q[:, mantis.q_index] = np.clip(joints, mantis.lower - 0.02, mantis.upper + 0.02)
    v = rng.normal(0, 0.3, state["v"].shape)
    v[:, 6:] = rng.normal(0, 3, (B, mantis.n_joints))
    state["q"], state["v"] = torch.as_tensor(q), torch.as_tensor(v)
    targets = rng.uniform(mantis.lower, mantis.upper, (B, mantis.n_joints))
    for sim in sims:
        sim.load_state_dict(state)
        sim.step(torch.as_tensor(targets) if sim.physics.takes_tensors else targets)
    a, b = (sim.state_dict() for sim in sims)
    assert sims[0].refined_frames.tolist() == [0] * B
    assert (a["last_force"][..., 2] > 0).any(-1).sum() >= B // 2   # most robots touch the ground
    for key in ("q", "v", "last_force", "anchor"):
        close(a[key], b[key], rtol=1e-12)
    assert torch.equal(a["touching"], b["touching"])
