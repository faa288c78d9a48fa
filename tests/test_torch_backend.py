"""The torch backend held against Pinocchio and the native backend, state by state, and its gradients
against finite differences. Simulators are built directly, both backends on the same parameters:
these compare the backends, not a trial's physics (TrialConfig.simulator)."""
import numpy as np
import pinocchio as pin
import pytest
import torch

import dynamics
from dynamics.validation import SwitchCounter, jacobian_against_differences, standing_start, walk_positions
from dynamics import torch_rigid_body as rb
from dynamics.torch_backend import PhysicsState, TorchBackend

FRAMES_PER_SECOND = 1 / dynamics.FRAME


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """These batches are small: a second intra-op thread only adds synchronisation, and on a
    busy machine it made the module several times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def random_states(robot, n, seed=0):
    """n configurations (unit quaternions, joints over twice their range), velocities, torques."""
    rng = np.random.default_rng(seed)
    model = robot.model
    q = np.tile(pin.neutral(model), (n, 1))
    q[:, :3] = rng.normal(size=(n, 3))
    quat = rng.normal(size=(n, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    middle, half = robot.middle_configuration(), robot.upper - robot.lower
    q[:, robot.q_index] = middle + rng.uniform(-1, 1, (n, robot.n_joints)) * half
    v = rng.normal(size=(n, model.nv)) * 2
    tau = rng.normal(size=(n, model.nv)) * 50
    return q, v, tau


def backend(robot, batch=1, dtype=torch.float64):
    return TorchBackend(robot, batch, dynamics.ContactParams(), dynamics.ServoParams(), 0.016, dtype=dtype)


def relative(a, b):
    """Normwise relative difference per row."""
    return np.linalg.norm(a - b, axis=-1) / np.linalg.norm(b, axis=-1)


# --- rigid-body algorithms ----------------------------------------------------------------

def test_accelerations_match_pinocchio_aba(legged):
    q, v, tau = random_states(legged, 100)
    ours = backend(legged).accelerations(q, v, tau).numpy()
    data = legged.model.createData()
    theirs = np.stack([pin.aba(legged.model, data, *state) for state in zip(q, v, tau)])
    assert relative(ours, theirs).max() < 1e-8


def test_mass_matrix_bias_and_feet_match_pinocchio(legged):
    model, data = legged.model, legged.model.createData()
    q, v, _ = random_states(legged, 20, seed=1)
    tree = rb.RigidBodyTree(model, legged.foot_frames)
    kin = rb.kinematics(tree, torch.as_tensor(q), torch.as_tensor(v))
    M, nle = (x.numpy() for x in rb.mass_matrix_and_bias(tree, kin))
    pos, vel, jac = (x.numpy() for x in rb.foot_kinematics(tree, kin))
    for b in range(len(q)):
        M_ref = pin.crba(model, data, q[b])
        np.testing.assert_allclose(M[b], M_ref, rtol=0, atol=1e-12 * np.abs(M_ref).max())
        nle_ref = pin.nonLinearEffects(model, data, q[b], v[b])
        np.testing.assert_allclose(nle[b], nle_ref, rtol=0, atol=1e-12 * np.abs(nle_ref).max())
        pin.computeJointJacobians(model, data, q[b])
        pin.updateFramePlacements(model, data)
        for f, frame in enumerate(legged.foot_frames):
            J = pin.getFrameJacobian(model, data, frame, pin.LOCAL_WORLD_ALIGNED)[:3]
            np.testing.assert_allclose(jac[b, f], J, atol=1e-12)
            np.testing.assert_allclose(vel[b, f], J @ v[b], atol=1e-12)
            np.testing.assert_allclose(pos[b, f], data.oMf[frame].translation, atol=1e-12)


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1e-4, 1e-2, 1.0, 3.0])   # both Taylor branches
def test_integrate_matches_pinocchio(mantis, scale):
    q, v, _ = random_states(mantis, 50, seed=2)
    dv = v * scale
    ours = rb.integrate(torch.as_tensor(q), torch.as_tensor(dv)).numpy()
    theirs = np.stack([pin.integrate(mantis.model, *pair) for pair in zip(q, dv)])
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-14 * max(1.0, scale))


def test_accelerations_of_a_deeper_tree():
    """Pinocchio's random humanoid: a free flyer and chains of RX/RY/RZ joints of uneven depth."""
    model = pin.buildSampleModelHumanoidRandom()
    data = model.createData()
    rng = np.random.default_rng(4)
    q = np.stack([pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq)) for _ in range(20)])
    v, tau = rng.normal(size=(2, 20, model.nv))
    ours = rb.accelerations(rb.RigidBodyTree(model, []), *(torch.as_tensor(x) for x in (q, v, tau))).numpy()
    theirs = np.stack([pin.aba(model, data, *state) for state in zip(q, v, tau)])
    assert relative(ours, theirs).max() < 1e-8


