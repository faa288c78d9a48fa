"""The stability ratio of SPEC section 5: is the body above the support polygon of the feet?"""
from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError


def inside_support(point_xy: np.ndarray, feet_xy: np.ndarray, tolerance: float = 1e-9) -> bool:
    """Whether a horizontal point lies in the convex hull of the given foot positions (F, 2).
    Fewer than three feet, or feet on a line, support nothing of positive area: False."""
    if len(feet_xy) < 3:
        return False
    try:
        hull = ConvexHull(feet_xy)
    except QhullError:
        return False
    return bool(np.all(hull.equations[:, :2] @ point_xy + hull.equations[:, 2] <= tolerance))
