"""Policy heads against their formulas (docs/method.md), computed in numpy (method sections 3 and 8)."""

import numpy as np
import pytest
import torch

import scope

RNG = np.random.default_rng(0)
B, LEGS, JPL, LENGTH = 3, 6, 3, 50
N_OUT = 3 * LEGS * JPL  # 54 gait parameters
F = 3 * JPL  # features per leg and frame


def _as_gait(o):
    """o (B, 3 n) -> (B, n, 3) with gait[:, j // 3, j % 3] = o[:, j], written as a loop."""
    gait = np.zeros((o.shape[0], o.shape[1] // 3, 3))
    for j in range(o.shape[1]):
        gait[:, j // 3, j % 3] = o[:, j]
    return gait


def _run(head, features, genome):
    assert genome.shape[-1] == head.genome_size
    out = head(torch.from_numpy(features), torch.from_numpy(genome))
    assert out.shape == (features.shape[0], head.n_joints, 3)
    return out.numpy()


@pytest.mark.parametrize("order, flatten", [("row", "C"), ("col", "F")])
def test_elementwise_is_w_times_vec_plus_b(order, flatten):
    c = RNG.normal(size=(B, 6, 9))
    genome = RNG.normal(size=(B, 108))
    w, b = genome[:, :54], genome[:, 54:]
    o = np.stack([w[i] * c[i].flatten(order=flatten) + b[i] for i in range(B)])
    head = scope.Elementwise(54, 18, order=order)
    assert head.genome_size == 108
    np.testing.assert_allclose(_run(head, c, genome), _as_gait(o), rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("order, flatten", [("row", "C"), ("col", "F")])
def test_dense_is_W_vec_plus_b(order, flatten):
    c = RNG.normal(size=(B, 4, 5))
    head = scope.Dense(20, 18, order=order)
    assert head.genome_size == 54 * 20 + 54
    genome = RNG.normal(size=(B, head.genome_size))
    o = np.stack([genome[i, :1080].reshape(54, 20) @ c[i].flatten(order=flatten) + genome[i, 1080:] for i in range(B)])
    np.testing.assert_allclose(_run(head, c, genome), _as_gait(o), rtol=1e-12, atol=1e-12)


def test_first_outputs_reads_the_first_3n_of_the_row_major_affine():
    m = RNG.normal(size=(B, LEGS, F * LENGTH))
    head = scope.FirstOutputs(LEGS, JPL, LENGTH)
    assert head.genome_size == 5400
    genome = RNG.normal(size=(B, 5400))
    o = np.stack([(genome[i, :2700] * m[i].flatten() + genome[i, 2700:])[:N_OUT] for i in range(B)])
    np.testing.assert_allclose(_run(head, m, genome), _as_gait(o), rtol=1e-14, atol=1e-14)


def test_first_outputs_sees_only_the_first_leg_six_newest_frames():
    # method section 3: with 6 legs and 50 frames, leg 0's six newest frames drive all 18 motors.
    m = RNG.normal(size=(B, LEGS, F * LENGTH))
    genome = RNG.normal(size=(B, 5400))
    head = scope.FirstOutputs(LEGS, JPL, LENGTH)
    other = m.copy()
    other[:, 1:] = RNG.normal(size=other[:, 1:].shape)
    other[:, 0, 6 * F:] = 0.0
    unused = genome.copy()
    unused[:, 54:2700] = 0.0
    unused[:, 2754:] = 0.0
    np.testing.assert_array_equal(_run(head, other, unused), _run(head, m, genome))


def test_sum_over_frames_sums_each_feature_over_the_frames():
    legs, jpl, length = 2, 2, 3
    f = 3 * jpl
    m = RNG.normal(size=(B, legs, f * length))
    head = scope.SumOverFrames(legs, jpl, length)
    assert head.genome_size == 2 * 3 * legs * jpl * length
    genome = RNG.normal(size=(B, head.genome_size))
    half = head.genome_size // 2
    o = np.zeros((B, 3 * legs * jpl))
    for i in range(B):
        for j in range(3 * legs * jpl):  # output j: leg j // f, column j % f of every frame
            for t in range(length):
                k = (j // f) * f * length + t * f + j % f  # its row-major index in vec(M_hat)
                o[i, j] += genome[i, k] * m[i, j // f, t * f + j % f] + genome[i, half + k]
    np.testing.assert_allclose(_run(head, m, genome), _as_gait(o), rtol=1e-12, atol=1e-12)


def test_current_uses_the_newest_frame_only():
    m = RNG.normal(size=(B, LEGS, F * LENGTH))
    head = scope.Current(LEGS, JPL)
    assert head.genome_size == 108
    genome = RNG.normal(size=(B, 108))
    o = np.stack([genome[i, :54] * m[i, :, :F].flatten() + genome[i, 54:] for i in range(B)])
    np.testing.assert_allclose(_run(head, m, genome), _as_gait(o), rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(_run(head, np.ascontiguousarray(m[:, :, :F]), genome), _run(head, m, genome))


def test_heads_are_differentiable_in_the_genome():
    c = torch.from_numpy(RNG.normal(size=(B, 6, 9)))
    genome = torch.from_numpy(RNG.normal(size=(B, 108))).requires_grad_()
    scope.Elementwise(54, 18)(c, genome).sum().backward()
    # d sum(o) / d w = vec(C'), d sum(o) / d b = 1
    np.testing.assert_array_equal(genome.grad[:, :54].numpy(), c.flatten(1).numpy())
    np.testing.assert_array_equal(genome.grad[:, 54:].numpy(), np.ones((B, 54)))


def test_dtypes_promote_and_broadcast_over_leading_dims():
    c = torch.randn(2, 3, 6, 9, dtype=torch.float32)
    genome = torch.randn(2, 3, 2970, dtype=torch.float64)
    out = scope.Dense(54, 18)(c, genome)
    assert out.shape == (2, 3, 18, 3) and out.dtype == torch.float64


def test_elementwise_with_the_wrong_feature_count_says_what_fits():
    with pytest.raises(ValueError) as error:
        scope.Elementwise(48, 18)
    message = str(error.value)
    assert "54" in message and "6x9" in message and "Dense" in message


@pytest.mark.parametrize("head, features, genes", [
    (scope.Elementwise(54, 18), (2, 6, 9), 107),
    (scope.Elementwise(54, 18), (2, 6, 8), 108),
    (scope.FirstOutputs(6, 3, 50), (2, 6, 441), 5400),
    (scope.SumOverFrames(6, 3, 50), (2, 5, 450), 5400),
    (scope.Current(6, 3), (2, 6, 10), 108),
])
def test_shape_mismatches_raise(head, features, genes):
    with pytest.raises(ValueError):
        head(torch.zeros(features, dtype=torch.float64), torch.zeros(2, genes, dtype=torch.float64))


def test_bad_order_raises():
    with pytest.raises(ValueError, match="'diagonal'"):
        scope.Elementwise(54, 18, order="diagonal")


@pytest.mark.parametrize("arm", ["scope-6x9", "scope-3x18-p50", "scope-6x18-dense", "scope-2x27-p90-dense",
                                 "first54", "sum", "current"])
@pytest.mark.parametrize("batch", [3, 10, 32])
def test_a_robots_gait_does_not_depend_on_its_batch(arm, batch):
    """Bit for bit: a trial's log must not depend on how many trials share its batch (a dense
    head written as a batched matmul differed in the last bit between batch 1 and 10, and the
    chaotic trial then went elsewhere)."""
    from scope.arms import build_policy

    policy = build_policy(arm, 6, 3, 50, "row")
    generator = torch.Generator().manual_seed(batch)
    genomes = torch.rand(batch, policy.genome_size, generator=generator, dtype=torch.float64) * 2 - 1
    history = torch.randn(batch, 6, 450, generator=generator, dtype=torch.float64)
    together = policy(history, genomes)
    alone = torch.cat([policy(history[i:i + 1], genomes[i:i + 1]) for i in range(batch)])
    assert torch.equal(together, alone)
