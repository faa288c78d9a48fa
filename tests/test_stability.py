"""The batched support-polygon test against scipy.spatial.ConvexHull (Qhull)."""
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from evolution.trial.stability import inside_support


def _qhull_inside(point, feet, tolerance=1e-9) -> bool:
    if len(feet) < 3:
        return False
    try:
        hull = ConvexHull(feet)
    except QhullError:   # all feet on a line (or on one point): no area
        return False
    return bool(np.all(hull.equations[:, :2] @ point + hull.equations[:, 2] <= tolerance))


def _cases(rng, n, n_feet):
    feet = rng.uniform(-1.0, 1.0, (n, n_feet, 2))
    down = rng.random((n, n_feet)) < rng.uniform(0.2, 1.0, (n, 1))
    point = rng.uniform(-0.6, 0.6, (n, 2))
    kind = rng.integers(0, 4, n)
    # Degenerate foot sets: all on a line, two feet on the same spot, a point on a foot.
    line = kind == 1
    t = rng.uniform(-1, 1, (n, n_feet, 1))
    feet[line] = (rng.uniform(-1, 1, (n, 1, 2)) + t * rng.uniform(-1, 1, (n, 1, 2)))[line]
    twin = kind == 2
    feet[twin, 1] = feet[twin, 0]
    on_foot = kind == 3
    point[on_foot] = feet[on_foot, 0]
    return point, feet, down


def test_agrees_with_qhull_on_10000_random_cases():
    rng = np.random.default_rng(0)
    disagreements, total, inside = 0, 0, 0
    for n_feet in (2, 3, 4, 6, 8):
        point, feet, down = _cases(rng, 2000, n_feet)
        mine = inside_support(point, feet, down)
        expected = np.array([_qhull_inside(p, f[d]) for p, f, d in zip(point, feet, down)])
        disagreements += int((mine != expected).sum())
        total += len(point)
        inside += int(expected.sum())
    assert total == 10000
    assert 0.1 * total < inside < 0.9 * total   # both answers are well represented
    assert disagreements == 0


def test_boundary_and_degenerate_cases():
    square = np.array([[[0, 0], [1, 0], [1, 1], [0, 1]]], float)
    all_down = np.ones((1, 4), bool)
    assert inside_support([[0.5, 0.5]], square, all_down)[0]
    assert inside_support([[1.0, 0.5]], square, all_down)[0]            # on an edge
    assert inside_support([[1.0 + 1e-10, 0.5]], square, all_down)[0]    # within the tolerance
    assert not inside_support([[1.0 + 1e-6, 0.5]], square, all_down)[0]
    assert not inside_support([[0.5, 0.5]], square, np.array([[True, True, False, False]]))
    line = np.array([[[0, 0], [1, 1], [2, 2]]], float)
    assert not inside_support([[1.0, 1.0]], line, np.ones((1, 3), bool))   # no area
    assert inside_support(np.zeros((0, 2)), np.zeros((0, 6, 2)), np.zeros((0, 6), bool)).shape == (0,)
