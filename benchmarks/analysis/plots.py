"""The study's figures (PNG, matplotlib): curves, the keep x sparsity heatmap, DCT heatmaps.

Plotting only: the numbers come from benchmarks.analysis.stats and the results table. Every figure has
a fixed size in inches at DPI (no tight bounding box), so its pixel size is known in advance:
pixel_size(name, panels).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files only; no display needed

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib import patheffects  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from benchmarks.analysis import stats  # noqa: E402

__all__ = ["DPI", "SIZES", "pixel_size", "curves", "ratios", "heatmap", "dct_heatmaps", "profiles", "recovery"]

DPI = 100
# inches; curves and heatmap per panel
SIZES = {"curves": (6.5, 4.8), "ratios": (7.5, 4.8), "heatmap": (5.5, 4.5), "dct": (13.0, 4.2),
         "profiles": (6.5, 4.8), "recovery": (6.5, 4.8)}
WEBOTS_LABEL = "Webots (authors), different simulator"


def pixel_size(name: str, panels: int = 1) -> tuple:
    """(width, height) in pixels of figure `name`; `panels` multiplies the width of the
    heatmap, the profiles and the curves (one panel per setting, and one for the authors' curves)."""
    w, h = SIZES[name]
    return round(w * (panels if name in ("heatmap", "curves", "profiles", "recovery") else 1) * DPI), round(h * DPI)


def _save(fig, path) -> None:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def curves(curves_by_setting: dict, webots, path, shared_scale: bool = True) -> None:
    """Mean best-so-far per generation with 95 % bands (the paper's Figure 3), per arm.

    curves_by_setting: setting label -> arm -> (runs, generations + 1) best-so-far array. One
    panel per setting, on a shared scale unless shared_scale is False (settings of different
    bodies, whose distances differ several times over); webots (benchmarks.analysis.authors
    mean_curves, or None) gets the last panel: another simulator, another scale.
    """
    panels = len(curves_by_setting) + 1
    w, h = SIZES["curves"]
    fig, axes = plt.subplots(1, panels, figsize=(w * panels, h), layout="constrained", squeeze=False)
    *ours, theirs = axes[0]
    arms = list(dict.fromkeys(a for by_arm in curves_by_setting.values() for a in by_arm))
    colours = dict(zip(arms, plt.cm.tab10(np.arange(len(arms)) % 10)))
    for ax, (setting, by_arm) in zip(ours, curves_by_setting.items()):
        for k, (arm, runs) in enumerate(by_arm.items()):
            runs = np.asarray(runs, dtype=float)
            generation = np.arange(runs.shape[1])
            if len(runs) >= 2:
                mean, low, high = stats.mean_curve_band(runs)
                ax.fill_between(generation, low, high, color=colours[arm], alpha=0.12, linewidth=0)
            else:
                mean = runs[0]
            # baselines dashed, so that ten colours tell fifteen arms apart
            ax.plot(generation, mean, "-" if arm.startswith("scope") else "--", color=colours[arm],
                    label=f"{arm} (n={len(runs)})")
        ax.set(title=f"This simulator{': ' + setting if setting else ''}", xlabel="generation",
               ylabel="mean best distance so far (m), 95 % band")
        ax.legend(fontsize="x-small")
    top = max(ax.get_ylim()[1] for ax in ours)
    for ax in ours:
        ax.set_ylim(0, top if shared_scale else None)
    if webots is not None:
        for arm, colour in (("scope", "tab:blue"), ("baseline", "tab:red")):
            theirs.plot(webots["generation"], webots[f"{arm}_mean_best_so_far"], color=colour,
                        label=f"{arm} (mean of 500 runs)")
        theirs.legend(fontsize="small")
    else:
        theirs.text(0.5, 0.5, "authors' mean curves not found", ha="center", va="center",
                    transform=theirs.transAxes)
    theirs.set(title=WEBOTS_LABEL, xlabel="generation", ylabel="best distance so far (m)")
    _save(fig, path)


def recovery(panels: dict, window: int, path) -> None:
    """The drop and the recovery: one panel per damage, title -> (lines, strike evaluation), lines
    (arm, "damaged" | "intact") -> the median over trials of the rolling median of `window`
    evaluations' distances, from the window that ends at evaluation `window` on. Damaged solid,
    the undamaged setting's dashed in the arm's colour; the strike a vertical line."""
    w, h = SIZES["recovery"]
    fig, axes = plt.subplots(1, len(panels), figsize=(w * len(panels), h), layout="constrained", squeeze=False,
                             sharey=True)
    arms = list(dict.fromkeys(arm for lines, _ in panels.values() for arm, _ in lines))
    colours = dict(zip(arms, plt.cm.tab10(np.arange(len(arms)) % 10)))
    for ax, (title, (lines, strike)) in zip(axes[0], panels.items()):
        for (arm, kind), line in lines.items():
            ax.plot(np.arange(len(line)) + window, line, "-" if kind == "damaged" else "--", color=colours[arm],
                    linewidth=1.0 if kind == "damaged" else 0.8, label=f"{arm}, {kind}")
        ax.axvline(strike, color="black", linewidth=0.8, linestyle=":", label="damage")
        ax.set(title=title, xlabel="evaluation",
               ylabel=f"median over trials of the rolling median of {window} distances (m)")
        ax.set_ylim(bottom=0)
        ax.legend(fontsize="x-small")
    _save(fig, path)


def ratios(ours: dict, webots: dict, path) -> None:
    """Best-so-far ratios (generation g over generation 0) of ours and the authors' curves on
    one axis, over our generations: the shapes compared where the distances cannot be.

    ours, webots: label -> ratio per generation (webots' cut to our length by the caller)."""
    fig, ax = plt.subplots(figsize=SIZES["ratios"], layout="constrained")
    colours = plt.cm.tab10(np.arange(len(ours)) % 10)
    for colour, (label, ratio) in zip(colours, ours.items()):
        ax.plot(np.arange(len(ratio)), ratio, color=colour, label=label)
    for style, (label, ratio) in zip(("k-", "k--"), webots.items()):
        ax.plot(np.arange(len(ratio)), ratio, style, linewidth=2, label=label)
    ax.set(title="Shape of the curves: mean best so far over its generation-0 value",
           xlabel="generation", ylabel="best so far, ratio to generation 0")
    ax.legend(fontsize="x-small")
    _save(fig, path)


def heatmap(medians_by_setting: dict, path) -> None:
    """Median final best over keep (rows) x sparsity (columns), one panel per setting.

    medians_by_setting: setting label -> {(keep label, sparsity): median}. An empty dict
    draws a panel that says the study has no scope arms.
    """
    panels = max(1, len(medians_by_setting))
    w, h = SIZES["heatmap"]
    fig, axes = plt.subplots(1, panels, figsize=(w * panels, h), layout="constrained", squeeze=False)
    for ax, (setting, medians) in zip(axes[0], medians_by_setting.items() or [("", {})]):
        if not medians:
            ax.text(0.5, 0.5, "no scope arms in this study", ha="center", va="center", transform=ax.transAxes)
            ax.set_axis_off()
            continue
        keeps = list(dict.fromkeys(k for k, _ in medians))
        sparsities = sorted({p for _, p in medians})
        grid = np.full((len(keeps), len(sparsities)), np.nan)
        for (keep, p), value in medians.items():
            grid[keeps.index(keep), sparsities.index(p)] = value
        image = ax.imshow(grid, cmap="viridis", aspect="auto")
        for (i, j), value in np.ndenumerate(grid):
            if np.isfinite(value):
                ax.text(j, i, f"{value:.2f}", ha="center", va="center", color="w",
                        path_effects=[patheffects.withStroke(linewidth=2, foreground="k")])
        ax.set_xticks(range(len(sparsities)), [f"p{p:g}" for p in sparsities])
        ax.set_yticks(range(len(keeps)), keeps)
        ax.set(xlabel="sparsity percentile", ylabel="keep (k1 x k2)",
               title=f"median final best (m){' — ' + setting if setting else ''}")
        fig.colorbar(image, ax=ax, label="m")
    _save(fig, path)


def dct_heatmaps(history, keep: tuple, path, title: str = "") -> None:
    """|DCT-II| of a pose history at full size and truncated to keep (the paper's Figure 2)."""
    from scope import dct2

    coefficients = dct2(torch.as_tensor(np.asarray(history), dtype=torch.float64)).abs().numpy()
    k1, k2 = keep
    block = coefficients[:k1, :k2]
    top = coefficients.max()
    # Log colours: the energy sits in a few low frequencies, the rest spans decades.
    norm = LogNorm(vmin=max(top * 1e-6, np.finfo(float).tiny), vmax=max(top, np.finfo(float).tiny))
    fig, (full, kept) = plt.subplots(1, 2, figsize=SIZES["dct"], layout="constrained",
                                     gridspec_kw={"width_ratios": [3, 1]})
    m, n = coefficients.shape
    floor = norm.vmin  # zeros (empty history slots, exact cancellations) at the bottom colour
    image = full.imshow(np.maximum(coefficients, floor), norm=norm, cmap="magma", aspect="auto",
                        interpolation="nearest")
    full.add_patch(plt.Rectangle((-0.5, -0.5), k2, k1, fill=False, edgecolor="cyan", linewidth=1.5))
    full.set(title=f"|C| = |DCT2(M)|, full {m} x {n}{title}", xlabel="frequency along the history (k2)",
             ylabel="frequency across legs (k1)")
    kept.imshow(np.maximum(block, floor), norm=norm, cmap="magma", aspect="auto", interpolation="nearest")
    kept.set(title=f"kept block {k1} x {k2}", xlabel="k2", ylabel="k1")
    for axis in (full.xaxis, full.yaxis, kept.xaxis, kept.yaxis):
        axis.set_major_locator(MaxNLocator(integer=True))  # coefficients sit at whole indices
    fig.colorbar(image, ax=[full, kept], label="|coefficient|")
    _save(fig, path)


def profiles(by_setting: dict, path) -> None:
    """Performance profiles (benchmarks.analysis.rliable_stats.profiles), a panel per setting:
    each arm's share of trials above tau, with its band."""
    w, h = SIZES["profiles"]
    fig, axes = plt.subplots(1, len(by_setting), figsize=(w * len(by_setting), h), squeeze=False, sharey=True)
    for ax, (setting, (taus, arms)) in zip(axes[0], by_setting.items()):
        for arm, (profile, low, high) in arms.items():
            line, = ax.plot(taus, profile, label=arm)
            ax.fill_between(taus, low, high, color=line.get_color(), alpha=0.12, linewidth=0)
        ax.set(xlabel="tau: final best distance (m)", title=setting or "all trials", ylim=(0, 1.02))
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    axes[0][0].set_ylabel("share of trials with final best > tau")
    fig.tight_layout()
    _save(fig, path)
