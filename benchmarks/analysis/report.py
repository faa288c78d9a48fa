"""report.md of a study: configuration, results, statistics (rliable's too), figures, timing and estimates.

The report only reads: the results table, the statistics and the data files that
benchmarks.analysis.figure_data computed from the trials (best-so-far curves, the plausibility count and
the best individuals' replays); it draws the figures from them and writes the text, a section
function per part of report.md.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np

from benchmarks.analysis import bodies, curves, figure_data, findings, plots, rliable_stats
from benchmarks.harness.cost import cost_rows, duration
from benchmarks.analysis.damage import damage_section
from benchmarks.analysis import markdown
from benchmarks.analysis import authors
from benchmarks.harness.paths import portable_path
from benchmarks.analysis.reproduce import STATEMENT
from benchmarks.harness.presets import DESIGNS, PRESETS
from evolution.io.files import write_text
from evolution.trial.protocols import get_protocol

__all__ = ["FIGURES", "write_report", "for_publication"]

FIGURES = {  # file -> caption (the report names each file beside its image)
    "curves.png": "Mean best-so-far distance per generation over the trials of each arm (for CMA-ES and "
                  "MAP-Elites, per the SSGA's generation of budget: the best of the first population + 2 x "
                  "generation evaluations), with 95 % "
                  "bands (percentile bootstrap of the mean over trials, inside the trials' range; the paper's "
                  "Figure 3), one panel per setting on one scale (each robot on its own where the robots "
                  "differ). Right: the authors' mean curves "
                  "over their 500 runs per arm, from Webots, a different simulator: compare shapes, not values.",
    "ratios.png": "The shape of the curves: each arm's mean best-so-far over its generation-0 value, ours "
                  "(first setting) and the authors' Webots curves (black) over the same generations.",
    "heatmap.png": "Median final best distance over keep (k1 x k2) and sparsity percentile, scope arms only.",
    "dct.png": "|DCT-II| of a real recorded pose history (the replay of the best individual of a SCOPE "
               "arm) at full size and the top-left block its arm keeps (the paper's Figure 2); log colour "
               "scale. Drawn only where the study has a SCOPE arm: the baselines see no DCT.",
    "walk.gif": "The replay that walks farthest of the arms' replays below (each arm's best trial, its "
                "best genome replayed from a standing start for one evaluation), a 3-D stick figure from "
                "the recorded base pose and joint angles.",
}


def _num(x, digits=3) -> str:
    return f"{float(x):.{digits}g}"


def _medians(table: list) -> dict:
    by_setting = {}
    for row in table:
        cell = by_setting.setdefault(row["setting"], {})
        if row["kind"] == "scope":
            keep = row["keep"] + ("-dense" if row["dense"] else "")
            cell.setdefault((keep, float(row["sparsity"])), []).append(float(row["final_best"]))
    return {s: {k: float(np.median(v)) for k, v in cells.items()} for s, cells in by_setting.items()}


def for_publication(md: str, left_out: tuple = ()) -> str:
    """The report for a copy without its replay pages (2 MB each) and the figures `left_out`:
    their links become names."""
    md = re.sub(r"\[(replay-[\w.+-]+\.html)\]\(\1\)", r"`\1`", md)
    for name in left_out:
        md = md.replace(f"![{name}]({name})", f"(`{name}` is not in this copy of the report: the study's "
                                              "output directory holds it.)")
    return md.replace(REPLAYS_INTRO, REPLAYS_INTRO + " " + REPLAYS_UNPUBLISHED)


REPLAYS_INTRO = "One self-contained page per arm"
REPLAYS_UNPUBLISHED = ("(This copy of the report is published without them: the study's output "
                       "directory holds them; `python -m evolution.replay TRIAL_DIR --html OUT.html` writes one.)")


# --- the report ------------------------------------------------------------------------------
def _draw(out: Path, data, webots, table: list, generations: int, config_of, one_body: bool) -> tuple:
    """The figures, from the data files: (first setting, our shape ratios, the authors').
    one_body: every trial's robot is the same (the curves' panels then share a scale)."""
    from benchmarks.analysis.animation import walk_gif
    from evolution.replay.walk import damaged_joints
    from evolution.replay.viewer import write_html

    robot_of = lambda trial_dir: config_of(trial_dir).load_robot()

    plots.curves(data.curves, webots, out / "curves.png", shared_scale=one_body)
    first_setting, ours, theirs = curves.shape(data.curves, webots, generations)
    plots.ratios(*curves.shape_labels(first_setting, ours, theirs), out / "ratios.png")
    plots.heatmap(_medians(table), out / "heatmap.png")
    if data.dct is not None:
        d = data.dct["meta"]
        plots.dct_heatmaps(data.dct["history"], tuple(d["keep"]), out / "dct.png",
                           f" ({d['arm']} trial {d['trial']}, t = {data.dct['times'][-1]:.0f} s)")
    else:
        (out / "dct.png").unlink(missing_ok=True)   # an earlier report's, of other arms
    walked = farthest_replay(data)
    walk_gif(robot_of(walked["meta"]["dir"]), walked, out / "walk.gif", seconds=walked["meta"]["evaluation_seconds"],
             title=f"{walked['meta']['arm']} trial {walked['meta']['trial']}: ")
    for replay in data.replays:
        m = replay["meta"]
        robot = robot_of(m["dir"])   # a damaged trial's page marks its damaged leg, as evolution.replay's does
        write_html(out / f"replay-{m['arm']}.html", robot, replay,
                   f"{m['arm']} trial {m['trial']}" + (f" ({m['setting']})" if m["setting"] else ""),
                   damaged_joints(config_of(m["dir"]), robot))
    return first_setting, ours, theirs


PUBLISHED_PRESETS = ("medium", "long", "optimizers")   # the studies in docs/results/


def _span(names, key: str) -> str:
    """'20 to 30': the range of a preset value (trials, or settings.generations) over presets."""
    values = sorted({PRESETS[n][key] if key in PRESETS[n] else PRESETS[n]["settings"][key] for n in names})
    return f"{values[0]:,}" if len(values) == 1 else f"{values[0]:,} to {values[-1]:,}"


def _header(study, s: dict) -> list:
    md = [f"# SCOPE ablation study `{study.name}`", ""]
    if study.smoke:
        md += [f"> **Smoke-scale study, too small for conclusions.** {study.trials} trials per arm and "
               f"{s['generations']} generations (population {s['population']}) check that every part of "
               f"the pipeline runs. The published studies (docs/results/) have {_span(PUBLISHED_PRESETS, 'trials')} "
               f"trials per arm and {_span(PUBLISHED_PRESETS, 'generations')} generations (`--preset "
               f"{'`, `'.join(PUBLISHED_PRESETS)}`); the authors' own "
               f"experiment had {PRESETS['reference']['trials']} trials per arm of "
               f"{PRESETS['reference']['settings']['generations']:,} generations (`--preset reference`).", ""]
    return md


def _findings_section(study, comparisons: list, generations: int, table: list = ()) -> list:
    md = ["## Findings", "", *bodies.warning(list(table)), *findings.findings(comparisons, generations)]
    if study.name in DESIGNS:
        md += [f"**Design of the `{study.name}` preset.** {DESIGNS[study.name]}", ""]
    return md


def _portable(value):
    """A setting as a report shows it: a path (robot, joint-limits file) relative to the repository."""
    if isinstance(value, list):
        return [_portable(v) for v in value]
    return portable_path(value) if isinstance(value, str) and Path(value).is_absolute() else value


def _plain(text) -> str:
    """Text of a robot's file as report.md shows it: as text, never as markup, a link or a cell break."""
    text = " ".join(str(text).split())
    for raw, shown in (("&", "&amp;"), ("<", "&lt;"), (">", "&gt;"), ("|", "\\|"), ("`", "&#96;"),
                       ("[", "\\["), ("]", "\\]")):
        text = text.replace(raw, shown)
    return text


