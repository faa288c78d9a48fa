"""Sums and products whose rounding is fixed by the code, not by the batch, the CPU or the kernel.

A BLAS product or a torch reduction picks its kernel, and so its order of additions, by the
matrix shapes and by the CPU's vector width (MKL and torch's AVX2 and AVX-512 kernels differ),
so the same robot's features could differ in the last bit with the size of its batch or with the
machine, and a chaotic never-reset trial then goes elsewhere. Here every addition is an
elementwise tensor op in an order set by this module: a pairwise tree over the summed axis,
zero-padded to a power of two. IEEE addition and multiplication are correctly rounded
elementwise, so the result is the same bits on every device and capability, for each row alone
or in any batch. The cost is the full product tensor, which the policy (once per sub-episode,
a few dozen robots) does not notice; batches are cut into chunks of rows to bound its memory.
"""

import torch

__all__ = ["ordered_sum", "ordered_matmul"]

_CHUNK_ELEMENTS = 2**22     # products held at once (32 MiB in float64)


def ordered_sum(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """x summed over dim by a pairwise tree in a fixed order (as if zero-padded to a power of two)."""
    x = x.movedim(dim, -1)
    half = _half(x.shape[-1])
    return _fold(x[..., :half].clone(), x[..., half:])


def ordered_matmul(x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """x @ a.T for x (..., n) and a (k, n), each dot product summed as ordered_sum sums."""
    if a.dim() != 2 or x.shape[-1] != a.shape[-1]:
        raise ValueError(f"ordered_matmul needs x (..., n) and a (k, n), got {tuple(x.shape)} and {tuple(a.shape)}")
    lead, (k, n) = x.shape[:-1], a.shape
    rows = x.reshape(-1, n)
    half = _half(n)
    step = max(1, _CHUNK_ELEMENTS // max(1, k * half))
    parts = [_fold(rows[i:i + step, None, :half] * a[:, :half], rows[i:i + step, None, half:] * a[:, half:])
             for i in range(0, rows.shape[0], step)]
    out = torch.cat(parts) if parts else rows.new_zeros((0, k))
    return out.reshape(*lead, k)


def _half(n: int) -> int:
    """Half the power of two at or above n (0 for n <= 1): where the tree's first level splits."""
    return (1 << (n - 1).bit_length()) // 2 if n > 1 else 0


def _fold(low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Sum over the last axis of [low | high] (high no longer than low; low is consumed): the
    first level adds high onto low's leading entries, then each level adds the upper half onto
    the lower (out of place: contiguous halves are faster than strided in-place adds)."""
    if low.shape[-1] == 0:   # n <= 1: the sum is the element itself, or 0
        return high[..., 0].clone() if high.shape[-1] else high.new_zeros(high.shape[:-1])
    low[..., :high.shape[-1]] += high
    width = low.shape[-1]
    while width > 1:
        width //= 2
        low = low[..., :width] + low[..., width:]
    return low[..., 0]
