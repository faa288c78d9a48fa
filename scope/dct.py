"""Orthonormal type-II DCT over the last two dimensions, as products with cached bases.

C = A_m X A_n^T, with A_n[k, i] = s_k cos(pi (2 i + 1) k / (2 n)), s_0 = sqrt(1/n),
s_k = sqrt(2/n) (scipy's ``norm="ortho"``). A is orthogonal, so the inverse is
X = A_m^T C A_n. Why products and not FFTs (``python -m benchmarks.speed.scope_speed``, 4096 x 6 x 450
on 2 CPU cores): the truncated 6 x 9 block that SCOPE needs costs two thin GEMMs, ~20x faster
than scipy's full transform; for the full transform the GEMMs beat a torch.fft formulation
by ~3x, while scipy's pocketfft is 1.3-2.5x faster still but neither differentiable nor on GPU.
"""

import functools
import math

import torch

from .ordered import ordered_matmul

__all__ = ["dct_basis", "dct2", "idct2", "dct2_truncated", "check_keep"]


@functools.lru_cache(maxsize=64)
@torch.inference_mode(False)  # a basis first built under inference_mode must still serve autograd
def _basis(n: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    # The angle pi (2i+1) k / (2n) is reduced modulo 2 pi in integers first: for n = 450 the
    # raw angle reaches ~1400 rad, whose float64 rounding alone would cost ~3e-13.
    # Built in float64 on the CPU and cast once, so float32 bases are correctly rounded.
    k = torch.arange(n, dtype=torch.int64).unsqueeze(1)
    i = torch.arange(n, dtype=torch.int64).unsqueeze(0)
    r = ((2 * i + 1) * k) % (4 * n)
    a = torch.cos(math.pi * r.to(torch.float64) / (2.0 * n)) * math.sqrt(2.0 / n)
    a[0] /= math.sqrt(2.0)
    return a.to(dtype=dtype, device=device)


def dct_basis(n: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """The n x n orthonormal DCT-II matrix (rows are basis vectors), cached per (n, dtype, device).

    The cached tensor is shared: treat it as read-only.
    """
    if n < 1:
        raise ValueError(f"DCT length must be >= 1, got {n}")
    return _basis(int(n), dtype, torch.device(device if device is not None else "cpu"))


def _check(x: torch.Tensor) -> None:
    if x.dim() < 2:
        raise ValueError(f"need a tensor with at least 2 dimensions, got shape {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"need a floating-point tensor, got {x.dtype}")


def check_keep(keep, shape) -> None:
    """Raise ValueError unless 1 <= k1 <= m and 1 <= k2 <= n for an input of shape (..., m, n)."""
    shape = tuple(shape)
    if len(shape) < 2:
        raise ValueError(f"need an input of shape (..., m, n), got shape {shape}")
    (m, n), (k1, k2) = shape[-2:], keep
    if not (1 <= k1 <= m and 1 <= k2 <= n):
        raise ValueError(
            f"keep={k1}x{k2} does not fit an input of shape {shape}: need 1 <= k1 <= {m} and 1 <= k2 <= {n}"
        )


def _left(a: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    # a @ x over the second-to-last axis. Written as x^T a^T so that torch folds all
    # batch dimensions into one GEMM instead of a batched product of tiny matrices.
    return (x.transpose(-1, -2) @ a.transpose(0, 1)).transpose(-1, -2)


def dct2_truncated(x: torch.Tensor, k1: int, k2: int, fixed_order: bool = False) -> torch.Tensor:
    """The top-left k1 x k2 block of dct2(x), computed as A_m[:k1] X A_n[:k2]^T.

    Only the first rows of each basis are needed, so for k2 << n this costs a fraction
    of the full transform. fixed_order=True sums every product in scope.ordered's fixed order:
    each sample's block is then the same bits alone or in any batch, on any CPU or device
    (the trials need this); the default uses GEMMs, faster on large batches.
    """
    _check(x)
    check_keep((k1, k2), x.shape)
    m, n = x.shape[-2:]
    a_m = dct_basis(m, x.dtype, x.device)[:k1]
    a_n = dct_basis(n, x.dtype, x.device)[:k2]
    if fixed_order:
        rows = ordered_matmul(x, a_n)                                     # (..., m, k2)
        return ordered_matmul(rows.transpose(-1, -2), a_m).transpose(-1, -2)
    return _left(a_m, x @ a_n.transpose(0, 1))


def dct2(x: torch.Tensor) -> torch.Tensor:
    """Orthonormal 2-D DCT-II over the last two dims; equals scipy.fft.dctn(type=2, norm="ortho")."""
    _check(x)
    return dct2_truncated(x, x.shape[-2], x.shape[-1])


def idct2(c: torch.Tensor) -> torch.Tensor:
    """Inverse of dct2 (the orthonormal DCT-III): X = A_m^T C A_n."""
    _check(c)
    m, n = c.shape[-2:]
    a_m = dct_basis(m, c.dtype, c.device)
    a_n = dct_basis(n, c.dtype, c.device)
    return _left(a_m.transpose(0, 1), c @ a_n)
