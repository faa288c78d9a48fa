"""How closely our robot moves like the authors' Webots Mantis: random genomes on both simulators.

Every trial starts with `population` genomes drawn from U(-1, 1) and evaluates each once, on
a robot that is never reset (generation 0). The same holds in the authors' logs, so their
generation-0 rows and ours are samples of one distribution if the physics agree. This runs
our generation 0 (reference protocol, `--generations 0`) for each physics variant and arm
through the study runner (benchmarks.harness.execute: every trial in one call, compatible ones
in lockstep batches on --workers processes), and writes a markdown comparison with a
two-sample Kolmogorov-Smirnov test on the distances (scipy.stats.ks_2samp).

    python -m benchmarks.validation.fidelity                        # 3 seeds x 100 genomes, both arms, all variants
    python -m benchmarks.validation.fidelity --variant ours --variant ours-feet --variant webots --arm scope \
        --substep 0.016 0.008 0.004 --seeds 0 1 2 3 4 5 6 7 8 9 --report docs/fidelity.md   # the published page
    python -m benchmarks.validation.fidelity --quick                # 1 seed x 20 genomes, scope arm, 'ours' only
    python -m benchmarks.validation.fidelity --variant ours --contact stiffness=6.25e5 --contact damping=8e4

Variants are named, documented parameter sets (VARIANTS); none is fitted to the logs. Finished
trials are kept under --runs and reused by a later call with the same settings and robot file;
so are diverged ones (their diverged.txt), which keep the evaluations they finished.
The report goes to RUNS/report.md (RUNS/quick.md with --quick); the tracked docs/fidelity.md
is written only when `--report docs/fidelity.md` asks for it.
"""
from __future__ import annotations

import dataclasses
import hashlib
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from benchmarks.harness.execute import execute
from benchmarks.harness.paths import portable_path
from benchmarks.harness.study import Trial
from benchmarks.analysis.authors import LOGS, SUMMARY, read_log, read_summary
from benchmarks.validation.variants import C_SOFT, K_SOFT, VARIANTS, WEBOTS_ERP, Variant, ode_spring
from dynamics import MANTIS_URDF, ContactParams, ServoParams, SimulationDiverged
from dynamics.contact import WEBOTS_SOFT_CFM, WEBOTS_SOFT_ERP
from dynamics.servo import WEBOTS_CFM
from dynamics.urdf import read_robot_file
from evolution.trial import logs
from evolution.io.bounds import BOUNDS
from evolution.io.cli import Parser, nonempty_path, run_main, summary
from evolution.trial.config import TrialConfig
from evolution.io.files import DirectoryBusy, check_output_dir, check_output_file, write_text

# Trials stored before the native backend was renamed sit under its former name and carry it in
# their configurations; they are still read (the command line offers the current names only).
FORMER_BACKEND_NAMES = {"native": "pinocchio"}

ARMS = {"scope": "scope-6x9", "baseline": None}   # baseline: the preset's reading of it
PROTOCOL = "reference"


def authors_farthest() -> float:
    """The farthest any evaluation of the authors' runs (all of benchmarks/data/webots/runs-summary.csv)
    went in 15 s, evolved gaits included."""
    return float(read_summary(SUMMARY)["final_best"].max())


def authors_generation0(arm: str) -> list[np.ndarray]:
    """Per shipped log of `arm`, its generation-0 rows (DistanceDifference, StabilityRatio)."""
    runs = []
    for path in sorted((LOGS / arm).glob("*.csv.gz")):
        log = read_log(path)
        runs.append(log[log["Generation"] == 0])
    if not runs:
        raise FileNotFoundError(f"no logs of arm {arm!r} under {LOGS}")
    return runs


