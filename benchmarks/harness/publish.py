"""Publish a finished study's outputs with the project: report, tables, figures, study file.

    python -m benchmarks.harness.publish runs/ablate-medium              # into docs/results/medium
    python -m benchmarks.harness.publish runs/ablate-long --records      # its finished trials too

Copies what a reader needs (report.md, its still figures, results.csv, stats.csv, study.toml,
manifest.json), never the per-trial directories, checkpoints, the replay pages or the walk
animation (2 MB each: the report's links to them become their names), and refuses to publish
more than LIMIT_BYTES. The published study.toml names the robot relative to itself, so
`--config docs/results/NAME/study.toml` works in any checkout; the published manifest.json
names it relative to the repository, and its command the `python` it ran, not where one
machine keeps them.

--records also publishes each finished trial as a compact record under trials/
(benchmarks.harness.records), for a study that runs in parts: it needs no report, adds only the
trials not yet published, and notes the part (commit, CPU, trials) in parts.json. Of a study
stopped before its end it publishes the records, study.toml and manifest.json, not the tables
of some of its trials. A later
`python -m benchmarks.ablate` of the same study, on any machine, restores those trials and runs
the rest.
"""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

from benchmarks.harness import records
from benchmarks.harness.paths import PUBLISHED, in_repository, portable_path
from dynamics.urdf import PACKAGE
from benchmarks.analysis import rliable_stats
from benchmarks.analysis.report import FIGURES, for_publication
from benchmarks.harness.study import NAME, NAME_RULE, StudyError, read_toml, written_name
from evolution.io.cli import Parser, nonempty_path, run_main, summary
from evolution.io.files import check_no_links, check_output_dir, write_bytes, write_text

__all__ = ["LIMIT_BYTES", "RECORDS_LIMIT_BYTES", "publish", "main"]

LIMIT_BYTES = 5_000_000
RECORDS_LIMIT_BYTES = 25_000_000   # a published folder with its trials' records
TABLES = ("report.md", "results.csv", "stats.csv", "manifest.json", *rliable_stats.FILES)
LEFT_OUT = ("walk.gif",)   # 2 MB of animation: it stays in the study's output directory
IMAGE_LINK = re.compile(r"!\[([\w.+-]+\.png)\]\(\1\)")   # a still figure beside the report


def _files(run: Path, partial: bool = False) -> list:
    """The tables, and the figures the report shows (dct.png only where the study has a SCOPE arm;
    any other image it links, such as a damaged study's damage.png); partial: those of them that
    exist (a study still running in parts has no report yet)."""
    report = (run / "report.md").read_text() if (run / "report.md").is_file() else ""
    shown = [f for f in FIGURES if f not in LEFT_OUT and (f"![{f}]({f})" in report or f != "dct.png")]
    shown += [f for f in dict.fromkeys(IMAGE_LINK.findall(report)) if f not in shown and f not in LEFT_OUT]
    names = [*TABLES, *shown]
    missing = [n for n in names if not (run / n).is_file()]
    if partial:
        return [n for n in names if n not in missing]
    if missing:
        raise StudyError(f"{run}: not a finished study with a report (missing {', '.join(missing)}); "
                         "--records publishes the finished trials of one that is not")
    return names


def _publish_records(run: Path, target: Path, already: int, tasks: list) -> bool:
    """Record each finished trial of the study in run (its `tasks`) that target has not, once
    every one of them is checked (StudyError, nothing recorded, where one fails or the published
    folder would pass RECORDS_LIMIT_BYTES); returns whether every trial of the study has finished."""
    from evolution.trial.run import TrialError, check_finished

    new = []
    for task in tasks:
        folder = target / task.out.relative_to(run)
        if (task.out / "result.json").is_file() and not records.recorded(folder):
            try:
                check_finished(task.config, task.out)
            except TrialError as e:
                raise StudyError(f"not published: {e}") from None
            new.append(task)
    for task in new:
        already += records.record(task.out, target / task.out.relative_to(run))
        if already > RECORDS_LIMIT_BYTES:
            raise StudyError(f"{target}: over {RECORDS_LIMIT_BYTES / 1e6:.0f} MB with the records of {run}")
    ran = _manifest(run)   # the commit and machine that ran them, as the run's manifest says
    records.add_part(target, [t.out.relative_to(run).as_posix() for t in new], ran.get("git_commit"),
                     ran.get("cpu") if isinstance(ran.get("cpu"), dict) else None)
    return all((task.out / "result.json").is_file() for task in tasks)


def _study_tasks(run: Path) -> list:
    """The trials of the study in run, once its study.toml is a whole study (StudyError)."""
    from benchmarks.harness.study import load_study

    try:
        return load_study(config=run / "study.toml").tasks(run)
    except StudyError as e:
        raise StudyError(f"{run / 'study.toml'}: {e}") from None


def _manifest(run: Path) -> dict:
    """run/manifest.json, once it is the table a study writes ({} where there is none)."""
    if not (run / "manifest.json").exists():
        return {}
    try:
        manifest = json.loads((run / "manifest.json").read_text())
    except ValueError as e:
        raise StudyError(f"{run / 'manifest.json'}: not JSON ({e})") from None
    study = manifest.get("study", {}) if isinstance(manifest, dict) else None
    checks = ((isinstance(manifest, dict), "is not a table"),
              (isinstance(study, dict) and isinstance(study.get("settings", {}), dict), "its study is not a table of settings"),
              (isinstance(manifest, dict) and (manifest.get("command") is None or isinstance(manifest["command"], list)
                                               and all(isinstance(c, str) for c in manifest["command"])),
               "its command is not a list of words"))
    for ok, why in checks:
        if not ok:
            raise StudyError(f"{run / 'manifest.json'}: {why}, so not a study's manifest")
    return manifest


