"""SCOPE compression: 2-D DCT, truncation to the top-left block, optional sparsification (method section 3)."""

import math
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

    Input: a floating-point torch.Tensor (float16 and bfloat16 too; the percentile is then
    taken in float32). Non-finite input, or an input so large that the transform overflows its
    dtype, raises ValueError, unless check=False (set here, or per call): each check costs a
    host sync, which a caller whose inputs are already checked may skip. An empty batch gives
    an empty output.

    fixed_order=True (the default) computes every sample in scope.ordered's fixed order of
    additions, so a sample's output is the same bits alone or in any batch and on any CPU or
    device (the trials' logs depend on it); False uses GEMMs, faster for large batches.

    No parameters; the DCT bases are cached per (size, dtype, device) in scope.dct.
    """

    def __init__(self, keep=(6, 9), sparsity: float = 0.0, check: bool = True, fixed_order: bool = True):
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
        self.check = bool(check)
        self.fixed_order = bool(fixed_order)

    def extra_repr(self) -> str:
        return f"keep={self.keep}, sparsity={self.sparsity:g}"

    def forward(self, x: torch.Tensor, check: bool | None = None) -> torch.Tensor:
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"SCOPE takes a torch.Tensor, got {type(x).__module__}.{type(x).__qualname__}"
                            " (convert with torch.as_tensor)")
        check = self.check if check is None else check
        if check:
            _refuse_non_finite(x, "input")
        c = dct2_truncated(x, *self.keep, fixed_order=self.fixed_order)
        if check and not bool(torch.isfinite(c).all()):
            raise ValueError(f"SCOPE overflow: the DCT of an input with values up to {x.abs().max().item():.3g} "
                             f"exceeds the range of {x.dtype}")
        if self.sparsity == 0.0 or c.numel() == 0:
            return c
        mag = c.abs()
        if mag.dtype in (torch.float16, torch.bfloat16):
            mag = mag.float()  # torch.quantile computes in float32 or float64 only
        threshold = _percentile(mag.flatten(-2), self.sparsity)
        return torch.where(mag < threshold[..., None, None], 0.0, c)


def _percentile(values: torch.Tensor, p: float) -> torch.Tensor:
    """The p-th percentile over the last axis, numpy's "linear" method written out elementwise:
    torch.quantile's lerp may fuse a multiply-add on one CPU and not on another."""
    ordered = values.sort(dim=-1).values
    rank = p / 100.0 * (ordered.shape[-1] - 1)
    below = math.floor(rank)
    weight = rank - below
    low, high = ordered[..., below], ordered[..., min(below + 1, ordered.shape[-1] - 1)]
    if weight < 0.5:   # the two-sided form numpy and torch use, exact at both ends
        return low + (high - low) * weight
    return high - (high - low) * (1.0 - weight)


def _refuse_non_finite(x: torch.Tensor, what: str) -> None:
    if x.is_floating_point() and not bool(torch.isfinite(x).all()):
        bad = (~torch.isfinite(x)).nonzero()
        first = tuple(bad[0].tolist())
        raise ValueError(f"SCOPE {what} holds {len(bad)} non-finite value(s); the first, at index {first}, "
                         f"is {x[first].item()}")


def fitting_keeps(n_features: int, max_rows: int, max_cols: int):
    """All (k1, k2) with k1 * k2 == n_features, k1 <= max_rows and k2 <= max_cols."""
    return [
        (k1, n_features // k1)
        for k1 in range(1, min(max_rows, n_features) + 1)
        if n_features % k1 == 0 and n_features // k1 <= max_cols
    ]

