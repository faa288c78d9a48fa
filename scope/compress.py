"""SCOPE compression: 2-D DCT, truncation to the top-left block, optional sparsification (SPEC 3)."""

import operator

import torch

from .dct import dct2_truncated

__all__ = ["SCOPE", "fitting_keeps"]


class SCOPE(torch.nn.Module):
    """(..., m, n) -> (..., k1, k2): the orthonormal DCT-II, truncated, then sparsified.

    Sparsification (sparsity = p > 0): in each sample's kept k1 x k2 block, coefficients whose
    magnitude is strictly less than the p-th percentile of that block's magnitudes become 0.
    The percentile uses linear interpolation between order statistics, which is
    numpy.percentile's default (method="linear") and torch.quantile's. p = 0 changes nothing.

    No parameters; the DCT bases are cached per (size, dtype, device) in scope.dct.
    """

    def __init__(self, keep=(6, 9), sparsity: float = 0.0):
        super().__init__()
        try:
            k1, k2 = (operator.index(k) for k in keep)
        except (TypeError, ValueError):
            raise ValueError(f"keep must be a pair of integers (k1, k2), got {keep!r}") from None
        if k1 < 1 or k2 < 1:
            raise ValueError(f"keep={k1}x{k2}: both sizes must be >= 1 (whatever the input shape)")
        p = float(sparsity)
        if not (0.0 <= p < 100.0):  # also rejects NaN
            raise ValueError(f"sparsity={sparsity!r} is not a percentile in [0, 100) (whatever the input shape)")
        self.keep = (k1, k2)
        self.sparsity = p

    def extra_repr(self) -> str:
        return f"keep={self.keep}, sparsity={self.sparsity:g}"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = dct2_truncated(x, *self.keep)
        if self.sparsity == 0.0:
            return c
        mag = c.abs()
        threshold = torch.quantile(mag.flatten(-2), self.sparsity / 100.0, dim=-1)
        return torch.where(mag < threshold[..., None, None], 0.0, c)


def fitting_keeps(n_features: int, max_rows: int, max_cols: int):
    """All (k1, k2) with k1 * k2 == n_features, k1 <= max_rows and k2 <= max_cols."""
    return [
        (k1, n_features // k1)
        for k1 in range(1, min(max_rows, n_features) + 1)
        if n_features % k1 == 0 and n_features // k1 <= max_cols
    ]