def _portable_study(run: Path, target: Path) -> str:
    """run/study.toml with the robot's path relative to the published folder."""
    text = (run / "study.toml").read_text()
    raw, _ = read_toml(run / "study.toml")
    settings = raw.get("settings")
    robots = settings.get("robot") if isinstance(settings, dict) else None
    if not (isinstance(robots, str) or isinstance(robots, list) and robots and all(isinstance(r, str) for r in robots)):
        raise StudyError(f"{run / 'study.toml'}: [settings] names no robot file, so it is not a study's every value")
    for robot in robots if isinstance(robots, list) else [robots]:
        if robot.startswith(PACKAGE):   # found in its package on any machine
            continue
        relative = Path(os.path.relpath(in_repository(robot), target.resolve())).as_posix()
        text = text.replace(f'"{robot}"', f'"{relative}"')
    return text


def _portable_manifest(run: Path) -> str:
    """run/manifest.json with the robot (and a joint-limits file) relative to the repository and
    the command's interpreter as `python`."""
    manifest = _manifest(run)
    settings = manifest.get("study", {}).get("settings", {})
    for key in ("robot", "joint_limits"):
        value = settings.get(key)
        values = value if isinstance(value, list) else [value]
        shown = [portable_path(v) if isinstance(v, str) and Path(v).is_absolute() else v for v in values]
        if value is not None:
            settings[key] = shown if isinstance(value, list) else shown[0]
    manifest.pop("host", None)   # a machine's name (manifests written before they left it out)
    if manifest.get("command"):
        manifest["command"][0] = "python"
    return json.dumps(manifest, indent=2) + "\n"


def publish(run: Path, target: Path | None = None, with_records: bool = False) -> Path:
    """Copy the study in `run` to `target` (default docs/results/NAME); returns target.
    with_records: its finished trials as records too (a study not yet finished included)."""
    run = Path(run)
    if not (run / "study.toml").is_file():
        raise StudyError(f"{run}: no study.toml, so not a study's output directory")
    name = written_name(run / "study.toml") or run.resolve().name
    if not target and not NAME.fullmatch(name):   # it names a folder: no '..', no '/'
        raise StudyError(f"{run / 'study.toml'}:1: the study's name {name!r} {NAME_RULE}")
    chosen, target = target, (Path(target) if target else PUBLISHED / name).resolve()
    if not chosen and PUBLISHED.resolve() not in target.parents:   # a symbolic link out of it
        raise StudyError(f"{PUBLISHED / name} resolves to {target}, outside {PUBLISHED}")
    if target == run.resolve() or run.resolve() in target.parents:
        raise StudyError(f"--to {target}: inside the study it publishes ({run}); choose a folder outside it")
    try:
        check_no_links(run)   # what it reads, as check_output_dir does for what it writes
        check_output_dir(target, published=True)
    except ValueError as e:
        raise StudyError(str(e)) from None
    names = _files(run, partial=with_records)
    size = sum((run / n).stat().st_size for n in names)
    if size > LIMIT_BYTES:
        raise StudyError(f"{run}: {size / 1e6:.1f} MB to publish, over the limit of {LIMIT_BYTES / 1e6:.0f} MB")
    # Everything is read and checked before anything is written: all or nothing.
    tasks = _study_tasks(run)
    texts = {n: (run / n).read_bytes() for n in names} | {"study.toml": _portable_study(run, target).encode()}
    if "manifest.json" in names:
        texts["manifest.json"] = _portable_manifest(run).encode()
    if "report.md" in names:
        texts["report.md"] = for_publication((run / "report.md").read_text(), LEFT_OUT).encode()
    target.mkdir(parents=True, exist_ok=True)
    if with_records:
        held = sum(f.stat().st_size for f in target.rglob("*") if f.is_file())
        if not _publish_records(run, target, held + size, tasks):
            # A study stopped part-way: its tables and report are of some trials only, written by
            # whichever version ran it. The records are what a later part continues from, and the
            # part that finishes the study publishes the tables of all of them.
            texts = {n: v for n, v in texts.items() if n in ("manifest.json", "study.toml")}
    for n, data in texts.items():
        write_bytes(target / n, data)
    return target


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.harness.publish", description=summary(__doc__))
    p.add_argument("run", type=nonempty_path, help="a finished study's output directory (python -m benchmarks.ablate --out)")
    p.add_argument("--to", type=nonempty_path, help="where to (default docs/results/NAME)")
    p.add_argument("--records", action="store_true",
                   help="also publish each finished trial as a record under trials/ (a study run in parts)")
    args = p.parse_args(argv)
    try:
        target = publish(args.run, args.to, args.records)
    except (ValueError, OSError) as e:   # StudyError, a record's TrialError, an undecodable file
        print(f"python -m benchmarks.harness.publish: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    print(f"published {args.run} -> {target}")
    return 0


if __name__ == "__main__":
    run_main(main)
