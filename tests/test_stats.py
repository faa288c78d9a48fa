import itertools

import numpy as np
import pytest
import scipy.stats

from benchmarks.analysis.stats import (
    bootstrap_median_difference,
    cliffs_delta,
    compare,
    holm,
    mann_whitney_greater,
    mean_curve_band,
)


def test_mann_whitney_hand_computed():
    # No ties, n = 3 + 3: exact; all of a above all of b has probability 1 / C(6, 3).
    u, p = mann_whitney_greater([4, 5, 6], [1, 2, 3])
    assert u == 9.0
    assert p == pytest.approx(1 / 20)
    # U for a counts a tie as one half: 3 + 3 + 2 + 0.5; the reverse is n_a n_b - U.
    assert mann_whitney_greater([3, 4, 5], [1, 2, 3])[0] == 8.5
    assert mann_whitney_greater([1, 2, 3], [3, 4, 5])[0] == 0.5


def test_mann_whitney_direction():
    rng = np.random.default_rng(0)
    high, low = rng.normal(1, 1, 40), rng.normal(0, 1, 40)
    assert mann_whitney_greater(high, low)[1] < 0.01
    assert mann_whitney_greater(low, high)[1] > 0.99


def _brute_force_delta(a, b):
    pairs = list(itertools.product(a, b))
    return (sum(x > y for x, y in pairs) - sum(x < y for x, y in pairs)) / len(pairs)


def test_cliffs_delta_matches_brute_force_with_ties():
    rng = np.random.default_rng(1)
    for n_a, n_b in [(1, 1), (5, 7), (30, 11)]:
        a, b = rng.integers(0, 6, n_a), rng.integers(0, 6, n_b)  # many ties
        assert cliffs_delta(a, b) == pytest.approx(_brute_force_delta(a, b), abs=1e-12)
    assert cliffs_delta([5, 6], [1, 2, 3]) == 1.0
    assert cliffs_delta([1, 2, 3], [5, 6]) == -1.0
    assert cliffs_delta([2, 2], [2, 2, 2]) == 0.0


def test_bootstrap_median_difference():
    rng = np.random.default_rng(2)
    a, b = rng.normal(3, 1, 60), rng.normal(0, 1, 50)
    est, low, high = bootstrap_median_difference(a, b, n_resamples=999, seed=5)
    assert est == np.median(a) - np.median(b)
    assert 0 < low <= est <= high
    assert 2 < est < 4
    # Seeded: the same seed gives the same interval, another seed a slightly different one.
    assert bootstrap_median_difference(a, b, n_resamples=999, seed=5) == (est, low, high)
    other = bootstrap_median_difference(a, b, n_resamples=999, seed=6)
    assert other[1:] != (low, high) and other[1] == pytest.approx(low, abs=0.3)
    # Reversing the arms mirrors the estimate; the interval flips sign (not exactly: new draws).
    rev = bootstrap_median_difference(b, a, n_resamples=999, seed=5)
    assert rev[0] == -est and rev[2] < 0
    # A wider confidence level gives a wider interval.
    wide = bootstrap_median_difference(a, b, confidence=0.99, n_resamples=999, seed=5)
    assert wide[1] < low and wide[2] > high


def test_bootstrap_same_distribution_covers_zero():
    rng = np.random.default_rng(3)
    a, b = rng.normal(0, 1, 80), rng.normal(0, 1, 80)
    _, low, high = bootstrap_median_difference(a, b, n_resamples=999, seed=0)
    assert low < 0 < high


def test_bootstrap_degenerate_data_falls_back():
    # Constant samples: BCa is undefined (zero jackknife spread); the percentile interval is not.
    est, low, high = bootstrap_median_difference(np.full(10, 2.0), np.full(12, 5.0), n_resamples=199)
    assert (est, low, high) == (-3.0, -3.0, -3.0)


def test_holm_hand_computed():
    # Sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04 -> monotone 0.06.
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(holm([0.5, 0.6]), [1.0, 1.0])  # capped at 1
    np.testing.assert_allclose(holm([0.02, 0.02, 0.5]), [0.06, 0.06, 0.5])  # ties
    np.testing.assert_allclose(holm([0.2]), [0.2])
    np.testing.assert_allclose(holm([0.0, 1.0]), [0.0, 1.0])


def test_holm_bounds_and_order_invariance():
    rng = np.random.default_rng(4)
    p = rng.uniform(0, 0.2, 9)
    adjusted = holm(p)
    assert np.all(adjusted >= p) and np.all(adjusted <= 1)
    order = np.argsort(p)
    assert np.all(np.diff(adjusted[order]) >= 0)
    perm = rng.permutation(9)
    np.testing.assert_allclose(holm(p[perm]), adjusted[perm])


def test_mean_curve_band_two_runs_hand_computed():
    mean, low, high = mean_curve_band([[0.0, 2.0, 5.0], [2.0, 4.0, 5.0]])
    # Two runs: a resample's mean is x1, (x1 + x2) / 2 or x2 (probabilities 1/4, 1/2, 1/4), so the
    # 2.5 and 97.5 percentiles of 2,000 of them are the two runs themselves.
    np.testing.assert_allclose(mean, [1.0, 3.0, 5.0])
    np.testing.assert_allclose(low, [0.0, 2.0, 5.0])
    np.testing.assert_allclose(high, [2.0, 4.0, 5.0])


