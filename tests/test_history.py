"""scope.PoseHistory against a hand-computed sequence of readings (method section 2)."""

import io

import numpy as np
import pytest
import torch

import scope

# Two legs of two joints, history of 3 frames. Readings of trial 0 at uneven times.
TIMES = [0.0, 0.1, 0.3, 0.4]
POSITIONS = [[1.0, 2.0, 3.0, 4.0], [1.5, 2.0, 2.0, 4.5], [2.5, 3.0, 2.0, 4.5], [2.5, 1.0, 4.0, 5.0]]
# By hand, v = dp / dt and a = dv / dt (first reading v = a = 0):
#   reading 1, dt 0.1: dp (0.5, 0, -1, 0.5) -> v (5, 0, -10, 5);   a = v / 0.1 = (50, 0, -100, 50)
#   reading 2, dt 0.2: dp (1, 1, 0, 0)      -> v (5, 5, 0, 0);     dv (0, 5, 10, -5) -> a (0, 25, 50, -25)
#   reading 3, dt 0.1: dp (0, -2, 2, 0.5)   -> v (0, -20, 20, 5);  dv (-5, -25, 20, 5) -> a (-50, -250, 200, 50)
VELOCITIES = [[0, 0, 0, 0], [5, 0, -10, 5], [5, 5, 0, 0], [0, -20, 20, 5]]
ACCELERATIONS = [[0, 0, 0, 0], [50, 0, -100, 50], [0, 25, 50, -25], [-50, -250, 200, 50]]


def _frame(r, p_scale=1.0, a_scale=1.0):
    """Frame of reading r, rows per leg [p_j0 v_j0 a_j0 p_j1 v_j1 a_j1], written out."""
    p = np.array(POSITIONS[r]) * p_scale
    v = np.array(VELOCITIES[r], dtype=float)
    a = np.array(ACCELERATIONS[r], dtype=float) * a_scale
    return np.array([[p[0], v[0], a[0], p[1], v[1], a[1]], [p[2], v[2], a[2], p[3], v[3], a[3]]])


def _filled_history():
    # Trial 1 reads twice the positions at times 1 + 2 t: v is the same, a is half.
    history = scope.PoseHistory(batch=2, legs=2, joints_per_leg=2, length=3)
    for r, t in enumerate(TIMES):
        positions = torch.tensor([POSITIONS[r], [2 * p for p in POSITIONS[r]]], dtype=torch.float64)
        history.push(positions, torch.tensor([t, 1.0 + 2.0 * t], dtype=torch.float64))
        yield r, history


def test_frames_hold_positions_velocities_accelerations_newest_first():
    for r, history in _filled_history():
        m = history.matrix().numpy()
        assert m.shape == (2, 2, 18)
        for slot in range(3):  # slot 0 = newest
            columns = slice(6 * slot, 6 * slot + 6)
            if r - slot < 0:
                assert (m[:, :, columns] == 0).all(), f"slot {slot} not yet filled after reading {r}"
                continue
            np.testing.assert_allclose(m[0, :, columns], _frame(r - slot), rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(m[1, :, columns], _frame(r - slot, 2.0, 0.5), rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(history.newest().numpy(), m[:, :, :6])


def test_a_float_time_serves_the_whole_batch():
    history = scope.PoseHistory(batch=3, legs=2, joints_per_leg=2, length=3)
    for r, t in enumerate(TIMES):
        history.push(torch.tensor([POSITIONS[r]] * 3, dtype=torch.float64), t)
    for b in range(3):
        np.testing.assert_allclose(history.newest()[b].numpy(), _frame(3), rtol=1e-12, atol=1e-9)


def test_shapes_are_generic_in_legs_and_joints():
    history = scope.PoseHistory(batch=5, legs=4, joints_per_leg=3, length=50, dtype=torch.float32)
    history.push(torch.zeros(5, 12), 0.0)
    assert history.newest().shape == (5, 4, 9)
    assert history.matrix().shape == (5, 4, 450) and history.matrix().dtype == torch.float32
    with pytest.raises(ValueError, match=r"\(5, 12\)"):
        history.push(torch.zeros(5, 18), 0.032)


def test_float32_history_keeps_time_in_float64():
    # At t = 1000 s a float32 clock would round the 32 ms step by ~2e-5 s (a 6e-4 error in v).
    history = scope.PoseHistory(batch=1, legs=1, joints_per_leg=1, length=2, dtype=torch.float32)
    history.push(torch.tensor([[0.0]]), 1000.0)
    history.push(torch.tensor([[0.032]]), 1000.032)
    assert abs(history.newest()[0, 0, 1].item() - 1.0) < 1e-6


def test_later_changes_to_the_caller_buffers_do_not_leak_in():
    history = scope.PoseHistory(batch=1, legs=1, joints_per_leg=1, length=2)
    positions, time = torch.tensor([[1.0]], dtype=torch.float64), torch.tensor([0.0], dtype=torch.float64)
    history.push(positions, time)
    positions += 1.0  # a simulator that updates its buffers in place
    time += 0.5
    history.push(positions, time)
    np.testing.assert_allclose(history.newest()[0, 0].numpy(), [2.0, 2.0, 4.0])


def test_state_round_trips_exactly_through_torch_save():
    history = scope.PoseHistory(batch=2, legs=2, joints_per_leg=2, length=3)
    for r in range(2):
        history.push(torch.tensor([POSITIONS[r]] * 2, dtype=torch.float64), TIMES[r])
    state = history.state_dict()
    saved = state["frames"].clone()
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    restored = scope.PoseHistory(batch=2, legs=2, joints_per_leg=2, length=3)
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    for r in range(2, 4):  # both go on identically: same velocities, accelerations and slots
        for h in (history, restored):
            h.push(torch.tensor([POSITIONS[r]] * 2, dtype=torch.float64), TIMES[r])
        assert torch.equal(history.matrix(), restored.matrix())
    assert torch.equal(state["frames"], saved), "a state_dict must not change when the history goes on"
    np.testing.assert_allclose(restored.newest()[0].numpy(), _frame(3), rtol=1e-12, atol=1e-9)


def test_loading_a_state_of_another_shape_raises():
    state = scope.PoseHistory(batch=2, legs=6, joints_per_leg=3, length=50).state_dict()
    with pytest.raises(ValueError, match="frames"):
        scope.PoseHistory(batch=2, legs=4, joints_per_leg=3, length=50).load_state_dict(state)
    with pytest.raises(ValueError, match="head"):
        scope.PoseHistory(batch=2, legs=6, joints_per_leg=3, length=50).load_state_dict(
            {k: v for k, v in state.items() if k != "head"}
        )