@dataclass
class Sample:
    """The generation-0 evaluations of several runs: distances and stability ratios per run."""
    label: str
    distances: list = field(default_factory=list)
    ratios: list = field(default_factory=list)
    note: str = ""
    diverged: list = field(default_factory=list)   # one line per diverged trial

    def row(self) -> dict:
        d = np.concatenate(self.distances)
        return {"runs": len(self.distances), "n": d.size, "implausible": int(np.sum(d > authors_farthest())),
                "mean": d.mean(), "median": np.median(d),
                "p90": np.percentile(d, 90), "best": np.mean([x.max() for x in self.distances]),
                "stability": np.concatenate(self.ratios).mean()}


def sha8(path: Path) -> str:
    return hashlib.sha256(read_robot_file(path)).hexdigest()[:8]


DIVERGED = "diverged.txt"   # a diverged trial is not rerun: it would diverge again


def trials(variant: Variant, arm: str, seeds, population: int, robot: Path, runs: Path,
           backend: str = "native", substep: float = 0.016) -> list[Trial]:
    """Our generation 0 of one variant and arm as study trials (benchmarks.harness.study.Trial),
    one per seed, in RUNS/VARIANT-PHYSICS-ROBOT-BACKEND-SUBSTEP/ARM/populationP-seedS. Trials kept
    under the backend's former name (FORMER_BACKEND_NAMES) are reused."""
    from evolution.trial.protocols import get_protocol

    name = ARMS[arm] or get_protocol(PROTOCOL).baseline
    contact, servo = variant.texts()
    physics_id = hashlib.sha256(repr((contact, servo, variant.contact.friction)).encode()).hexdigest()[:8]

    def folder(backend_name):
        return runs / f"{variant.name}-{physics_id}-{sha8(robot)}-{backend_name}-{substep:g}" / name

    where, former = folder(backend), FORMER_BACKEND_NAMES.get(backend)
    if former and not where.is_dir() and folder(former).is_dir():
        where = folder(former)   # their stored backend "pinocchio" reads as "native" (evolution.trial.config)
    tasks = [Trial(TrialConfig.of(robot=str(robot), arm=name, protocol=PROTOCOL, generations=0, population=population,
                               seed=s, backend=backend, substep=substep, friction=variant.contact.friction,
                               contact=contact, servo=servo),
                   where / f"population{population}-seed{s}",
                   f"{variant.name}/{sha8(robot)}/{substep * 1e3:g} ms/seed {s}") for s in seeds]
    if tasks:
        tasks[0].config.validate()   # before any trial runs; the others differ only in their seed
    return tasks


def run(tasks: list[Trial], workers: int | None = None) -> None:
    """Run the trials through the study runner (benchmarks.harness.execute), compatible ones in
    parallel lockstep batches on `workers` processes (default: the cores); finished ones are
    read, not rerun, and so are diverged ones (their DIVERGED marker). A trial shared by two
    entries (a --before-robot with the same bytes) runs once."""
    unique = {}
    for task in tasks:
        unique.setdefault(task.out, task)
    todo = [task for task in unique.values() if not (task.out / DIVERGED).exists()]
    if todo:
        mark_diverged(todo, execute(todo, workers))


def mark_diverged(tasks: list[Trial], results: list) -> None:
    """Give each trial whose result is SimulationDiverged its DIVERGED marker (the reason); then
    raise the first other failure, if any."""
    for task, result in zip(tasks, results):
        if isinstance(result, SimulationDiverged):
            write_text(task.out / DIVERGED, str(result))
    failed = [r for r in results if isinstance(r, BaseException) and not isinstance(r, SimulationDiverged)]
    if failed:
        raise failed[0]


def sample(tasks: list[Trial], variant: Variant) -> Sample:
    """The sample of one variant's and arm's trials, read from their directories. A trial whose
    simulation diverged keeps the evaluations it finished before (its log), and the reason is
    noted in the sample."""
    config = tasks[0].config
    sample = Sample(f"ours, {variant.name}, {config.arm}, {config.physics.substep * 1e3:g} ms")
    for task in tasks:
        d = task.out
        rows = (d / "log.csv").read_text().count("\n") - 1
        log = logs.read_log(d / "log.csv") if rows > 0 else np.zeros(0, dtype=[("DistanceDifference", float)])
        if (d / DIVERGED).exists():
            sample.diverged.append(f"seed {task.config.seed}: {(d / DIVERGED).read_text().split(';')[0]}, "
                                   f"after {log.size} of {config.ga.population} evaluations")
        if log.size:
            sample.distances.append(log["DistanceDifference"])
            sample.ratios.append(log["StabilityRatio"])
    if not sample.distances:
        sample.note = "every trial diverged before its first evaluation ended"
    return sample