def test_mean_curve_band_stays_within_the_runs_at_n_3():
    """Three best-so-far curves near 0 m, where mean - t * SEM goes below 0."""
    rng = np.random.default_rng(3)
    curves = np.maximum.accumulate(rng.exponential(0.05, (3, 201)) * [[1.0], [1.0], [8.0]], axis=1)
    t_low = curves.mean(0) - scipy.stats.t.ppf(0.975, 2) * scipy.stats.sem(curves, axis=0)
    assert (t_low < 0).all()                       # what the Student-t band drew
    mean, low, high = mean_curve_band(curves)
    assert (curves.min(0) <= low).all() and (high <= curves.max(0)).all() and (low >= 0).all()
    assert (low <= mean).all() and (mean <= high).all()
    assert (high - low > 0).all()                   # a band, not a line, where the runs differ


def test_mean_curve_band_is_the_t_band_for_many_runs():
    rng = np.random.default_rng(5)
    curves = np.cumsum(rng.uniform(0, 1, (200, 30)), axis=1)
    mean, low, high = mean_curve_band(curves)
    half = scipy.stats.t.ppf(0.975, 199) * scipy.stats.sem(curves, axis=0)
    # percentile bootstrap of a mean of 200 near-normal means: within 10 % of the t half-width
    # (measured: 7 % at most at this seed, the bootstrap percentiles' own sampling error)
    np.testing.assert_allclose(high - mean, half, rtol=0.1)
    np.testing.assert_allclose(mean - low, half, rtol=0.1)


def test_mean_curve_band_narrows_with_runs_and_is_reproducible():
    rng = np.random.default_rng(5)
    curves = np.cumsum(rng.uniform(0, 1, (200, 30)), axis=1)
    mean, low, high = mean_curve_band(curves[:20])
    _, low_all, high_all = mean_curve_band(curves)
    assert np.all(low < mean) and np.all(mean < high)
    assert np.all(high_all - low_all < high - low)
    assert np.all(mean_curve_band(curves, confidence=0.5)[2] < mean_curve_band(curves)[2])
    np.testing.assert_array_equal(mean_curve_band(curves[:20])[1], low)


def test_compare_grid():
    rng = np.random.default_rng(6)
    arms = {
        "scope": rng.normal(2, 1, 25),
        "ga": rng.normal(0, 1, 30),
        "scope_sparse": rng.normal(1, 1, 20),
        "random": rng.normal(0, 1, 15),
    }
    rows = compare(arms, ["ga", "random"], n_resamples=199)
    assert [(r["arm"], r["baseline"]) for r in rows] == [
        ("scope", "ga"), ("scope", "random"), ("scope_sparse", "ga"), ("scope_sparse", "random"),
    ]
    for r in rows:
        x, y = arms[r["arm"]], arms[r["baseline"]]
        assert (r["n_arm"], r["n_baseline"]) == (x.size, y.size)
        assert (r["median_arm"], r["median_baseline"]) == (np.median(x), np.median(y))
        assert (r["U"], r["p"]) == mann_whitney_greater(x, y)
        assert r["cliffs_delta"] == pytest.approx(_brute_force_delta(x, y))
        assert r["median_diff"] == r["median_arm"] - r["median_baseline"]
        assert r["ci_low"] <= r["median_diff"] <= r["ci_high"]
    np.testing.assert_allclose([r["p_holm"] for r in rows], holm([r["p"] for r in rows]))
    assert all(r["p_holm"] >= r["p"] for r in rows)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: mann_whitney_greater([], [1.0]), "a: empty"),
        (lambda: mann_whitney_greater([1.0, np.nan], [1.0]), r"a\[1\] is nan"),
        (lambda: cliffs_delta([1.0], [2.0, np.inf]), r"b\[1\] is inf"),
        (lambda: cliffs_delta([[1.0, 2.0]], [1.0]), "1-D"),
        (lambda: mann_whitney_greater(["x"], [1.0]), "a: not an array of numbers"),
        (lambda: bootstrap_median_difference([1.0], [2.0], confidence=1.5), "confidence"),
        (lambda: holm([]), "pvalues: empty"),
        (lambda: holm([0.1, 1.2]), r"pvalues\[1\] is 1.2"),
        (lambda: holm([0.1, np.nan]), r"pvalues\[1\] is nan"),
        (lambda: mean_curve_band([[1.0, 2.0]]), "at least 2 runs"),
        (lambda: mean_curve_band([[1.0, 2.0], [1.0]]), "curves"),
        (lambda: mean_curve_band([[1.0, 2.0], [1.0, np.nan]]), r"run 1, generation 1"),
        (lambda: compare({"a": [1.0], "b": [2.0]}, []), "baselines: empty"),
        (lambda: compare({"a": [1.0], "b": [2.0]}, ["c"]), r"\['c'\] are not arms"),
        (lambda: compare({"a": [1.0]}, ["a"]), "nothing to compare"),
        (lambda: compare({"a": [1.0, np.nan], "b": [2.0]}, ["b"]), r"arms\['a'\]\[1\] is nan"),
    ],
)
def test_bad_input_is_named(call, message):
    with pytest.raises(ValueError, match=message):
        call()
