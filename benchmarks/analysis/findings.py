"""What a study found, in sentences generated from its stats.csv rows (never written by hand).

The rows are those of benchmarks.analysis.tables.stats_rows: per setting, every SCOPE arm against every
baseline (one-sided, SCOPE greater) and every other SCOPE arm against the study's first one
(two-sided); where the optimizer is a grid axis, also each SCOPE arm under one optimizer against
itself under another (two-sided; their setting is across_setting's, their arms by_optimizer's);
where a setting has a damage, rows whose `measure` names a figure of the damage
(benchmarks.analysis.damage.MEASURES) rather than the final best distance; Holm's correction
across all of them. A difference is called significant when its Holm-adjusted p is below ALPHA.
"""

from __future__ import annotations

import csv
import io
import math
import sys
from pathlib import Path

from benchmarks.harness.study import Study
from dynamics.urdf import NUMBER
from evolution.io.bounds import BOUNDS
from evolution.io.cli import Parser, nonempty_path, run_main, summary
from evolution.io.files import read_regular
from evolution.trial.recovery import SHARE

__all__ = ["ALPHA", "ACROSS", "across_setting", "by_optimizer", "is_across", "best_arms", "significant", "headline",
           "damage_figure", "findings", "main"]

ALPHA = 0.05
ACROSS = "across optimizers"   # the setting of the rows that compare optimizers


def across_setting(rest: str) -> str:
    """The setting of the rows comparing optimizers, within `rest` (the other grid axes' label)."""
    return f"{rest},{ACROSS}" if rest else ACROSS


def is_across(row) -> bool:
    return row["setting"].split(",")[-1] == ACROSS


def by_optimizer(arm: str, optimizer: str) -> str:
    """What an across-optimizers row calls an arm run by an optimizer: 'scope-6x9 with cmaes'."""
    return f"{arm} with {optimizer}"


def _arm_and_optimizer(name: str) -> tuple:
    """by_optimizer's arm and optimizer back."""
    arm, _, optimizer = name.partition(" with ")
    return arm, optimizer