def authors_sample(arm: str) -> Sample:
    runs = authors_generation0(arm)
    return Sample(f"Webots (authors), {arm}", [r["DistanceDifference"] for r in runs],
                  [r["StabilityRatio"] for r in runs])


# --- the report -----------------------------------------------------------------------------
REMAINING = """\
- **The Mantis's default is the Webots sets** (the webots rows): ContactParams.webots() and
  ServoParams.webots(), whole-body contact. The project's own sets (the ours rows: a softer
  contact and motors) remain the default for other robots. With the Webots sets the median
  and the 90th percentile of the random gaits' distances come within 20 % of the authors' at
  the study's 16 ms substep, and their stability ratio within a few per cent; at 8 and 4 ms
  the median falls a fifth to a quarter short, the 90th percentile 15 to 21 %. What is left is short, not long: the differences
  below that make our robot lose more per step (no restitution, a friction spring instead of
  ODE's rigid friction rows, an implicit motor law) are the candidates; none is fitted here.
- **Feet down: a touch, not a force.** The authors' feet carry TouchSensors with no type, i.e.
  Webots' default "bumper", which reports a collision; the stability ratio counts a foot as
  down when its sphere reaches the ground, pushing or not (the heavily damped Webots contact,
  c = {c_soft:.3g} N s/m, holds a lifting foot that is still in the ground at zero force).
- **The implicit solve**. Each substep is one convex minimisation (docs/method.md). The active
  sets it replaced could cycle when releasing a sticking foot undid its friction as well: with
  the Webots sets a foot then stayed released while it sank 1.2 m into the ground, and their
  random gaits went 60 % farther (a median of 0.74 m at 16 ms, against 0.46 m now). A foot swung down fast is redone at finer
  substeps when it would end one more than 1.5 cm in the ground (the runaway guard).
- **Integration step**. Webots/ODE steps the whole world at 32 ms with a first-order
  semi-implicit solver; we substep (the rows at 16, 8 and 4 ms show how far our answer
  depends on it). Two integrator faults once made our 16 ms robot gain energy (the base's
  linear velocity turned with its frame by an explicit step; a slipping foot kept its full
  friction force after it had stopped); both are fixed. The "beyond" column counts what
  would be left of such energy gains.
- **Whole-body contact**. In Webots every part has a bounding object (body box 2.4 x 1 x
  0.25 m, each coxa, femur and tibia box, the foot spheres); here every URDF collision
  primitive is a contact sphere (box corners) with the feet's law (the ours-feet rows: feet
  only). Box corners, not faces: a box edge or face on the ground is held at its corners only.
- **Contact model**. ODE solves each contact as a soft constraint: the normal with softERP
  0.2 and softCFM 1e-5 (a spring-damper of k = {k_soft:.3g} N/m, c = {c_soft:.3g} N s/m at 32 ms,
  which the Webots sets use), friction as a rigid velocity constraint inside a friction
  pyramid (mu 12), plus Webots' default restitution 0.5 above 0.01 m/s. Ours keeps a
  tangential spring of {kt_ours:.3g} N/m with a sliding anchor inside a friction disc whose
  radius is mu times the normal force at the substep's start, and has no restitution. (The
  project's own normal spring-damper: k = {k_ours:.3g} N/m, c = {c_ours:.3g} N s/m.)
- **Motors**. Webots' RotationalMotor (maxTorque only: P gain 10, maxVelocity 10 rad/s) sets
  an ODE joint motor: a velocity row capped at maxTorque. Its softness is the joint's CFM, by
  ODE's default the world CFM 1e-5, i.e. a damper of 1 / CFM = {kv_webots:.3g} N m s/rad on the
  velocity error, which the Webots sets use (0.8 mm at the feet standing); the project's
  loop has gain {kv:.3g} N m s/rad (6 mm). Webots computes the commanded velocity from the
  position at the start of its 32 ms step; ours evaluates the position error at the end of
  each substep (implicit), a difference of a few per cent in how fast a joint closes its error.
- **Torque limits**. The world gives the RPC coxa (at x = -1.2 m) maxTorque 1850 N m and the
  other coxae 1950 N m; our URDF gives every coxa 1900 N m.
- **Foot offset**. The saved world has the foot spheres 1.581 to 1.597 m along the tibia
  (attached by ODE fixed joints that drift); the URDF puts them at 1.6 m.
- **Sample size**. The authors' numbers pool 10 logs per arm; ours pool the seeds run here. The
  KS p-value treats evaluations as independent, which they are not within one run (the robot
  is never reset), so read it as a distance between distributions, not a significance test.
"""


