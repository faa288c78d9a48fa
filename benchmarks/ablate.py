"""The ablation study: run every arm x setting x trial, then tables, statistics, figures, report.

    python -m benchmarks.ablate                          # the quick preset, into runs/ablate-quick
    python -m benchmarks.ablate --preset reference --ray HEAD_IP:6379 --out results/ref   # README: On a Ray cluster
    python -m benchmarks.ablate --config study.toml --trials 8 --workers 2
    python -m benchmarks.ablate --config study.toml --check    # validate only

Rerunning into the same --out skips finished trials and resumes the others from their
checkpoints. One run at a time writes an --out (an OS lock; a second gets the first's PID).
results.csv is rebuilt from every intact finished trial. Output: trials/ (per-trial logs), results.csv (one row per trial), stats.csv
(every SCOPE arm against every baseline and against the first SCOPE arm), data/ (what the figures show:
benchmarks.analysis.figure_data), the figures, report.md, study.toml
and manifest.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from benchmarks.analysis.tables import result_columns, results_row, stats_columns, stats_rows, write_csv
from benchmarks.harness.checking import check_device, check_published, check_trials
from benchmarks.harness.manifest import invocations, study_manifest
from benchmarks.harness.machine import describe as describe_machine
from benchmarks.harness.paths import PUBLISHED
from benchmarks.harness.presets import PRESETS
from benchmarks.harness.study import StudyError, load_study, read_toml
from benchmarks.harness.study_keys import SETTING_DEFAULTS
from dynamics.simulator import BACKENDS
from evolution.io.bounds import BOUNDS
from evolution.io.cli import Parser, RawHelpFormatter, nonempty_path, robot_name, run_main
from evolution.io.files import DirectoryBusy, DirectoryLock, check_output_dir, remove_temporaries, write_text

__all__ = ["main"]


def _check_same_study(out: Path, study) -> None:
    """A rerun into the same --out must not reuse trials run under other settings."""
    previous = out / "study.toml"
    if not previous.exists():
        return
    from evolution.trial.config import diff

    old, _ = read_toml(previous)
    new = study.to_dict()
    differ = list(diff(old, {"seed": new["seed"]}, defaults={}))
    # The robot by content where the earlier run's manifest recorded it: a moved checkout or
    # another worktree still continues its --out. A setting added since has its default.
    try:
        sha = json.loads((out / "manifest.json").read_text()).get("robot_sha256")
    except (OSError, ValueError, AttributeError):
        sha = None
    differ += [f"settings.{k}" for k in diff(old.get("settings", {}), new["settings"], SETTING_DEFAULTS,
                                             robot_sha256=sha)]
    if differ:
        raise StudyError(f"{previous}: {out} holds a study with other {', '.join(differ)}; "
                         "use another --out (arms and trials may change between reruns, settings not)")


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="python -m benchmarks.ablate", description=__doc__.splitlines()[0],
               formatter_class=RawHelpFormatter, epilog="\n".join(__doc__.splitlines()[1:]))
    p.add_argument("--preset", choices=list(PRESETS), help="study preset (default: the file's extends, else quick)")
    p.add_argument("--config", type=nonempty_path, help="study file (TOML); its keys: docs/study.md")
    p.add_argument("--out", type=nonempty_path, help="output directory (default runs/ablate-NAME)")
    p.add_argument("--trials", type=int, help="trials per arm and setting (default: the preset's; quick: "
                   f"{PRESETS['quick']['trials']})")
    p.add_argument("--arms", help="comma-separated arms, e.g. scope-6x9,scope-6x9-p50,first54 (default: the "
                   f"preset's; quick: {','.join(PRESETS['quick']['arms'])})")
    p.add_argument("--generations", type=int, help="generations per trial (default: the preset's; quick: "
                   f"{PRESETS['quick']['settings']['generations']})")
    p.add_argument("--population", type=int, help="the GA's population (default: the preset's; quick: "
                   f"{PRESETS['quick']['settings']['population']})")
    p.add_argument("--seed", type=int, help=f"study seed (default: the preset's; quick: {PRESETS['quick']['seed']})")
    p.add_argument("--sensor-noise", help="std (rad) of noise on joint readings; a comma list is a grid axis "
                   f"(default: the preset's; quick: {SETTING_DEFAULTS['sensor_noise']})")
    p.add_argument("--optimizer", help="the optimizer: ssga, cmaes or map-elites (evolution.optimizers); a comma "
                   "list is a grid axis")
    p.add_argument("--protocol", "--trial-preset", dest="protocol", choices=("reference", "paper"),
                   help="the trials' protocol of method section 8 (--trial-preset: its former name)")
    p.add_argument("--backend", choices=BACKENDS, help="physics backend (default native)")
    p.add_argument("--device", help="the torch backend's device: cpu or cuda (default cpu)")
    p.add_argument("--batch", type=int, help="trials per lockstep batch in each worker (default: the "
                   "least modelled wall time, benchmarks.harness.execute.default_batch)")
    p.add_argument("--robot", type=robot_name, help="URDF of a legged robot, or package://NAME/PATH (the preset's "
                   "arms adapt to its legs)")
    p.add_argument("--feet", help="comma-separated foot links of --robot, when they cannot be told apart")
    p.add_argument("--joint-limits", help="limits for joints that have none: R (every one gets [-R, R] rad) or a TOML file")
    p.add_argument("--effort", help="efforts for leg joints that have none: N (every one gets N, in N m or N) "
                   "or a TOML file (default = N, [joints] name = N)")
    p.add_argument("--contact", help="contact parameters: webots or project (the base set), or NAME=VALUE,... "
                   "changes of the robot's default set (dynamics.parameters; default: webots on the Mantis, "
                   "project on any other robot)")
    p.add_argument("--servo", help="servo parameters, likewise")
    p.add_argument("--fall-scores-zero", action="store_true", default=None,
                   help="evaluations in which the robot fell score 0 (docs/method.md, section 5; "
                        "settings.fall_scores_zero in a study file)")
    p.add_argument("--damage", help="what breaks and when, e.g. lost:LM@gen=1000 (dynamics.damage); a comma list "
                   "is a grid axis, none in it an undamaged setting")
    p.add_argument("--gait-space", choices=("auto", "raw", "stance"), help="how the policy's outputs become "
                   "joint targets (dynamics.gait_space; default auto: raw on the Mantis, stance elsewhere)")
    p.add_argument("--cpg-frequency", type=float, help="the pattern generator's frequency in Hz (default 0: "
                   "the gait space's own)")
    p.add_argument("--on-fall", choices=("stay", "right"), help="stay: a fallen robot is never reset (the "
                   "default, the authors' protocol); right: it is righted in place in its stance after the evaluation")
    p.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    p.add_argument("--ray", metavar="ADDRESS", help="run on a Ray cluster: its address, or auto; this "
                   "machine keeps --out, every node needs its installation (README: On a Ray cluster)")
    p.add_argument("--records", type=nonempty_path, metavar="FOLDER",
                   help="a published folder whose trials/ holds finished trials of this study as records "
                        "(python -m benchmarks.harness.publish --records): they are restored, checked as a "
                        "resume checks a trial, and not run again; none: restore nothing, run every trial "
                        "(a real rerun of a published study) (default: docs/results/NAME when the "
                        "preset's published study has records and is this study, whole or in part)")
    p.add_argument("--log", help="experiment trackers, comma-separated: tensorboard, mlflow (every trial's "
                   "figures per generation, the study's tables, figures and report; docs/tracking.md; "
                   "log in a study file)")
    p.add_argument("--tracking-uri", help="MLflow's tracking URI (default: the file store ./mlruns)")
    p.add_argument("--check", action="store_true", help="validate the study, print it, say what it is checked "
                   "against, what would be restored and how long the rest should take; run nothing (after a "
                   "rerun into --out: compare it with the published tables)")
    p.add_argument("--no-report", action="store_true", help="trials, results.csv and stats.csv only")
    p.add_argument("--report-only", action="store_true", help="redraw the tables, figures and report of the "
                   "finished study in --out from its files (its study.toml unless --config or --preset "
                   "says otherwise); runs no trial")
    return p


def _limits(text: str) -> str:
    """--joint-limits, --effort: a number stays one; a TOML file's path is made absolute."""
    try:
        float(text)
        return text
    except ValueError:
        return str(Path(text).resolve())


