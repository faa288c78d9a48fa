"""What `python -m benchmarks.ablate ... --check` says before anything runs: which published study
the run is checked against and how (a subset of its arms, trials and grid values is a partial
rerun, which is fine), which trials the records restore, and how long the rest should take.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from benchmarks.harness.cost import duration
from benchmarks.harness.execute import batch_cost, batches, modelled_seconds, study_batch
from benchmarks.harness.study import StudyError, read_toml
from benchmarks.harness.study_keys import SETTING_DEFAULTS

__all__ = ["check_device", "check_published", "check_trials", "published_part", "records_to_restore", "estimate_line"]



def check_published(study, folder: Path, subset: bool = False) -> None:
    """StudyError unless folder/study.toml is the study as resolved now (subset: the same but
    for its arms and trial count and, of a grid axis, some of its values, as a partial rerun is).
    The robot is compared by content (manifest.json's robot_sha256), not by where this checkout
    keeps it."""
    from evolution.trial.config import diff

    published, _ = read_toml(folder / "study.toml")
    now = study.to_dict()
    try:
        recorded = json.loads((folder / "manifest.json").read_text()).get("robot_sha256")
    except (OSError, ValueError, AttributeError) as e:
        raise StudyError(f"{folder / 'manifest.json'}: cannot read it ({e})") from None
    if recorded is None:
        raise StudyError(f"{folder / 'manifest.json'}: it records no robot_sha256 to compare the robot by")
    top = ("seed",) if subset else ("seed", "trials", "arms")
    try:
        differ = list(diff(published, {k: now[k] for k in top}, defaults={}))
        differ += [f"settings.{k}" + (" (its URDF's sha256 is not the one manifest.json records)" if k == "robot" else "")
                   for k in diff(published.get("settings", {}), now["settings"], SETTING_DEFAULTS,
                                 robot_sha256=recorded, partial=subset)]
    except ValueError as e:   # a stored setting under both its name and its former one
        raise StudyError(f"{folder / 'study.toml'}: {e}") from None
    if differ:
        what = "a part of the" if subset else "the"
        raise StudyError(f"{folder / 'study.toml'}: this run is not {what} published study, which differs "
                         f"from preset {study.name!r} as asked in {', '.join(differ)}")


def published_part(study, folder: Path) -> str:
    """What --check says of a run against the published study in `folder` (check_published with
    subset=True has passed): the whole study, or which part of it."""
    published, _ = read_toml(folder / "study.toml")
    now = study.to_dict()
    head = (f"# checked against the published study {folder / 'study.toml'}: the seed and every setting must be "
            "its own; arms, trials and grid values may be a subset of its (a partial rerun)")
    fewer = []
    if now["arms"] != published["arms"]:
        fewer.append(f"arms {', '.join(now['arms'])} of {len(published['arms'])}")
    if now["trials"] != published["trials"]:
        fewer.append(f"{now['trials']} of {published['trials']} trials per arm")
    for key, value in published.get("settings", {}).items():
        if isinstance(value, list) and now["settings"].get(key) != value:
            fewer.append(f"settings.{key} {now['settings'].get(key)!r} of {value!r}")
    return head + "\n# " + (f"this run is a part of it: {'; '.join(fewer)}" if fewer else "this run is the whole study")


def records_to_restore(tasks: list, out: Path, records: Path | None) -> int:
    """How many of the tasks a run would restore from the records in `records` (None: none)."""
    from benchmarks.harness.records import recorded

    if records is None:
        return 0
    return sum(recorded(Path(records) / t.out.relative_to(out)) and not (t.out / "result.json").exists()
               for t in tasks)


def estimate_line(tasks: list, out: Path, records: Path | None, workers: int | None, batch: int | None) -> str:
    """'# to run: N trials, E evaluations: about T on W workers (...)' for the trials neither
    finished in `out` nor restored from records, from execute's cost model."""
    from benchmarks.harness.records import recorded

    todo = [i for i, t in enumerate(tasks) if not (t.out / "result.json").exists()
            and not (records is not None and recorded(Path(records) / t.out.relative_to(out)))]
    workers = workers or os.cpu_count() or 1
    if not todo:
        return "# to run: nothing (every trial is finished or restored from records)"
    size = batch or study_batch(tasks, workers)
    jobs = [(len(b), tasks[b[0]].evaluations) for b in batches(tasks, todo, size)]
    seconds = modelled_seconds(jobs, workers)
    evaluations = sum(tasks[i].evaluations for i in todo)
    backend = tasks[todo[0]].config.physics.backend
    model = "" if backend == "native" else " (modelled for the native backend; the torch backend differs)"
    return (f"# to run: {len(todo)} trial(s), {evaluations:,} evaluations: about {duration(seconds)} on {workers} "
            f"worker(s){model}, at the cost model's {batch_cost(min(size, 32)):.3f} s per evaluation per core "
            "(benchmarks.harness.execute.BATCH_COST; a loaded or slower machine takes longer)")


def check_trials(tasks: list, ray: str | None) -> None:
    """Everything a run would refuse that needs no simulation: StudyError with the first problem."""
    from evolution.trial.directory import preflight_all

    problems = preflight_all([t.config for t in tasks], [t.out for t in tasks])
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise StudyError(f"{len(problems)} trial(s) cannot resume: {problems[0]}{more}")
    if ray:
        from benchmarks.harness.cluster import check_ray
        from benchmarks.harness.batch import ExecutionError

        try:
            check_ray(ray, [t.config for t in tasks])
        except ExecutionError as e:
            raise StudyError(str(e)) from None


def check_device(device: str | None, tasks: list) -> None:
    """--device: only for the torch backend, and a device torch can use (StudyError otherwise)."""
    if device is None:
        return
    if any(t.config.physics.backend != "torch" for t in tasks):
        raise StudyError(f"--device {device}: only the torch backend takes a device (add --backend torch)")
    import torch

    try:
        kind = torch.device(device).type
    except (RuntimeError, ValueError):
        raise StudyError(f"--device {device!r}: not a torch device (cpu, cuda, cuda:N)") from None
    if kind == "cuda" and not torch.cuda.is_available():
        raise StudyError(f"--device {device}: no CUDA device is available here")
    if kind not in ("cpu", "cuda"):
        raise StudyError(f"--device {device!r}: use cpu or cuda")
