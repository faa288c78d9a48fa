"""scope.SCOPE: truncated DCT and percentile sparsification (method section 3)."""

import numpy as np
import pytest
import scipy.fft
import torch

import scope


def _history(shape, seed=0):
    return np.random.default_rng(seed).normal(size=shape)


def _scipy_kept(x, k1, k2):
    return scipy.fft.dctn(x, type=2, norm="ortho", axes=(-2, -1))[..., :k1, :k2]


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
def test_scope_6x9_is_the_truncated_scipy_dct(dtype, tol):
    x = _history((3, 4, 6, 450))
    out = scope.SCOPE(keep=(6, 9))(torch.from_numpy(x).to(dtype))
    assert out.shape == (3, 4, 6, 9) and out.dtype == dtype
    ref = _scipy_kept(torch.from_numpy(x).to(dtype).double().numpy(), 6, 9)
    assert np.abs(out.double().numpy() - ref).max() <= tol * np.abs(x).max()


def test_keep_equal_to_the_input_is_the_full_transform():
    x = _history((2, 7, 13), seed=1)
    out = scope.SCOPE(keep=(7, 13))(torch.from_numpy(x)).numpy()
    assert np.abs(out - _scipy_kept(x, 7, 13)).max() <= 1e-12 * np.abs(x).max()


@pytest.mark.parametrize("p", [10.0, 33.3, 50.0, 90.0])
def test_sparsity_matches_numpy_percentile_per_sample(p):
    x = _history((5, 6, 450), seed=2)
    x[1] *= 1e3  # very different scales: a shared threshold would zero all of the small samples
    x[3] *= 1e-3
    kept = _scipy_kept(x, 6, 9)
    threshold = np.percentile(np.abs(kept).reshape(5, -1), p, axis=-1)[:, None, None]
    expected = np.where(np.abs(kept) < threshold, 0.0, kept)
    out = scope.SCOPE(keep=(6, 9), sparsity=p)(torch.from_numpy(x)).numpy()
    assert np.abs(out - expected).max() <= 1e-12 * np.abs(x).max()
    # the number zeroed per sample: entries strictly below the percentile, no more, no fewer
    assert ((out == 0).reshape(5, -1).sum(-1) == (np.abs(kept) < threshold).reshape(5, -1).sum(-1)).all()


def test_sparsity_zeroes_exactly_the_coefficients_below_the_percentile():
    # A kept block with magnitudes 1..54 in a known layout; the 50th percentile of 1..54 is
    # 27.5 (linear interpolation), so magnitudes 1..27 go to zero and 28..54 stay.
    rng = np.random.default_rng(3)
    block = (rng.permutation(54) + 1.0).reshape(6, 9) * rng.choice([-1.0, 1.0], size=(6, 9))
    coefficients = np.zeros((6, 450))
    coefficients[:, :9] = block
    coefficients[:, 9:] = rng.normal(size=(6, 441))  # outside the kept block: must not matter
    x = torch.from_numpy(scipy.fft.idctn(coefficients, type=2, norm="ortho"))
    out = scope.SCOPE(keep=(6, 9), sparsity=50)(x).numpy()
    small = np.abs(block) <= 27
    assert small.sum() == 27
    assert (out[small] == 0).all()
    assert np.abs(out[~small] - block[~small]).max() <= 1e-12


def test_a_coefficient_equal_to_the_percentile_is_kept():
    # A 1 x 1 block is its own percentile at every p: "below" is strict, so nothing is zeroed.
    x = torch.from_numpy(_history((4, 6, 450), seed=4))
    out = scope.SCOPE(keep=(1, 1), sparsity=99.9)(x)
    assert torch.equal(out, scope.SCOPE(keep=(1, 1))(x)) and (out != 0).all()


def test_zero_sparsity_changes_nothing_and_there_are_no_parameters():
    x = torch.from_numpy(_history((2, 6, 450), seed=5))
    encoder = scope.SCOPE(keep=(6, 9), sparsity=0)
    assert torch.equal(encoder(x), scope.dct2_truncated(x, 6, 9, fixed_order=True))
    assert list(encoder.parameters()) == [] and list(encoder.buffers()) == []


