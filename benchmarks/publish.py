"""Publish a finished study's outputs with the project: report, tables, figures, study file.

    python -m benchmarks.publish runs/ablate-medium              # into docs/results/medium

Copies what a reader needs (report.md, its still figures, results.csv, stats.csv, study.toml,
manifest.json), never the per-trial directories, checkpoints, the replay pages or the walk
animation (2 MB each: the report's links to them become their names), and refuses to publish
more than LIMIT_BYTES. The published study.toml names the robot relative to itself, so
`--config docs/results/NAME/study.toml` works in any checkout.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

from benchmarks.ablate import PUBLISHED
from benchmarks.report import FIGURES, for_publication
from benchmarks.study import StudyError, read_toml
from evolution.files import write_bytes, write_text

__all__ = ["LIMIT_BYTES", "publish", "main"]

LIMIT_BYTES = 5_000_000
TABLES = ("report.md", "results.csv", "stats.csv", "manifest.json")
LEFT_OUT = ("walk.gif",)   # 2 MB of animation: it stays in the study's output directory


def _files(run: Path) -> list:
    names = [*TABLES, *(f for f in FIGURES if f not in LEFT_OUT)]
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


def publish(run: Path, target: Path | None = None) -> Path:
    """Copy the study in `run` to `target` (default docs/results/NAME); returns target."""
    run = Path(run)
    if not (run / "study.toml").is_file():
        raise StudyError(f"{run}: no study.toml, so not a study's output directory")
    first = (run / "study.toml").read_text().splitlines()[0]
    name = re.fullmatch(r"# study (\S+), every value explicit", first)
    target = Path(target) if target else PUBLISHED / (name[1] if name else run.name)
    names = _files(run)
    size = sum((run / n).stat().st_size for n in names)
    if size > LIMIT_BYTES:
        raise StudyError(f"{run}: {size / 1e6:.1f} MB to publish, over the limit of {LIMIT_BYTES / 1e6:.0f} MB")
    target.mkdir(parents=True, exist_ok=True)
    for n in names:
        write_bytes(target / n, (run / n).read_bytes())
    write_text(target / "study.toml", _portable_study(run, target))
    write_text(target / "report.md", for_publication((run / "report.md").read_text(), LEFT_OUT))
    return target


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.publish", description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a finished study's output directory (python -m benchmarks.ablate --out)")
    p.add_argument("--to", type=Path, help="where to (default docs/results/NAME)")
    args = p.parse_args(argv)
    try:
        target = publish(args.run, args.to)
    except (StudyError, OSError, UnicodeDecodeError) as e:
        print(f"python -m benchmarks.publish: error: {e}", file=sys.stderr)
        return 2
    print(f"published {args.run} -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