def _overrides(args, parser) -> dict:
    o = {}
    for key in ("trials", "seed"):
        if getattr(args, key) is not None:
            o[key] = (getattr(args, key), f"--{key}")
    if args.arms is not None:
        o["arms"] = ([a.strip() for a in args.arms.split(",") if a.strip()], "--arms")
    for key, flag, value in (("generations", "--generations", args.generations),
                             ("population", "--population", args.population),
                             ("protocol", "--protocol", args.protocol),
                             ("backend", "--backend", args.backend),
                             ("robot", "--robot", args.robot),
                             ("feet", "--feet", args.feet),
                             ("joint_limits", "--joint-limits", args.joint_limits and _limits(args.joint_limits)),
                             ("effort", "--effort", args.effort and _limits(args.effort)),
                             ("contact", "--contact", args.contact), ("servo", "--servo", args.servo),
                             ("fall_scores_zero", "--fall-scores-zero", args.fall_scores_zero),
                             ("gait_space", "--gait-space", args.gait_space),
                             ("cpg_frequency", "--cpg-frequency", args.cpg_frequency),
                             ("on_fall", "--on-fall", args.on_fall)):
        if value is not None:
            o[f"settings.{key}"] = (value, flag)
    if args.sensor_noise is not None:
        try:
            noise = [float(v) for v in args.sensor_noise.split(",")]
        except ValueError:
            parser.error(f"--sensor-noise: expected numbers separated by commas, got {args.sensor_noise!r}")
        o["settings.sensor_noise"] = (noise if len(noise) > 1 else noise[0], "--sensor-noise")
    if args.damage is not None:
        damages = ["" if v.strip() == "none" else v.strip() for v in args.damage.split(",")]
        o["settings.damage"] = (damages if len(damages) > 1 else damages[0], "--damage")
    if args.optimizer is not None:
        names = [v.strip() for v in args.optimizer.split(",")]
        o["settings.optimizer"] = (names if len(names) > 1 else names[0], "--optimizer")
    if args.log is not None:
        o["log"] = ([v.strip() for v in args.log.split(",") if v.strip()], "--log")
    if args.tracking_uri is not None:
        o["tracking_uri"] = (args.tracking_uri, "--tracking-uri")
    return o


