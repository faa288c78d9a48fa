"""scope.parse_arm and scope.build_policy: names, genome sizes, end-to-end outputs, errors."""

import numpy as np
import pytest
import scipy.fft
import torch

import scope


@pytest.mark.parametrize("name, kind, keep, sparsity, dense", [
    ("scope-6x9", "scope", (6, 9), 0.0, False),
    ("scope-6x9-p50", "scope", (6, 9), 50.0, False),
    ("scope-3x18-dense", "scope", (3, 18), 0.0, True),
    ("scope-6x9-p12.5-dense", "scope", (6, 9), 12.5, True),
    ("first54", "first54", None, 0.0, False),
    ("sum", "sum", None, 0.0, False),
    ("current", "current", None, 0.0, False),
])
def test_parse_arm(name, kind, keep, sparsity, dense):
    assert scope.parse_arm(name) == scope.Arm(name, kind, keep, sparsity, dense)


@pytest.mark.parametrize("name", ["scopes", "scope-p50", "scope-6x9-p100", "scope-6x9-dense-p50", "scope-0x9", "Scope-6x9", "first18"])
def test_bad_arm_names_raise_listing_the_valid_forms(name):
    with pytest.raises(ValueError) as error:
        scope.parse_arm(name)
    assert repr(name) in str(error.value) and "scope-K1xK2-pP" in str(error.value) and "first54" in str(error.value)


@pytest.mark.parametrize("legs, joints_per_leg, named", [(6, 3, "scope-6x9"), (4, 3, "scope-4x9"), (4, 2, "scope-4x6")])
def test_the_arm_scope_is_each_robots_default_keep(legs, joints_per_leg, named):
    """`scope` names one arm across bodies: on each robot it is the keep of a row per leg with all
    of the leg's features, the same genome and the same gait as that keep named."""
    assert scope.parse_arm("scope") == scope.Arm("scope", "scope")
    ours, theirs = (scope.build_policy(a, legs, joints_per_leg) for a in ("scope", named))
    assert ours.genome_size == theirs.genome_size and ours.arm == "scope"
    history = torch.randn(3, legs, 3 * joints_per_leg * 50, dtype=torch.float64)
    genome = torch.randn(3, ours.genome_size, dtype=torch.float64)
    assert torch.equal(ours(history, genome), theirs(history, genome))


@pytest.mark.parametrize("arm, genes", [
    ("scope-6x9", 108), ("scope-6x9-p50", 108), ("scope-6x9-dense", 54 * 55), ("scope-2x5-dense", 54 * 11),
    ("first54", 5400), ("sum", 5400), ("current", 108),
])
def test_genome_sizes_for_the_hexapod(arm, genes):
    policy = scope.build_policy(arm, legs=6, joints_per_leg=3)
    assert policy.genome_size == genes and policy.arm == arm
    out = policy(torch.randn(2, 6, 450, dtype=torch.float64), torch.randn(2, genes, dtype=torch.float64))
    assert out.shape == (2, 18, 3)


@pytest.mark.parametrize("order, flatten", [("row", "C"), ("col", "F")])
def test_scope_arm_end_to_end_matches_numpy(order, flatten):
    rng = np.random.default_rng(0)
    m = rng.normal(size=(4, 6, 450))
    genome = rng.normal(size=(4, 108))
    kept = scipy.fft.dctn(m, type=2, norm="ortho", axes=(-2, -1))[:, :6, :9]
    o = np.stack([genome[i, :54] * kept[i].flatten(order=flatten) + genome[i, 54:] for i in range(4)])
    out = scope.build_policy("scope-6x9", 6, 3, order=order)(torch.from_numpy(m), torch.from_numpy(genome))
    np.testing.assert_allclose(out.numpy(), o.reshape(4, 18, 3), rtol=0, atol=1e-12 * np.abs(m).max())


def test_sparse_arm_leaves_the_bias_alone_where_a_coefficient_was_zeroed():
    # 50th percentile of 54 distinct magnitudes: 27 coefficients are zero, their outputs are b.
    torch.manual_seed(0)
    genome = torch.randn(3, 108, dtype=torch.float64)
    out = scope.build_policy("scope-6x9-p50", 6, 3)(torch.randn(3, 6, 450, dtype=torch.float64), genome)
    assert ((out.flatten(1) == genome[:, 54:]).sum(1) == 27).all()


def test_a_four_legged_robot():
    policy = scope.build_policy("scope-4x9", legs=4, joints_per_leg=3, history_length=10)
    assert policy.genome_size == 72
    assert policy(torch.randn(5, 4, 90), torch.randn(5, 72)).shape == (5, 12, 3)
    assert scope.build_policy("first54", 4, 3, 10).genome_size == 2 * 4 * 90
    with pytest.raises(ValueError, match="4x9"):
        scope.build_policy("scope-6x9", legs=4, joints_per_leg=3)


def test_keep_larger_than_the_history_fails_at_build_time_saying_what_fits():
    with pytest.raises(ValueError) as error:
        scope.build_policy("scope-7x9", legs=6, joints_per_leg=3)
    message = str(error.value)
    assert "7x9" in message and "(6, 450)" in message
    assert "1x54, 2x27, 3x18, 6x9" in message and "-dense" in message


def test_elementwise_feature_count_mismatch_fails_at_build_time_suggesting_dense():
    with pytest.raises(ValueError) as error:
        scope.build_policy("scope-6x8", legs=6, joints_per_leg=3)
    assert "6x9" in str(error.value) and "'scope-6x8-dense'" in str(error.value)
    assert scope.build_policy("scope-6x8-dense", legs=6, joints_per_leg=3).genome_size == 54 * 49


def test_wrong_history_or_order_raises():
    policy = scope.build_policy("sum", 6, 3)
    with pytest.raises(ValueError, match=r"\(6, 450\)"):
        policy(torch.zeros(1, 6, 441), torch.zeros(1, 5400))
    with pytest.raises(ValueError, match="'rows'"):
        scope.build_policy("scope-6x9", 6, 3, order="rows")