def _name(text) -> str:
    """A link's or a joint's name: in code where it is a plain identifier, else as _plain text."""
    return f"`{text}`" if re.fullmatch(r"[\w.+-]+", str(text), re.ASCII) else _plain(text)


def _robot_rows(robots: list) -> list:
    """A row per robot of the study (a row "robot NAME" each where a grid has several), and what
    was left out of its file."""
    rows = []
    for robot in robots:
        name = "robot" if len(robots) == 1 else f"robot {_plain(robot.name)}"
        rows += [(name, f"{_plain(robot.name)}: {robot.n_legs} legs x {robot.joints_per_leg} joints, "
                        f"{robot.mass:.1f} kg; feet {', '.join(_name(f) for f in robot.feet)}; "
                        f"stance: {_plain(robot.stance_source)}"),
                 *((f"left out of {_plain(robot.name)}'s file" if len(robots) > 1 else "left out of the robot's file",
                    _plain(note)) for note in robot.notes)]
    return rows


def _configuration_section(study, s: dict, tasks: list, robots: list, command: str) -> list:
    return ["## Configuration", "",
            markdown.table(("", "value"), [
                *_robot_rows(robots),
                ("arms", ", ".join(f"`{a}`" for a in study.arms)),
                ("baselines", ", ".join(f"`{a}`" for a in study.baselines) or "none"),
                ("trials per arm and setting", study.trials), ("study seed", study.seed),
                *((f"settings.{k}", f"`{_portable(v)}`") for k, v in s.items()),
                ("trials / evaluations", f"{len(tasks)} / {sum(t.evaluations for t in tasks):,}")]),
            "", f"Command: `{command}`. The resolved study: [study.toml](study.toml) "
                "(`--config` reads it back); versions, seed and command line: [manifest.json](manifest.json).", ""]