def _fmt(row: dict) -> str:
    return (f"{row['runs']} | {row['n']} | {row['implausible']} | {row['mean']:.2f} | {row['median']:.2f} | {row['p90']:.2f} | "
            f"{row['best']:.2f} | {row['stability']:.2f}")


def code_state() -> str:
    """The commit the measurement ran on, and the physics files that differed from it."""
    def git(*a):
        return subprocess.run(["git", *a], capture_output=True, text=True, cwd=Path(__file__).parent).stdout.strip()
    try:
        commit, dirty = git("rev-parse", "--short", "HEAD"), git("status", "--porcelain", "--", "dynamics", "urdf")
    except OSError:
        return "code state unknown (no git)"
    changed = sorted({line[3:] for line in dirty.splitlines()})
    return f"commit {commit or 'unknown'}" + (f", with uncommitted changes to {', '.join(changed)}" if changed else "")


def report(command: str, authors: dict, ours: list, variants: dict, robots: dict) -> str:
    lines = ["# Fidelity: our random-genome evaluations against the authors' Webots generation 0", "",
             f"Generated by `{command}` ({code_state()}); do not edit by hand.", "",
             "Each trial evaluates its initial population (genomes drawn from U(-1, 1)) once, on a robot "
             "that is never reset, with the reference protocol (15 s windows). The authors' rows pool the "
             "generation 0 of their shipped logs (`benchmarks/data/webots/logs`). KS: two-sample "
             "Kolmogorov-Smirnov test (scipy.stats.ks_2samp) of our distances against the authors' of the "
             "same arm; ratio: ours / authors.", "",
             f"Beyond: evaluations that went farther than any of the authors' "
             f"{len(read_summary(SUMMARY)):,} runs ever did "
             f"({authors_farthest():.1f} m, evolved gaits included), i.e. a simulation that gained energy "
             "without diverging.", "",
             "| sample | runs | evaluations | beyond | mean (m) | median (m) | 90th pct (m) | best per run, mean (m) "
             "| stability ratio | KS D | KS p | median ratio | 90th pct ratio |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for arm, sample in authors.items():
        lines.append(f"| {sample.label} | {_fmt(sample.row())} | | | | |")
    for arm, robot, variant, sample in ours:
        if sample.note:
            lines.append(f"| {sample.label} ({robots[robot]}) | {sample.note} ||||||||||||")
            continue
        ref, row = authors[arm], sample.row()
        ks = stats.ks_2samp(np.concatenate(sample.distances), np.concatenate(ref.distances))
        r = ref.row()
        mark = f" [{len(sample.diverged)} diverged]" if sample.diverged else ""
        lines.append(f"| {sample.label} ({robots[robot]}){mark} | {_fmt(row)} | {ks.statistic:.3f} | {ks.pvalue:.2g} "
                     f"| {row['median'] / r['median']:.2f} | {row['p90'] / r['p90']:.2f} |")
    notes = [f"- {sample.label} ({robots[robot]}), {line}" for _, robot, _, sample in ours for line in sample.diverged]
    if notes:
        lines += ["", "Trials whose simulation diverged (their finished evaluations are counted above):", ""] + notes
    lines += ["", "Physics variants (none fitted to the logs):", ""]
    lines += [f"- `{v.name}`: {v.what} ({v.changes()})." for v in variants.values()]
    lines += ["", "Robot files:", ""]
    lines += [f"- `{label}`: {portable_path(path)}" for path, label in robots.items()]
    c, s = ContactParams(), ServoParams()
    lines += ["", "## Webots contact as a spring-damper", "",
              "ODE turns a constraint's (ERP, CFM) at step h into k = ERP / (h CFM), c = (1 - ERP) / CFM:", "",
              "| source | ERP | CFM | k (N/m) | c (N s/m) |", "|---|---|---|---|---|"]
    for what, erp in (("contact softERP (Webots default, used for contacts)", WEBOTS_SOFT_ERP),
                      ("world ERP (applies to joints, not contacts)", WEBOTS_ERP)):
        k, cc = ode_spring(erp, WEBOTS_SOFT_CFM)
        lines.append(f"| {what} | {erp} | {WEBOTS_SOFT_CFM:g} | {k:.3g} | {cc:.3g} |")
    lines.append(f"| the project's set (ContactParams defaults) | | | {c.stiffness:.3g} | {c.damping:.3g} |")
    lines += ["", "## Differences that remain, and why", "",
              REMAINING.format(k_soft=K_SOFT, c_soft=C_SOFT, k_ours=c.stiffness, c_ours=c.damping,
                               kt_ours=c.tangential_stiffness, kv=s.velocity_gain,
                               kv_webots=1.0 / WEBOTS_CFM)]
    return "\n".join(lines)


# --- command line ---------------------------------------------------------------------------
def _params(pairs, cls, what: str):
    """`cls` defaults with the `name=value` pairs applied; ValueError naming a bad pair."""
    names = {f.name for f in dataclasses.fields(cls)}
    values = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or name not in names:
            raise ValueError(f"--{what} {pair!r}: expected NAME=VALUE with NAME one of {sorted(names)}")
        try:
            values[name] = float(text)
        except ValueError:
            raise ValueError(f"--{what} {pair!r}: {text!r} is not a number") from None
    return cls(**values)


def _check_args(args) -> None:
    """ValueError (OSError, DirectoryBusy) for the first argument that cannot be run or written."""
    if (len(args.seeds) > BOUNDS["seeds"] or len(set(args.seeds)) != len(args.seeds)
            or not all(0 <= s <= BOUNDS["seed"] for s in args.seeds)):
        raise ValueError(f"--seeds {args.seeds}: need at most {BOUNDS['seeds']:,} distinct integers "
                         f"in [0, {BOUNDS['seed']:,}]")
    if not 5 <= args.population <= BOUNDS["population"]:
        raise ValueError(f"--population {args.population}: need 5 (the tournament size) to "
                         f"{BOUNDS['population']:,}")
    if args.workers is not None and not 1 <= args.workers <= BOUNDS["workers"]:
        raise ValueError(f"--workers {args.workers}: need 1 to {BOUNDS['workers']:,}")
    if any(not (np.isfinite(h) and h > 0) for h in args.substep):
        raise ValueError(f"--substep {args.substep}: need positive seconds")
    check_output_file(args.report)
    check_output_dir(args.runs)


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.validation.fidelity", description=summary(__doc__))
    p.add_argument("--variant", action="append", choices=sorted(VARIANTS),
                   help="physics variant (repeatable; default: all)")
    p.add_argument("--contact", action="append", default=[], metavar="NAME=VALUE",
                   help="a ContactParams field for an extra 'custom' variant (repeatable)")
    p.add_argument("--servo", action="append", default=[], metavar="NAME=VALUE",
                   help="a ServoParams field for the 'custom' variant (repeatable)")
    p.add_argument("--arm", action="append", choices=sorted(ARMS), help="authors' arm (default: both)")
    p.add_argument("--robot", action="append", type=Path, help="URDF (repeatable; default: the Mantis)")
    p.add_argument("--before-robot", type=Path, help="a URDF before a change (e.g. git show HEAD~:urdf/mantis.urdf), "
                   "run with the first variant at the first substep only, for before/after rows")
    p.add_argument("--seeds", type=int, nargs="+", help="trial seeds, one trial each (default: 0 1 2; --quick: 0)")
    p.add_argument("--population", type=int, help="genomes per trial (default: the authors' 100; --quick: 20)")
    p.add_argument("--backend", default="native", choices=("native", "torch"), help="physics backend")
    p.add_argument("--substep", type=float, nargs="+", default=[0.016], help="physics substep(s) (s)")
    p.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    p.add_argument("--quick", action="store_true", help="seed 0, 20 genomes, scope arm, 'ours' (a smoke run)")
    p.add_argument("--runs", type=nonempty_path, default=Path("runs/fidelity"), help="where trials are kept")
    p.add_argument("--report", type=nonempty_path, help="markdown output (default: RUNS/report.md; with --quick, "
                   "RUNS/quick.md); the published page is docs/fidelity.md")
    args = p.parse_args(argv)
    command = "python -m benchmarks.validation.fidelity" + "".join(" " + shlex.quote(a) for a in (argv or sys.argv[1:]))
    if args.quick:
        args.arm, args.variant = args.arm or ["scope"], args.variant or ["ours"]
    args.seeds = args.seeds if args.seeds is not None else [0] if args.quick else [0, 1, 2]
    args.population = args.population if args.population is not None else 20 if args.quick else 100
    args.report = args.report or args.runs / ("quick.md" if args.quick else "report.md")
    try:
        _check_args(args)   # every input and output, before the first simulation
        variants = {n: VARIANTS[n] for n in (args.variant or VARIANTS)}
        if args.contact or args.servo:
            custom = Variant("custom", "the project's sets with the parameters given on the command line",
                             _params(args.contact, ContactParams, "contact"), _params(args.servo, ServoParams, "servo"))
            variants = {**({} if args.variant is None else variants), "custom": custom}
        robots = {}
        for path in [*(args.robot or [MANTIS_URDF]), *([args.before_robot] if args.before_robot else [])]:
            if not Path(path).is_file():
                raise ValueError(f"--robot {path}: no such file")
            robots[Path(path)] = f"{Path(path).name} {sha8(path)}"
        arms = args.arm or list(ARMS)
        authors = {arm: authors_sample(arm) for arm in arms}
        # The cross product of robots, substeps, variants and arms; a --before-robot only with the
        # first variant at the first substep.
        combos = [(robot, substep, variant) for robot in robots if robot != args.before_robot
                  for substep in args.substep for variant in variants.values()]
        if args.before_robot:
            combos.insert(0, (args.before_robot, args.substep[0], next(iter(variants.values()))))
        grid = []
        for robot, substep, variant in combos:
            for arm in arms:
                print(f"{variant.name} / {arm} / {robots[robot]} / {substep * 1e3:g} ms: "
                      f"{len(args.seeds)} x {args.population} evaluations", flush=True)
                grid.append((arm, robot, variant, trials(variant, arm, args.seeds, args.population, robot,
                                                         args.runs, args.backend, substep)))
        run([task for *_, tasks in grid for task in tasks], args.workers)
        ours = []
        for arm, robot, variant, tasks in grid:
            found = sample(tasks, variant)
            if robot == args.before_robot:
                found.label = "before: " + found.label
            ours.append((arm, robot, variant, found))
    except BrokenPipeError:   # the reader of the progress lines has gone: run_main stops quietly
        raise
    except (ValueError, OSError, DirectoryBusy) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    text = report(command, authors, ours, variants, robots)
    try:
        write_text(args.report, text + "\n")
    except OSError as err:   # checked above; the disk can still fill or the folder change
        print(f"error: --report {args.report}: {err.strerror}", file=sys.stderr)
        return 1
    print(text)
    return 0


if __name__ == "__main__":
    run_main(main)
