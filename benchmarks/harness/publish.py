"""Publish a finished study's outputs with the project: report, tables, figures, study file.

    python -m benchmarks.harness.publish runs/ablate-medium              # into docs/results/medium

Copies what a reader needs (report.md, its still figures, results.csv, stats.csv, study.toml,
manifest.json), never the per-trial directories, checkpoints, the replay pages or the walk
animation (2 MB each: the report's links to them become their names), and refuses to publish
more than LIMIT_BYTES. The published study.toml names the robot relative to itself, so
`--config docs/results/NAME/study.toml` works in any checkout; the published manifest.json
names it relative to the repository, and its command the `python` it ran, not where one
machine keeps them.
"""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

from benchmarks.ablate import PUBLISHED
from benchmarks.harness.paths import portable_path
from benchmarks.analysis.report import FIGURES, for_publication
from benchmarks.harness.study import NAME, NAME_RULE, StudyError, read_toml
from evolution.cli import Parser, nonempty_path, summary
from evolution.files import check_output_dir, write_bytes, write_text

__all__ = ["LIMIT_BYTES", "publish", "main"]

LIMIT_BYTES = 5_000_000
TABLES = ("report.md", "results.csv", "stats.csv", "manifest.json")
LEFT_OUT = ("walk.gif",)   # 2 MB of animation: it stays in the study's output directory


def _files(run: Path) -> list:
    """The tables, and the figures the report shows (dct.png only where the study has a SCOPE arm)."""
    report = (run / "report.md").read_text() if (run / "report.md").is_file() else ""
    shown = [f for f in FIGURES if f not in LEFT_OUT and (f"![{f}]({f})" in report or f != "dct.png")]
    names = [*TABLES, *shown]
    missing = [n for n in names if not (run / n).is_file()]
    if missing:
        raise StudyError(f"{run}: not a finished study with a report (missing {', '.join(missing)})")
    return names


def _portable_study(run: Path, target: Path) -> str:
    """run/study.toml with the robot's path relative to the published folder."""
    text = (run / "study.toml").read_text()
    raw, _ = read_toml(run / "study.toml")
    robots = raw["settings"]["robot"]
    for robot in robots if isinstance(robots, list) else [robots]:
        relative = Path(os.path.relpath(robot, target.resolve())).as_posix()
        text = text.replace(f'"{robot}"', f'"{relative}"')
    return text


def _portable_manifest(run: Path) -> str:
    """run/manifest.json with the robot (and a joint-limits file) relative to the repository and
    the command's interpreter as `python`."""
    try:
        manifest = json.loads((run / "manifest.json").read_text())
    except ValueError as e:
        raise StudyError(f"{run / 'manifest.json'}: not JSON ({e})") from None
    settings = manifest.get("study", {}).get("settings", {})
    for key in ("robot", "joint_limits"):
        value = settings.get(key)
        values = value if isinstance(value, list) else [value]
        shown = [portable_path(v) if isinstance(v, str) and Path(v).is_absolute() else v for v in values]
        if value is not None:
            settings[key] = shown if isinstance(value, list) else shown[0]
    if manifest.get("command"):
        manifest["command"][0] = "python"
    return json.dumps(manifest, indent=2) + "\n"


def publish(run: Path, target: Path | None = None) -> Path:
    """Copy the study in `run` to `target` (default docs/results/NAME); returns target."""
    run = Path(run)
    if not (run / "study.toml").is_file():
        raise StudyError(f"{run}: no study.toml, so not a study's output directory")
    first = ((run / "study.toml").read_text().splitlines() or [""])[0]
    name = re.fullmatch(r"# study (\S+), every value explicit", first)
    name = name[1] if name else run.resolve().name
    if not target and not NAME.fullmatch(name):   # it names a folder: no '..', no '/'
        raise StudyError(f"{run / 'study.toml'}:1: the study's name {name!r} {NAME_RULE}")
    chosen, target = target, (Path(target) if target else PUBLISHED / name).resolve()
    if not chosen and PUBLISHED.resolve() not in target.parents:   # a symbolic link out of it
        raise StudyError(f"{PUBLISHED / name} resolves to {target}, outside {PUBLISHED}")
    if target == run.resolve() or run.resolve() in target.parents:
        raise StudyError(f"--to {target}: inside the study it publishes ({run}); choose a folder outside it")
    try:
        check_output_dir(target)
    except ValueError as e:
        raise StudyError(str(e)) from None
    names = _files(run)
    size = sum((run / n).stat().st_size for n in names)
    if size > LIMIT_BYTES:
        raise StudyError(f"{run}: {size / 1e6:.1f} MB to publish, over the limit of {LIMIT_BYTES / 1e6:.0f} MB")
    target.mkdir(parents=True, exist_ok=True)
    for n in names:
        write_bytes(target / n, (run / n).read_bytes())
    write_text(target / "study.toml", _portable_study(run, target))
    write_text(target / "manifest.json", _portable_manifest(run))
    write_text(target / "report.md", for_publication((run / "report.md").read_text(), LEFT_OUT))
    return target


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.harness.publish", description=summary(__doc__))
    p.add_argument("run", type=nonempty_path, help="a finished study's output directory (python -m benchmarks.ablate --out)")
    p.add_argument("--to", type=nonempty_path, help="where to (default docs/results/NAME)")
    args = p.parse_args(argv)
    try:
        target = publish(args.run, args.to)
    except (StudyError, OSError, UnicodeDecodeError) as e:
        print(f"python -m benchmarks.harness.publish: error: {e}", file=sys.stderr)
        return 2
    print(f"published {args.run} -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