def _reproduction_section(cpu: dict | None) -> list:
    """The machine that ran the trials (benchmarks.harness.machine.describe) and what reruns give."""
    ran = (f"This run's CPU: {cpu['cpu']} ({cpu['machine']}; {', '.join(cpu['kernel_features']) or 'no FMA'})."
           if isinstance(cpu, dict) else "The run recorded no CPU model.")
    return ["## Reproducing it", "", f"{ran} {STATEMENT}", ""]


def _results_section(table: list, tasks: list, data) -> list:
    md = ["## Results", "", f"One row per trial: [results.csv](results.csv) ({len(table)} finished of "
          f"{len(tasks)}). Final best distance (m), the best DistanceDifference of each trial "
          "(docs/method.md, section 7):", ""]
    groups, fallen = {}, {}
    for r in table:
        groups.setdefault((r["setting"], r["arm"]), []).append(float(r["final_best"]))
        fallen.setdefault((r["setting"], r["arm"]), []).append((r.get("falls", ""), int(r["evaluations"])))
    md += [markdown.table(("setting", "arm", "n", "median", "mean", "min", "max", "fallen evaluations"),
                  [(k[0] or "-", f"`{k[1]}`", len(v), _num(np.median(v)), _num(np.mean(v)),
                    _num(min(v)), _num(max(v)), _falls(fallen[k])) for k, v in groups.items()]), "",
           "Fallen evaluations: those in which the robot's base turned upside down or its body lay on the "
           "ground for most of the evaluation (docs/method.md, section 5; log.csv's Fell column). With "
           "`settings.fall_scores_zero` true they score 0; otherwise their distances count as they are.", ""]
    far = data.far
    md += [f"Plausibility: {len(far)} of the {data.evaluations:,} evaluations of these trials went farther in 15 s "
           f"than the farthest of all the authors' {len(authors.read_summary(authors.SUMMARY)):,} Webots runs "
           f"({data.farthest:.2f} m, evolved gaits included)"
           + (": " + "; ".join(f"`{e['dir']}` evaluation {e['evaluation']}, {e['distance']:.1f} m"
                               + (" (its trial's final best)" if e["distance"] == e["final_best"] else "")
                               for e in far[:5])
              + ". Such a distance is the simulator's failure, not a gait (docs/method.md lists the"
                " integrator's known limits)"
              + "; the figures and replays below leave such trials out" if far else "") + ".", ""]
    if data.redone:
        redone = np.asarray(data.redone)
        md += [f"Frames the runaway guard redid at finer substeps (result.json's refined_frames): median "
               f"{np.median(redone):g} per trial, at most {redone.max()} (`{table[int(redone.argmax())]['dir']}`), "
               f"{redone.sum():,} in all the trials.", ""]
    return md


