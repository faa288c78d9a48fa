"""scope.dct2 / idct2 against scipy.fft.dctn / idctn (orthonormal DCT-II and its inverse)."""

import numpy as np
import pytest
import scipy.fft
import torch

import scope

SHAPES = [(6, 450), (7, 13), (1, 5), (5, 1), (1, 1), (3, 4, 6, 450)]


def _random(shape, dtype, seed=0):
    return torch.from_numpy(np.random.default_rng(seed).normal(size=shape)).to(dtype)


def _scipy_dct(x):
    return scipy.fft.dctn(x.double().numpy(), type=2, norm="ortho", axes=(-2, -1))


@pytest.mark.parametrize("shape", SHAPES)
def test_dct2_matches_scipy_float64(shape):
    x = _random(shape, torch.float64) * 3.0 + 1.0  # a mean, so the DC term is large too
    c = scope.dct2(x)
    assert c.shape == x.shape and c.dtype == torch.float64
    assert np.abs(c.numpy() - _scipy_dct(x)).max() <= 1e-12 * np.abs(x.numpy()).max()


@pytest.mark.parametrize("shape", SHAPES)
def test_dct2_matches_scipy_float32(shape):
    x = _random(shape, torch.float32)
    c = scope.dct2(x)
    ref = _scipy_dct(x)  # of the same float32 values, in float64
    assert c.dtype == torch.float32
    assert np.abs(c.double().numpy() - ref).max() <= 1e-5 * np.abs(ref).max()


@pytest.mark.parametrize("shape", SHAPES)
def test_idct2_inverts_and_matches_scipy(shape):
    x = _random(shape, torch.float64, seed=1)
    scale = np.abs(x.numpy()).max()
    assert (scope.idct2(scope.dct2(x)) - x).abs().max() <= 1e-12 * scale
    ref = scipy.fft.idctn(x.numpy(), type=2, norm="ortho", axes=(-2, -1))
    assert np.abs(scope.idct2(x).numpy() - ref).max() <= 1e-12 * scale


def test_energy_is_preserved():
    x = _random((4, 6, 450), torch.float64, seed=2)
    energy_in = (x**2).sum(dim=(-2, -1))
    energy_out = (scope.dct2(x) ** 2).sum(dim=(-2, -1))
    assert torch.allclose(energy_out, energy_in, rtol=1e-12, atol=0)


@pytest.mark.parametrize("k1, k2", [(6, 9), (2, 3), (1, 450)])
def test_truncated_is_the_top_left_block_of_the_full_transform(k1, k2):
    x = _random((2, 6, 450), torch.float64, seed=3)
    ref = _scipy_dct(x)[..., :k1, :k2]
    assert np.abs(scope.dct2_truncated(x, k1, k2).numpy() - ref).max() <= 1e-12 * np.abs(x.numpy()).max()


def test_gradcheck():
    x = _random((2, 3, 5), torch.float64, seed=4).requires_grad_()
    assert torch.autograd.gradcheck(scope.dct2, (x,))
    assert torch.autograd.gradcheck(scope.idct2, (x,))
    assert torch.autograd.gradcheck(lambda t: scope.dct2_truncated(t, 2, 3), (x,))


def test_basis_first_built_in_inference_mode_still_serves_autograd():
    shape = (3, 29)  # a size no other test uses, so the cached basis is built right here
    with torch.inference_mode():
        scope.dct2(torch.ones(shape, dtype=torch.float64))
    x = torch.ones(shape, dtype=torch.float64, requires_grad=True)
    scope.dct2(x)[0, 0].backward()
    # d C[0,0] / d x = A_m[0] outer A_n[0] = 1 / sqrt(m n) everywhere
    assert torch.allclose(x.grad, torch.full(shape, (3 * 29) ** -0.5, dtype=torch.float64))


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match=r"\(5,\)"):
        scope.dct2(torch.zeros(5))
    with pytest.raises(TypeError):
        scope.dct2(torch.zeros(2, 2, dtype=torch.int64))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
def test_cuda_matches_scipy(dtype, tol):
    x = _random((3, 6, 450), dtype, seed=5)
    c = scope.dct2(x.cuda())
    assert c.device.type == "cuda"
    ref = _scipy_dct(x)
    assert np.abs(c.cpu().double().numpy() - ref).max() <= tol * np.abs(ref).max()
    assert (scope.idct2(c).cpu() - x).abs().max() <= tol * x.abs().max()