def test_unsupported_joint_is_refused():
    model = pin.Model()
    base = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    model.addJoint(base, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(ValueError, match="revolute joints only"):
        rb.RigidBodyTree(model, [])


# --- whole-robot trajectories against the native backend ----------------------------------

def tripod_run(robot, seconds, **kwargs):
    """Base positions (frames, 3) of a tripod walk through the Simulator facade."""
    sim = dynamics.Simulator(robot, substep=0.016, **kwargs)
    cpg = dynamics.PatternGenerator(robot)
    gait = torch.as_tensor(dynamics.tripod_gait(robot))[None]
    path = []
    for _ in range(round(seconds * FRAMES_PER_SECOND)):
        sim.step(cpg(gait, sim.time, sim.joint_positions()))
        path.append(sim.base_pose()[0, :3].double().numpy())
    return np.array(path)


@pytest.fixture(scope="module")
def reference_walk(mantis):
    return tripod_run(mantis, 15.04, backend="native")


def test_tripod_trajectory_float64_matches_native(mantis, reference_walk):
    path = tripod_run(mantis, 2.0, backend="torch")
    assert np.abs(path - reference_walk[:len(path)]).max() < 1e-6


@pytest.mark.slow
def test_tripod_trajectory_float32_matches_native(mantis, reference_walk):
    path = tripod_run(mantis, 2.0, backend="torch", dtype=torch.float32)
    assert np.abs(path - reference_walk[:len(path)]).max() < 1e-3


@pytest.mark.slow
def test_walking_distance_float32_matches_native(mantis, reference_walk):
    """15 s (one evaluation, 470 frames) in float32: the distance walked within 1 %."""
    path = tripod_run(mantis, 15.04, backend="torch", dtype=torch.float32)
    distance = lambda p: np.linalg.norm(p[-1, :2] - p[0, :2])
    assert distance(reference_walk) > 5.0                       # it really walks
    assert abs(distance(path) / distance(reference_walk) - 1) < 0.01


def test_base_force_matches_native(mantis):
    """A sideways push on the base through Simulator.apply_base_force, with the project's
    softer contact and servo, under which 800 N moves the robot by millimetres."""
    paths = []
    for name in ("native", "torch"):
        sim = dynamics.Simulator(mantis, backend=name, substep=0.016, contact=dynamics.ContactParams(),
                                 servo=dynamics.ServoParams())
        sim.apply_base_force([0.0, 800.0, 0.0])
        path = []
        for _ in range(16):
            sim.step(mantis.middle_configuration())
            path.append(sim.base_pose()[0, :3].double().numpy())
        paths.append(np.array(path))
    assert paths[0][-1, 1] - paths[0][0, 1] > 1e-3              # the push moves the robot
    np.testing.assert_allclose(paths[1], paths[0], rtol=0, atol=1e-9)


def test_batch_equals_each_robot_alone(mantis):
    cpg = dynamics.PatternGenerator(mantis)
    gaits = torch.as_tensor(dynamics.tripod_gait(mantis))[None] * torch.tensor([1.0, 0.7, 1.3])[:, None, None]

    def run(gait):
        sim = dynamics.Simulator(mantis, backend="torch", batch=len(gait), substep=0.016)
        for _ in range(16):
            sim.step(cpg(gait, sim.time, sim.joint_positions()))
        return torch.cat([sim.state.q, sim.state.v], 1)

    together = run(gaits)
    assert (together[0] - together[1]).abs().max() > 1e-3       # different targets, different results
    # Not bitwise: kernels round differently for other batch sizes, and the stiff contact
    # grows that to about 3e-12 in 0.5 s (measured); any coupling of robots would be O(1).
    for b in range(len(gaits)):
        torch.testing.assert_close(together[b], run(gaits[b:b + 1])[0], rtol=0, atol=1e-9)


def test_state_round_trip_and_detached_copies(mantis):
    sim = dynamics.Simulator(mantis, backend="torch", batch=2, substep=0.016)
    targets = torch.as_tensor(mantis.middle_configuration()).expand(2, -1) + 0.05
    sim.step(targets)
    saved = sim.state_dict()                       # the facade loads it back through numpy
    assert all(not x.requires_grad for x in saved.values()) and saved["touching"].dtype == torch.bool
    kept = saved["q"].clone()
    saved["q"][:] = 0.0                                          # a copy: the simulator keeps its own
    assert sim.state.q.abs().max() > 0
    saved["q"] = kept

    def three_frames():
        for _ in range(3):
            sim.step(targets)
        return sim.state.q.clone()

    first = three_frames()
    sim.load_state_dict(saved)
    assert torch.equal(three_frames(), first)


# --- gradients -------------------------------------------------------------------------------

def test_line_search_finds_the_root_of_the_slope():
    """The Newton step's length: on slopes linear with a kink (as phi's are, piecewise), the root
    in (0, 1) within SECANT_SLACK of the slope's rise; 1 where the slope at 1 is still < 0; 0
    where the slope at 0 is not negative."""
    from dynamics.state import SECANT_SLACK
    from dynamics.torch_backend import _line_search
    start = torch.tensor([-1.0, -2.0, -0.5, -20.0, 1.0], dtype=torch.float64)
    kink = torch.tensor([0.1, 0.5, 0.9, 0.3, 0.3], dtype=torch.float64)
    slope_along = lambda alphas: start[:, None] + alphas + 9.0 * (alphas - kink[:, None]).clamp_min(0.0)
    # roots: -1 + 10 t - 0.9 = 0; -2 + 10 t - 4.5 = 0; -0.5 + t = 0 (before its kink)
    expected = torch.tensor([0.19, 0.65, 0.5, 1.0, 0.0], dtype=torch.float64)
    alpha = _line_search(start, slope_along)
    rise = slope_along(torch.ones(5, 1, dtype=torch.float64))[:, 0] - start
    assert (slope_along(alpha[:, None])[:3, 0].abs() <= SECANT_SLACK * rise[:3]).all()
    torch.testing.assert_close(alpha, expected, rtol=0, atol=1e-9)


@pytest.fixture(scope="module")
def standing(mantis):
    """The Mantis after 1 s standing at mid-range (all feet down, settled), and a gait that
    bobs its body without lifting a foot."""
    start, gait = standing_start(mantis)
    assert start[0]["touching"][:, :len(mantis.foot_frames)].all()     # the feet (body points follow)
    return start, gait


@pytest.mark.slow
def test_gradcheck_one_frame(mantis, standing):
    """One frame (two substeps, all active-set passes) from a standing state nudged into
    motion; gradients with respect to targets, q and v."""
    (state, _), _ = standing
    be = backend(mantis, batch=2)
    rng = np.random.default_rng(3)
    q = state["q"].expand(2, -1).clone()
    q[:, mantis.q_index] += torch.as_tensor(rng.normal(size=(2, mantis.n_joints)) * 0.02)
    v = torch.as_tensor(rng.normal(size=(2, mantis.model.nv)) * 0.05)
    targets = torch.as_tensor(mantis.middle_configuration() + rng.normal(size=(2, mantis.n_joints)) * 0.05)
    rest = [state[k].expand(2, *state[k].shape[1:]) for k in ("anchor", "touching", "last_force")]

    def frame(targets, q, v):
        out = be.frame(PhysicsState(q, v, *rest), targets, torch.zeros(2, 3, dtype=torch.float64), 2)
        return out.q, out.v, out.last_force

    inputs = [x.clone().requires_grad_(True) for x in (targets, q, v)]
    assert torch.autograd.gradcheck(frame, inputs)             # eps 1e-6, atol 1e-5, rtol 1e-3


@pytest.mark.slow
def test_standing_gradient_matches_finite_differences(mantis, standing):
    """Standing while the femur targets move, no contact switching: d(base position after
    1 s)/d(gait parameters, i.e. the targets) and d/d(initial state) by autograd agree with
    central differences to 1e-4 relative (measured: 6e-11 and 1e-7). The stance pulls the
    body back, so the initial state matters little after 1 s (~1e-5 m per unit): its
    differences take a larger step, still far from any contact switch."""
    start, gait = standing
    touching = []
    walk_positions(mantis, gait[None], 1.0, start, lambda state: touching.append(bool(state.touching[:, :len(mantis.foot_frames)].all())))
    assert all(touching)                                       # the premise: no switch
    [row] = jacobian_against_differences(lambda g: walk_positions(mantis, g, 1.0, start), gait, [1e-5])
    assert row["fd_norm"] > 0.1 and row["relative_error"] < 1e-4

    # initial state: base height, a joint angle (0.1 mm, 0.1 mrad), base forward speed, a joint speed
    (state, time), pick_q, pick_v = start, [2, int(mantis.q_index[1])], [0, int(mantis.v_index[1])]

    def from_state(x):                                          # x: (P, 4) perturbations
        q, v = (state[k].expand(len(x), -1).clone() for k in ("q", "v"))
        q[:, pick_q] = q[:, pick_q] + x[:, :2]
        v[:, pick_v] = v[:, pick_v] + x[:, 2:]
        return walk_positions(mantis, gait.expand(len(x), -1, -1), 1.0, (dict(state, q=q, v=v), time))

    [row] = jacobian_against_differences(from_state, torch.zeros(4, dtype=torch.float64), [1e-4])
    assert row["fd_norm"] > 1e-6 and row["relative_error"] < 1e-4


@pytest.mark.slow
def test_walking_gradient_is_the_derivative_of_the_discrete_map(mantis):
    """Across contact switches autograd differentiates the map with every switch held at its
    substep: central differences small enough not to move a switch agree with it (1e-7
    relative measured over 0.5 s with the old sticky ground; over 1 s now, as the unilateral
    feet first touch down again after 0.5 s), while larger steps move switches and disagree
    (`python -m benchmarks.speed.torch_throughput --gradients`: 7 % at eps 1e-3 over 0.5 s,
    about 100 % at eps 1e-4 over 2 s)."""
    gait, counter = torch.as_tensor(dynamics.tripod_gait(mantis)), SwitchCounter()
    walk_positions(mantis, gait[None], 1.0, record=counter)
    assert counter.switches >= 3                                # feet lift off and touch down
    [row] = jacobian_against_differences(lambda g: walk_positions(mantis, g, 1.0), gait, [1e-6])
    assert row["relative_error"] < 1e-4


@pytest.mark.slow
def test_compiled_frame_matches_eager(mantis, standing, monkeypatch):
    """torch.compile of one frame without graph breaks (so no host sync or data-dependent
    branch inside); with 3 Newton steps per substep, not 20, of 3 line-search steps, not 12, as
    the compiler unrolls each one (a minute of compiling on this CPU): their number changes
    nothing of the graph's form."""
    import dynamics.torch_backend
    monkeypatch.setattr(dynamics.torch_backend, "NEWTON_ITERATIONS", 3)
    monkeypatch.setattr(dynamics.torch_backend, "LINE_SEARCH", 3)
    (state, _), _ = standing
    be = backend(mantis, batch=4)
    start = PhysicsState(*(state[k].expand(4, *state[k].shape[1:])
                           for k in ("q", "v", "anchor", "touching", "last_force")))
    offsets = torch.linspace(-0.1, 0.1, 4, dtype=torch.float64)[:, None]
    targets = torch.as_tensor(mantis.middle_configuration()) + offsets
    force = torch.zeros(4, 3, dtype=torch.float64)
    compiled = torch.compile(be.frame, fullgraph=True, dynamic=False)
    for ours, eager in zip(compiled(start, targets, force, 2), be.frame(start, targets, force, 2)):
        torch.testing.assert_close(ours, eager, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("backend", ["native", "torch"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("as_tensor", [False, True], ids=["array", "tensor"])
def test_both_backends_refuse_non_finite_targets_and_forces_alike(mantis, backend, bad, as_tensor):
    """The torch backend once stepped NaN targets given as a tensor into non-finite
    joint positions, where the native backend refused them."""
    sim = dynamics.Simulator(mantis, backend=backend, batch=2)
    targets = np.tile(mantis.stance, (2, 1))
    targets[1, 4] = bad
    force = np.zeros((2, 3))
    force[0, 2] = bad
    convert = torch.as_tensor if as_tensor else np.asarray
    before = sim.joint_positions().clone()
    with pytest.raises(ValueError, match=r"^targets contain NaN or infinite values \(robots \[1\]\)$"):
        sim.step(convert(targets))
    with pytest.raises(ValueError, match=r"^base force contain NaN or infinite values \(robots \[0\]\)$"):
        sim.apply_base_force(convert(force))
    with pytest.raises(ValueError, match=r"^targets must have shape \(2, 18\), got \(2, 5\)$"):
        sim.step(convert(targets[:, :5]))
    assert torch.equal(sim.joint_positions(), before) and sim.time == 0.0   # nothing was stepped
    sim.step(convert(np.tile(mantis.stance, (2, 1))))
    assert torch.isfinite(sim.joint_positions()).all() and sim.time > 0


@pytest.fixture(scope="module")
def moving(mantis):
    """Eight Mantis states a few frames after standing at mid-range, joints set moving at up
    to 3 rad/s, with targets around mid-range: feet pressing in and sliding."""
    sim = dynamics.Simulator(mantis, backend="torch", batch=8, substep=0.016)
    for _ in range(4):
        sim.step(mantis.middle_configuration())
    rng = np.random.default_rng(12)
    state = sim.state
    v = state.v.clone()
    v[:, 6:] += torch.as_tensor(rng.uniform(-3, 3, (8, mantis.n_joints)))
    targets = torch.as_tensor(mantis.middle_configuration() + rng.normal(0, 0.2, (8, mantis.n_joints)))
    return PhysicsState(state.q, v, state.anchor, state.touching, state.last_force), targets


def test_solve_gradient_matches_finite_differences(mantis, moving):
    """d(v and the feet's forces after one substep)/d(targets, v, base position and joint
    angles) by autograd, the solve differentiated at its answer by the implicit function
    theorem (ConvexSolve), against central differences (step 1e-6) of the converged solve in
    float64: within 1e-8 relative (measured 1.5e-10 on v, 2.2e-10 on the forces)."""
    start, targets = moving
    start, targets = PhysicsState(*(x[:1] for x in start[:5])), targets[:1]
    be, n, nv, feet = backend(mantis), mantis.n_joints, mantis.model.nv, len(mantis.foot_frames)
    moved = torch.as_tensor([0, 1, 2] + list(mantis.q_index))    # not the quaternion
    force = torch.zeros(1, 3, dtype=torch.float64)

    def run(inputs):   # (N, targets | v | q[moved]) -> v_next, the feet's forces (N, nv + 3 feet)
        rows = len(inputs)
        q = start.q.expand(rows, -1).index_copy(1, moved, inputs[:, n + nv:])
        state = PhysicsState(q, inputs[:, n:n + nv], *(x.expand(rows, *x.shape[1:]) for x in start[2:5]))
        out = be.substep(state, inputs[:, :n], force.expand(rows, -1))
        return torch.cat([out.v, out.last_force[:, :feet].flatten(1)], 1)

    x0 = torch.cat([targets, start.v, start.q[:, moved]], 1)
    assert (run(x0)[0, :nv] - start.v).abs().max() > 0.1      # the solve moves it
    assert (run(x0)[0, nv + 2::3] > 0).sum() >= 3               # on its feet
    ours = torch.autograd.functional.jacobian(run, x0)[0, :, 0]            # (outputs, inputs)
    eps, eye = 1e-6, torch.eye(x0.shape[1], dtype=torch.float64)
    theirs = ((run(x0 + eps * eye) - run(x0 - eps * eye)) / (2 * eps)).T
    assert theirs[:nv, :n].abs().max() > 1.0                  # targets move the joints
    for part in (slice(0, nv), slice(nv, None)):
        error = float((ours[part] - theirs[part]).norm() / theirs[part].norm())
        assert error < 1e-8, error


def test_float32_solve_ends_before_the_last_iteration(mantis, moving, monkeypatch):
    """In float32 every robot's Newton steps come below newton_tolerance(float32) (3.8e-6 m/s)
    or land exactly on their pieces before NEWTON_ITERATIONS (measured: 10 iterations). The
    substep agrees with float64's to float32's rounding, grown by the stiff contact (measured
    2.8e-5 m/s)."""
    from dynamics.state import NEWTON_ITERATIONS
    from dynamics.torch_backend import newton_tolerance
    solves, runs = [], []

    def counting(lhs, rhs):
        solves.append(len(lhs))
        return cholesky_solve(lhs, rhs)

    cholesky_solve = rb.cholesky_solve
    monkeypatch.setattr(rb, "cholesky_solve", counting)
    newton = TorchBackend.newton

    def counted(self, *args):
        solves.clear()
        out = newton(self, *args)
        runs.append(len(solves))
        return out

    monkeypatch.setattr(TorchBackend, "newton", counted)
    assert newton_tolerance(torch.float32) == pytest.approx(3.8e-6, rel=0.01)
    assert newton_tolerance(torch.float64) == 1e-12
    start, targets = moving
    force = torch.zeros(len(targets), 3, dtype=torch.float64)
    ends = []
    for dtype in (torch.float32, torch.float64):
        cast = lambda x: x.to(dtype) if x.dtype.is_floating_point else x
        state = PhysicsState(*(cast(x) for x in start[:5]))
        ends.append(backend(mantis, dtype=dtype).substep(state, cast(targets), cast(force)).v.double())
        if dtype == torch.float32:
            assert runs and max(runs) < NEWTON_ITERATIONS, runs
    assert (ends[0] - ends[1]).abs().max() < 1e-4