def _quality_diversity_section(data) -> list:
    """MAP-Elites' archives at their trials' end (steps.csv's last row): coverage, QD score."""
    if not data.steps:
        return []
    groups = {}
    for row in data.steps:
        groups.setdefault((row["setting"], row["arm"]), []).append(row)
    figures = [name for name in data.steps[0] if name not in ("setting", "arm", "dir", "Generation")]
    return ["## Quality diversity", "",
            "The archive of each trial whose optimizer keeps one (MAP-Elites), after its last step "
            "(each trial's steps.csv): median and range over the trials.", "",
            markdown.table(("setting", "arm", "n", "steps", *figures),
                   [(k[0] or "-", f"`{k[1]}`", len(rows), _num(np.median([r["Generation"] for r in rows])),
                     *(f"{_num(np.median(v))} [{_num(min(v))}, {_num(max(v))}]"
                       for v in ([r[name] for r in rows] for name in figures)))
                    for k, rows in groups.items()]), ""]


def _falls(trials: list) -> str:
    """'F of N' fallen evaluations over a group's trials; trials that did not record falls
    (written before trials logged them) are named as unknown, never counted as 0."""
    known = [(int(f), n) for f, n in trials if f not in ("", None)]
    text = f"{sum(f for f, _ in known):,} of {sum(n for _, n in known):,}" if known else "unknown"
    unknown = len(trials) - len(known)
    return text + (f" ({unknown} trial(s) unknown)" if known and unknown else "")


def _measured(row) -> str:
    """A stats row's setting, and the damage measure it compares where it is not the final best."""
    return (row["setting"] or "-") + (f" ({row['measure']})" if row.get("measure") else "")


def _statistics_section(comparisons: list) -> list:
    md = ["## Statistics", ""]
    if not comparisons:
        return md + ["No comparison: the study needs at least one scope arm and one baseline "
                     "(`first54`, `sum` or `current`). [stats.csv](stats.csv) holds the header only.", ""]
    return md + ["Every arm against every baseline ([stats.csv](stats.csv)): one-sided Mann-Whitney U "
                 "(arm greater; scipy), Cliff's delta, a bootstrap 95 % interval of the median "
                 "difference, and Holm-corrected p-values across the whole grid. Rows whose alternative "
                 "is two-sided compare SCOPE arms with the first (keep and sparsity) or, in the setting "
                 f"`{findings.ACROSS}`, a SCOPE arm under one optimizer with itself under another. A measure "
                 "in brackets is one of the damage's (section Damage), not the final best distance.", "",
                 markdown.table(("setting", "arm", "baseline", "U", "p", "p (Holm)", "Cliff's delta",
                         "median diff (m)", "95 % CI"),
                        [(_measured(r), f"`{r['arm']}`", f"`{r['baseline']}`", _num(r["U"], 6),
                          _num(r["p"]), _num(r["p_holm"]), _num(r["cliffs_delta"]),
                          _num(r["median_diff"]), f"[{_num(r['ci_low'])}, {_num(r['ci_high'])}]")
                         if not r.get("note") else  # n < 2: no test, no interval
                         (_measured(r), f"`{r['arm']}`", f"`{r['baseline']}`", r["note"],
                          "-", "-", "-", _num(r["median_diff"]), "-")
                         for r in comparisons]), ""]


def farthest_replay(data) -> dict:
    """The arm replay (figure_data's replay-ARM) that walks farthest from its standing start:
    what walk.gif shows, so that the picture and the replay table agree."""
    return max(data.replays, key=lambda r: r["meta"]["distance"])


def _where_it_stood(righted: bool) -> str:
    """Where a trial's best evaluation started: wherever its robot stood then, never reset (the
    authors' protocol) or righted in place after each fall (on_fall = right)."""
    return "the robot (righted in place after each fall) stood" if righted else "the never-reset robot stood"


