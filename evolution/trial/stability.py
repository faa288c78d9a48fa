"""The stability ratio of method section 5: is the body above the support polygon of the feet?

Batched over robots with array operations only, so the trial loop needs no per-robot Python.
In the plane a point lies in the convex hull of a set of points exactly when it lies in a
triangle of three of them (Caratheodory), so the test runs over every triple of feet that are
down: a handful of triangles for a legged robot (20 for six feet). The tests hold it against
`scipy.spatial.ConvexHull` on random and degenerate foot sets.
"""
from __future__ import annotations

from functools import lru_cache
from itertools import combinations

import numpy as np

# A triple of feet whose triangle has sin(angle at its first corner) below this is a line:
# like Qhull, we give collinear feet no support area.
_FLAT = 1e-10


@lru_cache(maxsize=None)
def _triples(n_feet: int) -> np.ndarray:
    return np.array(list(combinations(range(n_feet), 3)), dtype=np.intp).reshape(-1, 3)


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def inside_support(point_xy, feet_xy, down, tolerance: float = 1e-9, xp=np):
    """(B,) bool: whether each robot's horizontal point (B, 2) lies in the convex hull of its
    feet that are down. feet_xy (B, F, 2), down (B, F) bool. Points within `tolerance` metres
    outside an edge count as inside. Fewer than three feet down, or all of them on a line,
    support nothing of positive area: False.

    One kernel over an array namespace `xp`: numpy (arrays or anything numpy reads), or torch
    (tensors, on their device, with no host sync: a bool tensor there), as the caller's array
    world gives it (dynamics.arrays)."""
    point_xy, feet_xy = xp.asarray(point_xy, dtype=xp.float64), xp.asarray(feet_xy, dtype=xp.float64)
    down = xp.asarray(down, dtype=xp.bool)
    F = feet_xy.shape[1]
    triples = _triples(F)
    if triples.size == 0:
        return xp.zeros(len(point_xy), dtype=xp.bool, device=feet_xy.device)
    triples = xp.asarray(triples, device=feet_xy.device)
    a, b, c = triples.T
    ab, bc, ca = a * F + b, b * F + c, c * F + a         # pairs of each triangle's edges, flat
    # Terms of every pair of feet once (F^2), then gathered per triangle: far fewer operations
    # than building each triangle's corners (the trial loop tests every frame of an evaluation).
    d = feet_xy - point_xy[:, None, :]                   # feet seen from the point
    sides = _cross(d[:, :, None], d[:, None, :]).reshape(len(d), F * F)   # cross(f_i - p, f_j - p)
    span = (feet_xy[:, None] - feet_xy[:, :, None]).reshape(len(d), F * F, 2)   # f_j - f_i
    length = xp.sqrt(span[..., 0] ** 2 + span[..., 1] ** 2)
    area2 = _cross(span[:, ab], span[:, a * F + c])       # twice the signed area of (a, b, c)
    solid = xp.abs(area2) > _FLAT * length[:, ab] * length[:, ca]
    usable = down[:, a] & down[:, b] & down[:, c] & solid
    # Signed distance of the point from each edge's line, positive on the triangle's side,
    # against the tolerance (zero-length edges: against the tolerance itself).
    slack = -tolerance * xp.where(length > 0, length, 1.0)
    sign = xp.sign(area2)
    within = ((sign * sides[:, ab] >= slack[:, ab]) & (sign * sides[:, bc] >= slack[:, bc])
              & (sign * sides[:, ca] >= slack[:, ca]))
    return (usable & within).any(1)