def test_gradient_flows_through_the_kept_coefficients():
    x = torch.from_numpy(_history((2, 3, 8), seed=6)).requires_grad_()
    assert torch.autograd.gradcheck(scope.SCOPE(keep=(2, 4), sparsity=25), (x,))


@pytest.mark.parametrize("keep, shape, words", [
    ((7, 9), (2, 6, 450), ["7x9", "(2, 6, 450)"]),
    ((6, 451), (6, 450), ["6x451", "(6, 450)"]),
    ((6, 9), (450,), ["(450,)"]),
])
def test_keep_that_does_not_fit_the_input_raises(keep, shape, words):
    with pytest.raises(ValueError) as error:
        scope.SCOPE(keep=keep)(torch.zeros(shape, dtype=torch.float64))
    for word in words:
        assert word in str(error.value)


@pytest.mark.parametrize("kwargs, word", [
    (dict(keep=(0, 9)), "0x9"),
    (dict(keep=(6, -1)), "6x-1"),
    (dict(keep=(6.5, 9)), "6.5"),
    (dict(keep=(6, 9), sparsity=100), "100"),
    (dict(keep=(6, 9), sparsity=-0.5), "-0.5"),
    (dict(keep=(6, 9), sparsity=float("nan")), "nan"),
])
def test_bad_keep_or_sparsity_raises_at_construction(kwargs, word):
    with pytest.raises(ValueError, match=word):
        scope.SCOPE(**kwargs)


def test_fitting_keeps_lists_the_factorizations_that_fit():
    assert scope.fitting_keeps(54, 6, 450) == [(1, 54), (2, 27), (3, 18), (6, 9)]
    assert scope.fitting_keeps(36, 4, 450) == [(1, 36), (2, 18), (3, 12), (4, 9)]
    assert scope.fitting_keeps(54, 6, 20) == [(3, 18), (6, 9)]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("sparsity", [0, 50])
def test_non_finite_input_is_refused_with_its_index(bad, sparsity):
    x = torch.zeros(2, 6, 450, dtype=torch.float64)
    x[1, 3, 17] = bad
    with pytest.raises(ValueError, match=r"non-finite.*\(1, 3, 17\)"):
        scope.SCOPE(keep=(6, 9), sparsity=sparsity)(x)
    out = scope.SCOPE(keep=(6, 9), sparsity=sparsity, check=False)(x)   # unchecked: what the math gives
    assert not torch.isfinite(out).all()


def test_overflow_of_the_transform_is_refused():
    # Every entry 1e308 is finite, but the DC coefficient is sqrt(6 * 450) * 1e308 = inf.
    with pytest.raises(ValueError, match="overflow"):
        scope.SCOPE(keep=(6, 9))(torch.full((6, 450), 1e308, dtype=torch.float64))


@pytest.mark.parametrize("dtype, tol", [(torch.float16, 2e-2), (torch.bfloat16, 5e-2)])
def test_half_precision_with_sparsity_matches_float64(dtype, tol):
    x = torch.from_numpy(_history((4, 6, 450), seed=5))
    half = scope.SCOPE(keep=(6, 9), sparsity=50)(x.to(dtype))
    full = scope.SCOPE(keep=(6, 9), sparsity=50)(x.to(dtype).double())
    assert half.dtype == dtype and half.shape == (4, 6, 9)
    # Same kept set up to coefficients within rounding of the threshold; values within half precision.
    assert (torch.count_nonzero(half, dim=(-2, -1)) - torch.count_nonzero(full, dim=(-2, -1))).abs().max() <= 1
    both = (half != 0) & (full != 0)
    scale = full.abs().max()
    assert ((half.double() - full)[both].abs() <= tol * scale).all()


@pytest.mark.parametrize("sparsity", [0, 50])
def test_empty_batch_gives_an_empty_output(sparsity):
    out = scope.SCOPE(keep=(6, 9), sparsity=sparsity)(torch.zeros(0, 6, 450))
    assert out.shape == (0, 6, 9)


def test_numpy_input_is_refused_clearly():
    with pytest.raises(TypeError, match="torch.Tensor, got numpy.ndarray"):
        scope.SCOPE(keep=(6, 9))(np.zeros((6, 450)))