def _float(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def _tested(row) -> bool:
    return not row.get("note") and math.isfinite(_float(row["p_holm"]))


def _settings(rows) -> list:
    """The grid's settings, in table order (not the across-optimizers comparisons')."""
    return list(dict.fromkeys(r["setting"] for r in rows if not is_across(r)))


def _label(setting: str) -> str:
    return setting.replace("sensor_noise=", "sensor noise ").replace("=", " ").replace(",", ", ") or "all trials"


def _with(setting: str) -> str:
    """The start of a sentence about a setting: 'With sensor noise 0.0, a' or 'A'."""
    return f"With {_label(setting)}, a" if setting else "A"


UNITS = {"": " m", "retained": "", "reactivity": "", "recovery_evaluations": " evaluations", "best_after": " m"}


def _unit(row) -> str:
    return UNITS.get(row.get("measure") or "", "")


def _diff(row) -> str:
    """'+0.84 m (95 % CI [0.1, 1.5]; Cliff's delta 0.31; Holm p = 0.02)'."""
    d, low, high = (_float(row[k]) for k in ("median_diff", "ci_low", "ci_high"))
    if not _tested(row):
        return f"{d:+.2f}{_unit(row)} ({row.get('note') or 'untested'})"
    return (f"{d:+.2f}{_unit(row)} (95 % CI [{low:+.2f}, {high:+.2f}]; Cliff's delta {_float(row['cliffs_delta']):+.2f}; "
            f"Holm p = {_float(row['p_holm']):.2g})")


def _medians(rows, setting: str) -> dict:
    """arm -> median final best of a setting, from the rows' own medians."""
    out = {}
    for r in rows:
        if r["setting"] == setting:
            out[r["arm"]], out[r["baseline"]] = _float(r["median_arm"]), _float(r["median_baseline"])
    return out


def best_arms(rows) -> dict:
    """setting -> (arm with the highest median final best, its median)."""
    out = {}
    for setting in _settings(rows):
        medians = _medians(rows, setting)
        arm = max(medians, key=medians.get)
        out[setting] = (arm, medians[arm])
    return out


def significant(rows) -> list:
    """The rows whose Holm-adjusted p is below ALPHA, in table order."""
    return [r for r in rows if _tested(r) and _float(r["p_holm"]) < ALPHA]


def _split(rows, setting: str):
    """(rows against baselines, rows against the reference SCOPE arm, that arm) of a setting."""
    mine = [r for r in rows if r["setting"] == setting]
    versus_baselines = [r for r in mine if r["alternative"] == "greater"]
    within = [r for r in mine if r["alternative"] == "two-sided"]
    reference = within[0]["baseline"] if within else (versus_baselines[0]["arm"] if versus_baselines else None)
    return versus_baselines, within, reference


def _verdict(arm: str, against: list) -> str:
    won = [r["baseline"] for r in against if _tested(r) and _float(r["p_holm"]) < ALPHA]
    lost = [r["baseline"] for r in against if r["baseline"] not in won]
    if not against:
        return f"`{arm}` was compared with no baseline"
    if not lost:
        return f"`{arm}` beats `{won[0]}`" if len(won) == 1 else f"`{arm}` beats all {len(against)} baselines"
    if not won:
        return f"`{arm}` beats none of the baselines"
    return (f"`{arm}` beats {', '.join(f'`{b}`' for b in won)} but not {', '.join(f'`{b}`' for b in lost)}, "
            "so the answer depends on the baseline's reading of the history")


def headline(rows, generations: int) -> list:
    """Up to three sentences: SCOPE against the baselines, the keeps and sparsities, and noise;
    for a grid of other axes (robots, damage), a sentence per setting, and per damaged setting
    one on what the damage did."""
    measured = [r for r in rows if r.get("measure")]
    rows = [r for r in rows if not r.get("measure")]
    settings = _settings(rows)
    if not settings:
        return ["This study has no comparison: it needs at least one SCOPE arm and one baseline."]
    if any(is_across(r) for r in rows):
        return _optimizers_headline(rows, settings, generations)
    if {k for s in settings for k in Study.axes_of(s)} - {"sensor_noise"}:
        return ([f"After {generations} generations:"] + _setting_sentences(rows, settings)
                + _damage_sentences(measured))
    clean, sentences = settings[0], []
    versus, within, reference = _split(rows, clean)
    if reference and versus:
        mine = [r for r in versus if r["arm"] == reference]
        median = _medians(rows, clean)[reference]
        sentences.append(
            f"{_with(clean)}fter {generations} generations `{reference}` reaches a median best distance "
            f"of {median:.2f} m; its median difference is " + ", ".join(f"{_diff(r)} from `{r['baseline']}`"
                                                                        for r in mine)
            + f": {_verdict(reference, mine)}.")
    if within:
        best = max(within, key=lambda r: _float(r["median_diff"]))
        differ = [r for r in within if _tested(r) and _float(r["p_holm"]) < ALPHA]
        tail = ("no keep or sparsity differs significantly from it after Holm" if not differ else
                "significant after Holm: " + ", ".join(f"`{r['arm']}` ({_float(r['median_diff']):+.2f} m)"
                                                      for r in differ))
        sentences.append(f"Among the SCOPE variants the best against `{reference}` is `{best['arm']}`, "
                         f"{_diff(best)}; {tail}.")
    if len(settings) > 1:
        noisy = settings[-1]
        n_versus, n_within, _ = _split(rows, noisy)
        sparse = [r for r in n_within if "-p" in r["arm"]]
        clean_sparse = {r["arm"]: r for r in within if "-p" in r["arm"]}
        parts = [f"`{r['arm']}` {_diff(r)}" + (f" (without noise {_float(clean_sparse[r['arm']]['median_diff']):+.2f} m)"
                                               if r["arm"] in clean_sparse else "") for r in sparse]
        helps = [r for r in sparse if _tested(r) and _float(r["p_holm"]) < ALPHA and _float(r["median_diff"]) > 0]
        mine = [r for r in n_versus if r["arm"] == reference]
        sentence = f"With {_label(noisy)}, "  # a second setting always has a label
        if parts:
            sentence += (f"sparsifying against `{reference}` gives " + ", ".join(parts) + "; "
                         + ("sparsification helps significantly" if helps else
                            "sparsification gives no significant help") + ", and ")
        sentences.append(sentence + _verdict(reference, mine) + " (median differences "
                         + ", ".join(f"{_float(r['median_diff']):+.2f} m from `{r['baseline']}`" for r in mine) + ").")
    return sentences


def _setting_sentences(rows, settings: list) -> list:
    """A sentence per setting: its reference SCOPE arm against the baselines."""
    sentences = []
    for setting in settings:
        versus, _, reference = _split(rows, setting)
        mine = [r for r in versus if r["arm"] == reference]
        if mine:
            sentences.append(
                f"With {_label(setting)}, `{reference}` reaches a median best distance of "
                f"{_medians(rows, setting)[reference]:.2f} m; its median difference is "
                + ", ".join(f"{_diff(r)} from `{r['baseline']}`" for r in mine) + f": {_verdict(reference, mine)}.")
    return sentences


MEASURED = {"retained": "keeps a median {} of its level right after the damage",
            "recovery_evaluations": f"takes a median {{}} evaluations to return to {SHARE:.0%} of it (a trial that "
                                    "did not return counts as one more than it had left)",
            "reactivity": "its best controller from before walks {} times as far on the damaged robot as on the "
                          "intact one",
            "best_after": "its best after the damage is a median {} m"}


def damage_figure(name: str, value) -> str:
    """A median of a damage's figure as the findings and the report write it: a count of
    evaluations whole, a distance, time or ratio to 3 significant digits."""
    return f"{_float(value):.0f}" if name == "recovery_evaluations" else f"{_float(value):.3g}"


def _damage_sentences(rows) -> list:
    """A sentence per damaged setting: its reference SCOPE arm's medians of each measure, the
    baselines' beside them, and the measures whose differences are significant after Holm."""
    sentences = []
    for setting in dict.fromkeys(r["setting"] for r in rows):
        mine = [r for r in rows if r["setting"] == setting]
        arm = mine[0]["arm"]
        parts = []
        for measure, words in MEASURED.items():
            these = [r for r in mine if r["measure"] == measure and r["arm"] == arm]
            if these:
                others = ", ".join(f"`{r['baseline']}` {damage_figure(measure, r['median_baseline'])}" for r in these)
                parts.append(words.format(damage_figure(measure, these[0]["median_arm"])) + f" ({others})")
        hits = [r for r in mine if r["arm"] == arm and _tested(r) and _float(r["p_holm"]) < ALPHA]
        verdict = ("; significant after Holm: " + ", ".join(f"{r['measure']} against `{r['baseline']}` {_diff(r)}"
                                                            for r in hits)) if hits else \
            "; no difference from a baseline is significant after Holm"
        sentences.append(f"With {_label(setting)}, `{arm}` " + "; ".join(parts) + verdict + ".")
    return sentences


def _optimizers_headline(rows, settings: list, generations: int) -> list:
    """A sentence per optimizer (its reference SCOPE arm against the baselines), then one per
    SCOPE arm across the optimizers (which one it prefers)."""
    sentences = [f"Every optimizer had the SSGA's budget of {generations} generations (the same evaluations)."]
    sentences += _setting_sentences(rows, settings)
    across = [r for r in rows if is_across(r)]
    optimizers = list(dict.fromkeys(Study.axes_of(s)["optimizer"] for s in settings
                                    if "optimizer" in Study.axes_of(s)))   # in the grid's order
    for setting, arm in dict.fromkeys((r["setting"], _arm_and_optimizer(r["arm"])[0]) for r in across):
        mine = [r for r in across if r["setting"] == setting and _arm_and_optimizer(r["arm"])[0] == arm]
        found = _medians(mine, setting)
        medians = {by_optimizer(arm, o): found[by_optimizer(arm, o)] for o in optimizers if by_optimizer(arm, o) in found}
        best = max(medians, key=medians.get)
        favourite = _arm_and_optimizer(best)[1]
        wins = all(_tested(r) and _float(r["p_holm"]) < ALPHA for r in mine if best in (r["arm"], r["baseline"]))
        differ = [r for r in mine if _tested(r) and _float(r["p_holm"]) < ALPHA]
        where = ",".join(setting.split(",")[:-1])
        reached = ", ".join(f"{m:.2f} m with `{_arm_and_optimizer(name)[1]}`" for name, m in medians.items())
        pairs = ", ".join(f"`{_arm_and_optimizer(r['arm'])[1]}` against `{_arm_and_optimizer(r['baseline'])[1]}` "
                          f"{_diff(r)}" for r in differ)
        sentences.append(
            f"Across the optimizers{f' ({_label(where)})' if where else ''}, `{arm}` reaches {reached}; it does "
            f"best with `{favourite}`, " + ("significantly against each other optimizer after Holm" if wins else
                                            "not significantly against every other optimizer after Holm")
            + (f" ({pairs})." if differ else " (no two optimizers differ significantly)."))
    return sentences


def findings(rows, generations: int) -> list:
    """Markdown lines for the report: the headline, the best arm per setting, the significant
    differences after Holm."""
    md = [" ".join(headline(rows, generations)), ""]
    if not rows:
        return md
    distances = [r for r in rows if not r.get("measure")]
    md += ["Best median final best distance per setting: "
           + "; ".join(f"{_label(s)}: `{arm}` ({median:.2f} m)" for s, (arm, median) in best_arms(distances).items())
           + ".", ""]
    hits = significant(rows)
    tested = sum(_tested(r) for r in rows)
    md.append(f"Significant after Holm's correction (p < {ALPHA}) across all {tested} tested comparisons: "
              + ("; ".join(f"`{r['arm']}` vs `{r['baseline']}` ({_label(r['setting'])}"
                           f"{', ' + r['measure'] if r.get('measure') else ''}, {r['alternative']}): "
                           f"{_float(r['median_diff']):+.2f}{_unit(r)}, Holm p = {_float(r['p_holm']):.2g}" for r in hits)
                 if hits else "none") + ".")
    return md + [""]


STATS_BYTES = 10_000_000   # the medium study's stats.csv is 4 kB
# Every row's figures that the sentences print, and those of a tested row (no note).
FIGURES = ("median_arm", "median_baseline", "median_diff")
ALTERNATIVES = ("greater", "less", "two-sided")   # scipy.stats' names of a test's alternative
LARGEST = 1e6   # metres: a distance beyond it is no walk's (an evaluation lasts 15 s)
RANGES = {"p_holm": (0.0, 1.0), "p": (0.0, 1.0), "cliffs_delta": (-1.0, 1.0)}
TESTED_FIGURES = ("p_holm", "ci_low", "ci_high", "cliffs_delta")


def read_stats(path: Path) -> list:
    """The rows of a study's stats.csv; ValueError naming the line of the first that the
    sentences cannot use (a missing column, a figure that is not a finite number)."""
    try:
        text = read_regular(path, STATS_BYTES).decode()
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a text file (byte {e.start} is {e.object[e.start]:#04x})") from None
    rows = list(csv.DictReader(io.StringIO(text, newline="")))
    if not rows:
        raise ValueError(f"{path}: no comparison rows (an empty or header-only file)")
    for line, row in enumerate(rows, 2):
        missing = [k for k in ("setting", "arm", "baseline", "alternative", "note", *FIGURES, *TESTED_FIGURES)
                   if row.get(k) is None]
        if missing:
            raise ValueError(f"{path}:{line}: no {', '.join(missing)} (not a stats.csv of benchmarks.ablate)")
        if row["alternative"] not in ALTERNATIVES:
            raise ValueError(f"{path}:{line}: alternative {row['alternative']!r} is none of {', '.join(ALTERNATIVES)}")
        for key in FIGURES + (() if row["note"] else TESTED_FIGURES):
            low, high = RANGES.get(key, (-LARGEST, LARGEST))
            if not (NUMBER.fullmatch(row[key].strip()) and low <= _float(row[key]) <= high):
                raise ValueError(f"{path}:{line}: {key} {row[key]!r} is not a number in [{low:g}, {high:g}]")
    return rows


def main(argv=None) -> int:
    """python -m benchmarks.analysis.findings STATS.csv --generations G: the headline, as the README shows it."""
    p = Parser(prog="python -m benchmarks.analysis.findings", description=summary(main.__doc__))
    p.add_argument("stats", type=nonempty_path, help="a study's stats.csv")
    p.add_argument("--generations", type=int, required=True, help="the study's generations")
    args = p.parse_args(argv)
    if not 0 <= args.generations <= BOUNDS["generations"]:
        p.error(f"--generations must be in [0, {BOUNDS['generations']:,}], got {args.generations}")
    try:
        text = " ".join(headline(read_stats(args.stats), args.generations))
    except (OSError, KeyError, ValueError) as e:
        print(f"python -m benchmarks.analysis.findings: error: {e}", file=sys.stderr)   # each names the file
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    run_main(main)