def _destination(study):
    """Where the study logs (evolution.trial.tracking.Destination), its trackers' libraries checked."""
    from evolution.trial.tracking import Destination, TrackingError, check_trackers

    try:
        return Destination(check_trackers(study.log), study.tracking_uri, experiment=study.name)
    except TrackingError as e:
        raise StudyError(str(e)) from None


def _warn_robots(tasks: list) -> None:
    """Each robot's notes (what of its file is left out) and questioned values once, before
    anything runs; load_study has loaded every robot, so none fails here."""
    from dynamics.robot import warn

    read_as = lambda physics: (physics.robot, physics.feet, physics.joint_limits, physics.effort)   # what load_robot reads
    for config in {read_as(t.config.physics): t.config for t in tasks}.values():
        warn(config.load_robot())


def _records_folder(study, args) -> Path | None:
    """The folder of published records this run continues from: --records (StudyError unless
    it holds records of this study), else the preset's published folder where it has records
    and is this study (a partial rerun's arms and trials included), else None."""
    from benchmarks.harness.records import TRIALS, parts

    if args.records is not None and str(args.records) == "none":
        return None
    if args.records is not None:
        folder = Path(args.records)
        if not (folder / TRIALS).is_dir() or not (folder / "study.toml").is_file():
            raise StudyError(f"--records {folder}: no published records there (no {TRIALS}/ and study.toml)")
        check_published(study, folder, subset=True)
        try:
            parts(folder)   # read again when the run notes them in its manifest
        except ValueError as e:
            raise StudyError(f"--records: {e}") from None
        return folder
    folder = PUBLISHED / study.name
    if args.preset and not args.config and (folder / TRIALS).is_dir():
        try:
            check_published(study, folder, subset=True)
        except StudyError:
            return None
        return folder
    return None


