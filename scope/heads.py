"""Policy heads: features and a flat genome per trial in, gait parameters out (method sections 3, 8).

Every head maps to o of length 3 * n_joints and returns it as gait (..., n_joints, 3), with
gait[..., j // 3, j % 3] = o[j]: per joint in joint order, (phase, amplitude, offset).
A genome is (..., genome_size), one row per trial. The elementwise heads lay it out as
[w | b], two halves of genome_size / 2 (the published code splits every chromosome at gene
54 = [w | b]). Outputs are raw (no squashing), as in the paper.

The three baselines read the pose history (..., legs, 3 * jpl * length) of scope.PoseHistory.
Within one frame, the row-major vec puts quantity q (p, v, a) of joint j at 3 * j + q, the
index of the gait parameter that the baselines let it drive.
"""

import torch

from .compress import fitting_keeps
from .ordered import ordered_sum

__all__ = ["Elementwise", "Dense", "FirstOutputs", "SumOverFrames", "Current", "vec", "check_order"]


def check_order(order: str) -> str:
    if order not in ("row", "col"):
        raise ValueError(f"vec order must be 'row' (ref, numpy flatten) or 'col' (paper, column-wise), got {order!r}")
    return order


def vec(c: torch.Tensor, order: str = "row") -> torch.Tensor:
    """(..., k1, k2) -> (..., k1 * k2): row-major (numpy flatten, ref) or column-wise (paper)."""
    return c.flatten(-2) if check_order(order) == "row" else c.transpose(-1, -2).flatten(-2)


class _Head:
    """Shared genome bookkeeping; subclasses set genome_size and define __call__."""

    genome_size: int
    n_joints: int

    def _check_genome(self, genome: torch.Tensor) -> None:
        if genome.shape[-1] != self.genome_size:
            raise ValueError(
                f"{type(self).__name__} needs genomes of {self.genome_size} genes, got shape {tuple(genome.shape)}"
            )

    def _affine(self, x: torch.Tensor, genome: torch.Tensor, n_used: int) -> torch.Tensor:
        """w * x + b with w, b the first n_used genes of each genome half (x: (..., n_used))."""
        self._check_genome(genome)
        dtype = torch.promote_types(x.dtype, genome.dtype)
        half = self.genome_size // 2
        w, b = genome[..., :n_used], genome[..., half:half + n_used]
        return w.to(dtype) * x.to(dtype) + b.to(dtype)

    def _gait(self, o: torch.Tensor) -> torch.Tensor:
        return o.unflatten(-1, (self.n_joints, 3))


class _VecHead(_Head):
    """A head on vec(C') of a (..., k1, k2) input with k1 * k2 = n_features."""

    def __init__(self, n_features: int, n_joints: int, order: str):
        self.n_features, self.n_joints, self.order = n_features, n_joints, check_order(order)

    def _vec(self, features: torch.Tensor) -> torch.Tensor:
        x = vec(features, self.order)
        if x.shape[-1] != self.n_features:
            raise ValueError(f"expected {self.n_features} features, got input of shape {tuple(features.shape)}")
        return x


class Elementwise(_VecHead):
    """The paper's head, o = w * vec(C') + b, which needs k1 * k2 = n_features = 3 * n_joints.

    Genome: [w (n_features) | b (n_features)]; w[j] and b[j] act on vec(C')[j] and make o[j].
    """

    def __init__(self, n_features: int, n_joints: int, order: str = "row"):
        n_out = 3 * n_joints
        if n_features != n_out:
            keeps = ", ".join(f"{a}x{b}" for a, b in fitting_keeps(n_out, n_out, n_out))
            raise ValueError(
                f"an elementwise head maps feature j to output j, so it needs n_features = 3 * n_joints = {n_out}, "
                f"got {n_features}: use a keep with k1 * k2 = {n_out} ({keeps}) or the Dense head"
            )
        super().__init__(n_features, n_joints, order)
        self.genome_size = 2 * n_features

    def __call__(self, features: torch.Tensor, genome: torch.Tensor) -> torch.Tensor:
        return self._gait(self._affine(self._vec(features), genome, self.n_features))