def _figures_section(data, fell: bool = False, righted: bool = False) -> list:
    meta = farthest_replay(data)["meta"]
    notes = {"curves.png": f" Authors' curves: `benchmarks/data/webots/{authors.MEAN_CURVES.name}`.",
             "walk.gif": f" {meta['arm']} trial {meta['trial']}, {meta['evaluation_seconds']:.2f} s from a "
                         f"standing start, in which it {'moves' if fell else 'walks'} {meta['distance']:.2f} m; "
                         f"its trial's best evaluation, {meta['final_best']:.2f} m, was "
                         f"{'covered' if fell else 'walked'} from wherever {_where_it_stood(righted)} at the time."}
    if data.dct is not None:
        d, seconds = data.dct["meta"], float(np.asarray(data.dct["times"])[-1])
        notes["dct.png"] = (f" History of {d['arm']} trial {d['trial']}, replayed for {seconds:.1f} s; "
                            f"kept block {d['keep'][0]} x {d['keep'][1]}.")
    figures = {name: caption for name, caption in FIGURES.items() if name != "dct.png" or data.dct is not None}
    if fell:   # a fallen robot's motion is not a walk
        figures["walk.gif"] = bodies.FELL_WALK
    md = ["## Figures", ""]
    for k, (name, caption) in enumerate(figures.items(), 1):
        md += [f"### Figure {k}: {name}", "", f"![{name}]({name})", "",
               f"*{name}*: {caption}{notes.get(name, '')}", ""]
    return md


def _replays_section(data, fell: bool = False, righted: bool = False) -> list:
    evaluation = data.best["meta"]["evaluation_seconds"]
    rows = []
    for replay in data.replays:
        m = replay["meta"]
        name = f"replay-{m['arm']}.html"
        rows.append((f"`{m['arm']}`", f"{m['trial']}" + (f" ({m['setting']})" if m["setting"] else ""),
                     f"[{name}]({name})", _num(m["distance"]), _num(m["final_best"])))
    return ["### Replays in 3-D", "",
            f"{REPLAYS_INTRO} (opens offline in a browser: drag to turn the camera, "
            "play, pause and scrub time): the best trial of the arm, its best genome replayed from a "
            f"standing start (the robot at rest in its home stance) for one evaluation ({evaluation:.2f} s), "
            "with the feet's ground forces as arrows and the body's path on the ground. The trial's best "
            f"evaluation was {'covered' if fell else 'walked'} from wherever {_where_it_stood(righted)} when "
            "it ran, mid-stride, so the two distances differ: a gait can walk farther or less far from rest.", "",
            markdown.table(("arm", "trial", "replay", f"{'moved' if fell else 'walked'} in the replay (m)",
                    "trial's best evaluation (m)"), rows), ""]


def _timing_section(table: list, tasks: list, s: dict, info: dict) -> list:
    walls = np.array([float(r["seconds_per_evaluation"]) for r in table])
    cpus = np.array([float(r["cpu_seconds_per_evaluation"]) for r in table if r["cpu_seconds_per_evaluation"]])
    # CPU time is what a dedicated core would take; wall time also counts others' load.
    costs, basis = (cpus, "CPU") if cpus.size else (walls, "wall")
    batch = int(info.get("batch") or 1)
    est, rows = cost_rows(float(np.median(costs)), basis, batch)
    elapsed = time.time() - info["started"]
    load = ", ".join(f"{x:.1f}" for x in info["load_average"])
    runs = [r for r in info.get("invocations", []) if r["ran"]]
    md = ["## Timing", ""]
    if info.get("parts"):   # trials restored from published records (benchmarks.harness.records)
        md += ["- The study ran in parts; the trials restored from published records ran in: "
               + "; ".join(f"part {k + 1}, {len(p['trials'])} trial(s), commit {(p.get('commit') or 'unknown')[:7]} "
                           f"on {p['machine']['cpu']} ({', '.join(p['machine']['kernel_features']) or 'no FMA/AVX2'}), "
                           f"published {p['published']}" for k, p in enumerate(info["parts"])) + "."]
    if runs:
        ran = sum(r["ran"] for r in runs)
        here = len(tasks) - sum(len(p["trials"]) for p in info.get("parts") or [])   # not restored from records
        which = (f"The study's {len(tasks)} trials ({sum(t.evaluations for t in tasks):,} evaluations)"
                 if ran >= len(tasks) else
                 f"The {ran} of the study's {len(tasks)} trials that ran in this output directory (the others "
                 "came from the records above)" if ran >= here else
                 f"{ran} of the {here} trials that ran in this output directory (the others ran in invocations "
                 "stopped before their end, which record no time)")
        md += [f"- {which} took "
               f"{sum(r['execution_seconds'] for r in runs):.0f} s wall ({duration(sum(r['execution_seconds'] for r in runs))}) "
               f"over {len(runs)} invocation(s) that ran trials, from manifest.json's invocations: "
               + "; ".join(f"{r['ran']} trial(s) in {r['execution_seconds']:.0f} s on {r['where']}"
                           + (f" ({r['note']})" if r.get("note") else "") for r in runs) + "."]
    return md + [
        f"- This invocation ran {info['ran']} trial(s) in {info['execution_seconds']:.1f} s "
        f"wall on {info['where']}, {elapsed:.1f} s up to this report (figures included); "
        f"{info['skipped']} trial(s) were found finished in the output directory and read, not rerun. "
        f"Load average afterwards (1, 5, 15 min): {load} on {os.cpu_count()} cores.",
        f"- Measured cost of one evaluation ({s['backend']} backend, lockstep batches of up to {batch} "
        "trials per core): "
        f"CPU time median {np.median(cpus) if cpus.size else float('nan'):.3f} s over {cpus.size} "
        f"trials{' (each as its own run timed it, on the machine of its part)' if info.get('parts') else ' run here'}; wall time (as each trial timed itself, others' load included) median "
        f"{np.median(walls):.3f} s, range {walls.min():.3f} to {walls.max():.3f} s over {walls.size} trials.",
        "", f"Estimated wall time of the `reference` preset ({est['trials']:,} trials of "
        f"{est['evaluations_per_trial']:,} evaluations, {est['evaluations']:,} evaluations in all) on "
        "dedicated cores; each row says where its cost per evaluation was measured:", "",
        markdown.table(("where", "wall time", "cost per evaluation per core", "how"), rows), "",
        "A trial is one robot that is never reset, so its evaluations run one after another; only "
        "trials run side by side, B per worker in lockstep. The Ray row assumes the measured "
        "per-core cost holds on every node (not measured on a cluster).", ""]