def _fail(error) -> int:
    """A study that cannot run: one line on stderr, exit status 2."""
    print(f"python -m benchmarks.ablate: error: {' '.join(str(error).split())}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    args = parser.parse_args(argv)
    for key in ("workers", "batch"):
        value = getattr(args, key)
        if value is not None and not 1 <= value <= BOUNDS[key]:
            parser.error(f"--{key} must be in [1, {BOUNDS[key]:,}], got {value}")
    started = time.time()
    if args.report_only and not (args.out and (args.out / "study.toml").is_file()):
        return _fail(f"--report-only: --out {args.out} is not a study's output directory (it has no study.toml)")
    if args.report_only and not (args.config or args.preset):
        args.config = args.out / "study.toml"
    try:
        study = load_study(args.preset, args.config, _overrides(args, parser))
        out = (args.out or Path("runs") / f"ablate-{study.name}").resolve()
        try:
            check_output_dir(out)
        except ValueError as e:
            raise StudyError(f"--out: {e}") from None
        _check_same_study(out, study)
        tasks = study.tasks(out)
        check_device(args.device, tasks)
        args.records = None if args.report_only else _records_folder(study, args)
        args.destination = _destination(study)
        unfinished = [t for t in tasks if not (t.out / "result.json").is_file()]
        if args.report_only and unfinished:
            raise StudyError(f"--report-only: {len(unfinished)} of the {len(tasks)} trials in {out} are unfinished "
                             f"(first {unfinished[0].out.relative_to(out)}); run the study to finish them")
        if args.check:
            check_trials(tasks, args.ray)
    except StudyError as e:
        return _fail(e)
    _warn_robots(tasks)
    print(f"study {study.name}: {len(study.arms)} arm(s) x {len(study.grid())} setting(s) x {study.trials} "
          f"trial(s) = {len(tasks)} trials, {sum(t.evaluations for t in tasks)} evaluations -> {out}")
    if args.check:
        return _report_check(study, tasks, out, args)
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = DirectoryLock(out)
    except (OSError, DirectoryBusy) as e:
        return _fail(f"--out: {e}")
    with lock:
        try:
            with _tracker(out, study, args.destination) as tracker:
                return _run(study, tasks, out, args, argv, started, tracker)
        except StudyError as e:  # what changed in --out before the lock was taken
            return _fail(e)


def _tracker(out: Path, study, destination):
    """The study's experiment tracking (benchmarks.harness.tracking), or a stand-in that does nothing."""
    from contextlib import nullcontext

    if not destination.trackers:
        return nullcontext()
    from benchmarks.harness.tracking import StudyTracker

    return StudyTracker(out, study, destination)


def _report_check(study, tasks, out, args) -> int:
    """--check: the study, what it is checked against, what the records restore and how long the
    rest should take; after a rerun into --out, its comparison with the published tables."""
    from benchmarks.harness.checking import estimate_line, published_part, records_to_restore

    print(study.to_toml(), end="")
    published = PUBLISHED / study.name
    if args.preset and not args.config and (published / "study.toml").exists():
        try:
            check_published(study, published, subset=True)
            if not (out / "results.csv").exists():   # not a rerun: the published tables are its records'
                from benchmarks.analysis.tables import check_tables
                check_tables(published)
        except (StudyError, ValueError) as e:
            return _fail(e)
        print(published_part(study, published))
    if args.records is not None:
        print(f"# restores {records_to_restore(tasks, out, args.records)} finished trial(s) from the records in "
              f"{args.records} (checked, not rerun; --records none runs every trial)")
    print(estimate_line(tasks, out, args.records, args.workers, args.batch))
    rerun = out / "results.csv"
    if published.joinpath("study.toml").exists() and args.preset and not args.config and rerun.exists():
        from benchmarks.analysis.reproduce import compare_results, format_comparison

        try:   # a rerun, whole or partial: does it reproduce the published tables?
            rows = compare_results(rerun, published / "results.csv")
        except ValueError as e:
            return _fail(e)
        print(format_comparison(rows))
        return 1 if any(r["verdict"] == "differ" for r in rows) else 0
    return 0


def _run(study, tasks, out, args, argv, started, tracker) -> int:
    from benchmarks.harness.batch import ExecutionError
    from benchmarks.harness.execute import execute, study_batch

    remove_temporaries(out)
    _check_same_study(out, study)  # again, now that no other run can write it
    write_text(out / "study.toml", study.to_toml())
    # What the run is, before it runs: a run stopped before its end still leaves its study's
    # manifest (robot sha256, versions, commit) for publish --records.
    early = {"started": started, "invocations": invocations(out, len(tasks)), "cpu": describe_machine()}
    write_text(out / "manifest.json", json.dumps(study_manifest(study, args, argv, early), indent=2) + "\n")
    parts = []
    if args.records:
        from benchmarks.harness import records

        restored = records.restore_all(args.records, tasks, out)
        parts = records.parts(args.records)
        print(f"restored {restored} finished trial(s) from the records in {args.records}; they are checked, not rerun")
    rows = [None] * len(tasks)
    scanned, columns = [False], result_columns(study)

    def write_table():
        write_csv(out / "results.csv", columns, [{k: r.get(k, "") for k in columns} for r in rows if r is not None])

    def on_result(i, result):
        if not isinstance(result, BaseException):
            rows[i] = results_row(tasks[i], result, out)
            if tracker is not None:   # from the files this process wrote, wherever the trial ran
                tracker.trial_finished(tasks[i])
            if scanned[0]:  # not before every finished trial is in: the table never shrinks
                write_table()

    def on_scanned():
        scanned[0] = True
        write_table()

    skipped = sum((t.out / "result.json").exists() for t in tasks)
    batch = args.batch or study_batch(tasks, args.workers or os.cpu_count() or 1)
    batch_how = "--batch" if args.batch else "the least modelled wall time (benchmarks.harness.execute.default_batch)"
    ran = time.time()
    try:
        results = execute(tasks, args.workers, args.ray, on_result, on_scanned=on_scanned,
                          batch=batch, device=args.device)
    except KeyboardInterrupt:
        print(f"interrupted; rerun the same command to resume into {out}", file=sys.stderr)
        return 130
    except ExecutionError as e:
        return _fail(e)
    # the trials this invocation finished: a failed or interrupted one is not among them
    finished = sum(not isinstance(r, BaseException) for r in results) - skipped
    wall = {"started": started, "execution_seconds": time.time() - ran, "skipped": skipped, "ran": finished,
            "load_average": os.getloadavg(), "batch": batch, "batch_how": batch_how,
            "device": args.device or "cpu", "cpu": describe_machine(), "parts": parts}
    where = f"Ray ({args.ray})" if args.ray else f"{args.workers or os.cpu_count()} local worker(s)"
    wall["invocations"] = invocations(out, len(tasks)) + [
        {"started": started, "execution_seconds": wall["execution_seconds"], "ran": finished,
         "skipped": skipped, "where": f"{where}, {os.cpu_count()} cores"}]
    table = [r for r in rows if r is not None]
    write_table()
    comparisons = stats_rows(table, study.seed) if table else []
    write_csv(out / "stats.csv", stats_columns(study), comparisons)
    if table and not args.no_report:
        from benchmarks.analysis import figure_data
        from benchmarks.analysis.report import write_report

        figure_data.compute(out, tasks, table)    # what the figures show; the report only reads

        where += (f", {tasks[0].config.physics.backend} backend on {args.device or 'cpu'}, lockstep batches of up to "
                  f"{batch} trials (batch size from {batch_how})")
        command = " ".join(["python -m benchmarks.ablate", *argv])
        write_report(out, study, tasks, table, comparisons, wall | {"command": command, "where": where})
        print(f"report: {out / 'report.md'}")
    wall["wall_seconds"] = time.time() - started
    write_text(out / "manifest.json", json.dumps(study_manifest(study, args, argv, wall), indent=2) + "\n")
    return _finish(tasks, results, out, tracker)


def _finish(tasks, results, out, tracker) -> int:
    """The trackers get the study's files; the exit status: 1, with one line, if a trial failed."""
    if tracker is not None:
        from benchmarks.analysis.report import FIGURES
        from benchmarks.analysis.rliable_stats import FILES

        tracker.finished([out / name for name in ("study.toml", "results.csv", "stats.csv", "report.md",
                                                   "manifest.json", *FILES, *FIGURES)])
    failed = [(t, r) for t, r in zip(tasks, results) if isinstance(r, BaseException)]
    if failed:  # each is listed above (FAILED ...); one line here
        task, error = failed[0]
        more = f" (and {len(failed) - 1} more, listed above)" if len(failed) > 1 else ""
        print(f"error: {len(failed)} trial(s) failed: {task.out.relative_to(out)}: "
              f"{' '.join(str(error).split())}{more}; fix or delete their directories and rerun", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    run_main(main)
