"""Statistics over per-run scores: small pure functions, no plotting (in the style of rliable).

Every function takes plain arrays of per-run scores (one value per independent run) and
validates them: empty, non-1-D, non-numeric or non-finite input raises ValueError naming the
offending argument and value.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import stats

__all__ = [
    "mann_whitney_greater",
    "mann_whitney",
    "cliffs_delta",
    "bootstrap_median_difference",
    "holm",
    "holm_tested",
    "mean_curve_band",
    "compare",
    "NOT_ENOUGH",
]

NOT_ENOUGH = "not enough trials"  # a comparison where an arm has fewer than 2 runs


def _scores(x, name: str) -> np.ndarray:
    """`x` as a non-empty 1-D float array of finite values, or a ValueError naming `name`."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: not an array of numbers ({e})") from None
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of per-run scores, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name}: empty")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        i = bad[0]
        raise ValueError(f"{name}[{i}] is {arr[i]} (all scores must be finite)")
    return arr


def _confidence(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    return confidence


def mann_whitney(a, b, alternative: str = "two-sided") -> tuple[float, float]:
    """Mann-Whitney U test of `a` against `b` (alternative: 'greater': `a` tends to be greater;
    'two-sided'; 'less'). scipy defaults otherwise (method 'auto': exact for small samples
    without ties, else the normal approximation with tie and continuity correction). Returns
    (U, p); U is the statistic for `a`, i.e. #(a > b) + #(a == b) / 2 over all pairs.
    """
    a, b = _scores(a, "a"), _scores(b, "b")
    if alternative not in ("greater", "two-sided", "less"):
        raise ValueError(f"alternative must be 'greater', 'two-sided' or 'less', got {alternative!r}")
    res = stats.mannwhitneyu(a, b, alternative=alternative)
    return float(res.statistic), float(res.pvalue)


def mann_whitney_greater(a, b) -> tuple[float, float]:
    """One-sided Mann-Whitney U test, alternative: `a` tends to be greater than `b`."""
    return mann_whitney(a, b, "greater")


def cliffs_delta(a, b) -> float:
    """Cliff's delta P(a > b) - P(a < b), in [-1, 1].

    From U = #(a > b) + #(a == b) / 2: #(a > b) - #(a < b) = 2 U - n_a n_b.
    """
    a, b = _scores(a, "a"), _scores(b, "b")
    u = stats.mannwhitneyu(a, b).statistic  # U for `a` does not depend on the alternative
    return float(2.0 * u / (a.size * b.size) - 1.0)


def _median_difference(a, b, axis=-1):
    return np.median(a, axis=axis) - np.median(b, axis=axis)


def bootstrap_median_difference(
    a, b, confidence: float = 0.95, n_resamples: int = 9999, seed: int = 0
) -> tuple[float, float, float]:
    """Bootstrap confidence interval of median(a) - median(b).

    scipy.stats.bootstrap with `paired=False`: each sample is resampled on its own, keeping its
    size (a bootstrap stratified by arm). The interval is BCa; where BCa is undefined (it needs
    the jackknife to vary, which fails on degenerate data such as a constant sample) it falls
    back to the percentile interval from the same resamples. Returns (estimate, low, high).
    """
    a, b = _scores(a, "a"), _scores(b, "b")
    confidence = _confidence(confidence)
    estimate = float(_median_difference(a, b))
    kwargs = dict(confidence_level=confidence, paired=False, vectorized=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # DegenerateDataWarning: handled by the fallback below
        # random_state (not rng) so that the call works on every scipy >= 1.11.
        res = stats.bootstrap(
            (a, b), _median_difference, method="BCa", n_resamples=n_resamples,
            random_state=np.random.default_rng(seed), **kwargs,
        )
        low, high = res.confidence_interval
        if not (np.isfinite(low) and np.isfinite(high)):
            # n_resamples=0: reuse the resamples already drawn, only the interval changes.
            res = stats.bootstrap(
                (a, b), _median_difference, method="percentile", n_resamples=0,
                bootstrap_result=res, **kwargs,
            )
            low, high = res.confidence_interval
    return estimate, float(low), float(high)


def holm(pvalues) -> np.ndarray:
    """Holm-Bonferroni step-down adjusted p-values, in the input order.

    Sorted ascending p_(1) <= ... <= p_(m): adjusted p_(i) = max over j <= i of
    min(1, (m - j + 1) p_(j)). (scipy has no Holm: false_discovery_control is BH/BY.)
    """
    p = _scores(pvalues, "pvalues")
    bad = np.flatnonzero((p < 0) | (p > 1))
    if bad.size:
        raise ValueError(f"pvalues[{bad[0]}] is {p[bad[0]]}, outside [0, 1]")
    m = p.size
    order = np.argsort(p, kind="stable")
    stepped = np.minimum(1.0, (m - np.arange(m)) * p[order])
    adjusted = np.empty(m)
    adjusted[order] = np.maximum.accumulate(stepped)  # keep the adjusted values monotone
    return adjusted


def mean_curve_band(curves, confidence: float = 0.95, resamples: int = 2000,
                    seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean across runs, per generation, with a percentile bootstrap interval of that mean.

    `curves` has one row per run and one column per generation (e.g. best-so-far curves).
    scipy.stats.bootstrap resamples the runs (whole rows, the same resamples at every
    generation, so the band is one curve's) `resamples` times from a generator seeded with
    `seed`. A percentile interval of resampled means lies within the runs' range at each
    generation, so a band of distances never goes below 0 m, as a Student-t band does at
    n = 3. Needs at least two runs; where all runs agree the band collapses onto the mean.
    Returns (mean, low, high), each of length G.
    """
    confidence = _confidence(confidence)
    try:
        c = np.asarray(curves, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"curves: expected runs x generations of numbers, all rows of one length ({e})") from None
    if c.ndim != 2 or c.size == 0:
        raise ValueError(f"curves: expected a non-empty runs x generations array, got shape {c.shape}")
    if c.shape[0] < 2:
        raise ValueError(f"curves: a confidence band needs at least 2 runs, got {c.shape[0]}")
    bad = np.argwhere(~np.isfinite(c))
    if bad.size:
        run, gen = bad[0]
        raise ValueError(f"curves[{run}, {gen}] (run {run}, generation {gen}) is {c[run, gen]}")
    # Batches of about 2e7 resampled values bound the memory (160 MB).
    batch = max(1, int(2e7 // c.size))
    result = stats.bootstrap((c,), np.mean, axis=0, vectorized=True, method="percentile",
                             confidence_level=confidence, n_resamples=resamples, batch=batch,
                             random_state=np.random.default_rng(seed))   # as above: scipy >= 1.11
    low, high = result.confidence_interval
    # The mean of equal values can round an ulp past them: clip to the runs' range.
    low, high = np.clip(low, c.min(axis=0), c.max(axis=0)), np.clip(high, c.min(axis=0), c.max(axis=0))
    return c.mean(axis=0), low, high


def compare(
    arms: dict, baselines: list, confidence: float = 0.95, n_resamples: int = 9999, seed: int = 0,
    alternative: str = "greater",
) -> list[dict]:
    """Every non-baseline arm against every baseline arm, one row (a dict) per pair.

    Row keys: arm, baseline, alternative, n_arm, n_baseline, median_arm, median_baseline, U, p
    (of the Mann-Whitney test with that alternative; 'greater': the arm tends to be greater), cliffs_delta, median_diff, ci_low, ci_high (bootstrap CI of the median
    difference), p_holm (Holm-adjusted across all rows of the grid) and note. Rows come in the
    order of `arms`, then of `baselines`. Where either arm has fewer than 2 runs there is no
    test and no interval (a bootstrap of one value is meaningless): those are NaN, note says
    NOT_ENOUGH, and Holm's correction runs over the other rows.
    """
    baselines = list(baselines)
    if not baselines:
        raise ValueError("baselines: empty; name at least one arm of `arms`")
    unknown = [name for name in baselines if name not in arms]
    if unknown:
        raise ValueError(f"baselines {unknown} are not arms; arms are {list(arms)}")
    others = [name for name in arms if name not in baselines]
    if not others:
        raise ValueError(f"every arm {list(arms)} is a baseline; nothing to compare")
    scores = {name: _scores(x, f"arms[{name!r}]") for name, x in arms.items()}

    rows = []
    for name in others:
        for base in baselines:
            x, y = scores[name], scores[base]
            described = dict(arm=name, baseline=base, alternative=alternative, n_arm=x.size, n_baseline=y.size,
                             median_arm=float(np.median(x)), median_baseline=float(np.median(y)))
            if min(x.size, y.size) < 2:
                nan = float("nan")
                rows.append(described | dict(U=nan, p=nan, cliffs_delta=nan, median_diff=float(_median_difference(x, y)),
                                             ci_low=nan, ci_high=nan, note=NOT_ENOUGH))
                continue
            u, p = mann_whitney(x, y, alternative)
            diff, low, high = bootstrap_median_difference(
                x, y, confidence=confidence, n_resamples=n_resamples, seed=seed
            )
            rows.append(described | dict(U=u, p=p, cliffs_delta=cliffs_delta(x, y),
                                         median_diff=diff, ci_low=low, ci_high=high, note=""))
    holm_tested(rows)
    return rows


def holm_tested(rows: list) -> None:
    """Set each row's p_holm: Holm over the rows with a test, NaN for the others."""
    tested = [row for row in rows if not row.get("note")]
    for row in rows:
        row["p_holm"] = float("nan")
    if tested:
        for row, adjusted in zip(tested, holm([row["p"] for row in tested])):
            row["p_holm"] = float(adjusted)