class Dense(_VecHead):
    """o = W vec(C') + b, any n_features. Genome: [W (3 n_joints x n_features, row-major) | b (3 n_joints)]."""

    def __init__(self, n_features: int, n_joints: int, order: str = "row"):
        super().__init__(n_features, n_joints, order)
        self.genome_size = 3 * n_joints * (n_features + 1)

    def __call__(self, features: torch.Tensor, genome: torch.Tensor) -> torch.Tensor:
        x = self._vec(features)
        self._check_genome(genome)
        dtype = torch.promote_types(x.dtype, genome.dtype)
        n_w = 3 * self.n_joints * self.n_features
        w = genome[..., :n_w].unflatten(-1, (3 * self.n_joints, self.n_features)).to(dtype)
        b = genome[..., n_w:].to(dtype)
        # products summed in scope.ordered's fixed order, not a matmul or torch's sum: their
        # kernels, picked by batch size and CPU, would move one robot's gait in the last bit
        return self._gait(ordered_sum(w * x.to(dtype).unsqueeze(-2)) + b)


class _HistoryHead(_Head):
    """A baseline on the raw history (..., legs, 3 * jpl * length): genome [w | b], each half
    one gene per history entry it reads (legs * 3 * jpl * length)."""

    def __init__(self, legs: int, joints_per_leg: int, length: int = 50):
        self.legs, self.length, self.frame_width = legs, length, 3 * joints_per_leg
        self.n_joints = legs * joints_per_leg
        self.genome_size = 2 * legs * self.frame_width * length

    def _check_history(self, history: torch.Tensor, any_length: bool = False) -> None:
        shape = tuple(history.shape)
        whole_frames = len(shape) >= 2 and shape[-1] > 0 and shape[-1] % self.frame_width == 0
        length_ok = any_length or whole_frames and shape[-1] // self.frame_width == self.length
        if not (whole_frames and shape[-2] == self.legs and length_ok):
            need = "frames" if any_length else self.length
            raise ValueError(
                f"{type(self).__name__} needs a history of shape (..., {self.legs}, {self.frame_width} * {need}), "
                f"got {shape}"
            )


class FirstOutputs(_HistoryHead):
    """'first54': w * vec(M_hat) + b over the whole row-major history, of which only outputs
    0 .. 3 n_joints - 1 drive the gait (as the reference motor code does); the rest of the
    genome has no effect. Genome: [w (legs * 3 jpl * length) | b (same)]."""

    def __call__(self, history: torch.Tensor, genome: torch.Tensor) -> torch.Tensor:
        self._check_history(history)
        n_out = 3 * self.n_joints
        return self._gait(self._affine(history.flatten(-2)[..., :n_out], genome, n_out))


class SumOverFrames(_HistoryHead):
    """'sum': o_j = sum_t (w_jt x_jt + b_jt), x_jt feature j (= 3 * joint + q) of frame t.

    Genome: [w | b], each laid out like the row-major history (legs, length, 3 jpl), so gene
    k multiplies vec(M_hat)[k]: 2 * 3 n_joints * length genes."""

    def __call__(self, history: torch.Tensor, genome: torch.Tensor) -> torch.Tensor:
        self._check_history(history)
        y = self._affine(history.flatten(-2), genome, self.genome_size // 2)
        y = ordered_sum(y.unflatten(-1, (self.legs, self.length, self.frame_width)), dim=-2)
        return self._gait(y.flatten(-2))


class Current(_HistoryHead):
    """'current': o = w * vec(newest frame) + b, no history. Genome: [w (3 n_joints) | b (3 n_joints)].

    Takes either the history (the newest frame is its first 3 jpl columns) or the frame alone."""

    def __init__(self, legs: int, joints_per_leg: int):
        super().__init__(legs, joints_per_leg, length=1)

    def __call__(self, history: torch.Tensor, genome: torch.Tensor) -> torch.Tensor:
        self._check_history(history, any_length=True)
        newest = history[..., : self.frame_width]
        return self._gait(self._affine(newest.flatten(-2), genome, 3 * self.n_joints))