def write_report(out: Path, study, tasks: list, table: list, comparisons: list, info: dict) -> None:
    """Draw the figures into `out` and write out/report.md, from the files alone: the results
    rows (`table`, finished trials), the rows of stats.csv (`comparisons`) and OUT/data/
    (benchmarks.analysis.figure_data). info: command, started (time.time()), execution_seconds, skipped
    (trials found finished), where (workers or Ray), load_average, batch, invocations, cpu
    (benchmarks.harness.machine.describe()).
    """
    data = figure_data.read(out)
    webots = authors.mean_curves(authors.MEAN_CURVES)
    s = study.to_dict()["settings"]
    generations = int(min(s["generations"]) if isinstance(s["generations"], list) else s["generations"])
    config_of = {t.out: t.config for t in tasks}
    first_of_each = {}   # robot as read -> its first trial's configuration, in the grid's order
    for t in tasks:
        first_of_each.setdefault(t.config.physics.robot_reading, t.config)
    robots = [config.load_robot() for config in first_of_each.values()]
    first_setting, ours, theirs = _draw(out, data, webots, table, generations, lambda d: config_of[out / d],
                                         len(robots) == 1)
    scope_arms = [a for a in study.arms if a not in study.baselines]
    protocol_baseline = get_protocol(s["protocol"]).baseline if isinstance(s["protocol"], str) else None
    fell, righted = bodies.mostly_fell(table), bool(bodies.reset_columns(study))
    md = [*_header(study, s), *_findings_section(study, comparisons, generations, table),
          *_configuration_section(study, s, tasks, robots, info["command"]), *_reproduction_section(info.get("cpu")),
          *_results_section(table, tasks, data), *bodies.distances_section(table, lambda d: config_of[out / d]),
          *damage_section(table, out), *_statistics_section(comparisons),
          *rliable_stats.write(out, table, study.seed), *_quality_diversity_section(data),
          *curves.shape_section(first_setting, ours, theirs, generations,
                          (scope_arms[0] if scope_arms else None, protocol_baseline)),
          *curves.advantage_section(data.curves, webots, generations, scope_arms[0] if scope_arms else None,
                              list(study.baselines)),
          *_figures_section(data, fell, righted), *_replays_section(data, fell, righted), *_timing_section(table, tasks, s, info)]
    write_text(out / "report.md", "\n".join(md))
