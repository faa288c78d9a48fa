"""One trial: an optimizer (the steady-state GA by default) evolving a gait online on one robot
that is never reset (the authors' protocol; on_fall "right" rights it in place after a fall).

B compatible trials (same robot, arm and settings; their own seeds) step in lockstep on one
simulator of batch B. Each trial draws from its own generators, seeded from (study seed,
trial index), and steps its own robot, so its logs do not depend on B or on the process.

Per trial directory: log.csv (the authors' format, written as the run goes), best.npz,
manifest.json, checkpoint.pt (every few generations, atomically) and, at the end,
result.json. A killed trial resumes from its checkpoint and ends with the same logs.

One process at a time writes a trial directory (an OS lock). Resuming checks what it
resumes: the saved configuration field by field, the checkpoint, and the log's length and
last row; any mismatch is refused with the reason. A finished trial whose files disagree
with each other is reported, moved to DIR/corrupt-N/ and run again.

The parts: evolution.trial.config (the settings), evolution.trial.directory (the directory and its checks),
evolution.trial.checkpoint (the checkpoint format), evolution.trial.loop (the frame loop) and
evolution.trial.evaluation (what a window measures); this module is the command line and run_trials.
"""
from __future__ import annotations

import dataclasses
import json
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Callable, Sequence

from tqdm import tqdm

from dynamics import SimulationDiverged
from dynamics.robot import warn
from dynamics.urdf import robot_exists
from dynamics.simulator import BACKENDS
from scope.arms import default_arm

from dynamics.gait_space import SPACES

from ..io.cli import Parser, given, nonempty_path, summary
from .config import (DEFAULTS, FALL_POLICIES, FITNESS_MODES, FREE_ON_RESUME, GAIT_AUTO, ConfigError,  # noqa: F401
                     TrialConfig, diff)
from ..io.files import DirectoryBusy, DirectoryLock, check_output_dir, remove_temporaries
from .loop import Batch, LoopObserver, LoopState  # noqa: F401
from ..optimizers import NAMES as OPTIMIZERS
from .protocols import PROTOCOLS
from .recording import EvaluationRecorder
from .tracking import TRACKERS, Destination, TrialObserver, check_trackers, log_trial_files
from .directory import (TRIAL_FILES, CorruptTrial, TrialError, check_finished, check_manifest,  # noqa: F401
                        finished_result, preflight, read_checkpoint, resume_frame)


def run_trials(configs: Sequence[TrialConfig], out_dirs: Sequence[Path], resume: bool = True,
               progress: Callable[[int], None] | None = None, record: bool = False, device=None,
               dtype=None, observer: LoopObserver | None = None, log: Destination | None = None) -> list[dict]:
    """Run compatible trials in lockstep; finished ones (result.json present) are not rerun.

    Each directory is locked for the run (DirectoryBusy if another process holds it) and
    cleared of temporary files a killed writer left; what a resume would reuse is checked
    first (TrialError). record: keep each trial's best evaluation frame by frame
    (evolution.trial.recording). device, dtype: the torch backend's device (e.g. "cuda") and
    physics dtype (default float64); the native backend runs on the CPU in float64.
    observer: a LoopObserver that times the loop's stages (each batch reports to it). log: the
    experiment trackers each generation goes to (evolution.trial.tracking; one run per trial, which a
    resume continues; a finished trial's runs get what they lack from its files).
    Each configuration is validated first (TrialConfig.validate: free where a reader, such as
    the command line, already did in this process).
    """
    if len(configs) != len(out_dirs) or not configs:
        raise ValueError(f"need one output directory per trial, got {len(configs)} configs, {len(out_dirs)} dirs")
    for config in configs:
        config.validate()
    dirs = [Path(d) for d in out_dirs]
    with ExitStack() as locks:
        for d in dirs:
            check_output_dir(d)
            d.mkdir(parents=True, exist_ok=True)
            locks.enter_context(DirectoryLock(d))
            remove_temporaries(d)
        results = [finished_result(c, d) if resume else None for c, d in zip(configs, dirs)]
        todo = [i for i, r in enumerate(results) if r is None]
        if log is not None and log.trackers:   # a finished trial's runs get what they lack from its files
            for i in (i for i, r in enumerate(results) if r is not None):
                log_trial_files(dirs[i], configs[i].to_dict(), log, f"{configs[i].arm} trial {configs[i].trial}")
        for i in todo:
            if resume:
                check_manifest(dirs[i], configs[i])
        # Trials that resume together must be at the same frame: a batch killed while it wrote
        # its checkpoints can leave some a checkpoint behind. Each group runs as one batch.
        groups = {}
        for i in todo:
            groups.setdefault(resume_frame(configs[i], dirs[i]) if resume else 0, []).append(i)
        for group in groups.values():
            group_dirs = [dirs[i] for i in group]
            observers = [EvaluationRecorder(group_dirs, [configs[i] for i in group])] if record else []
            observers += [observer] if observer is not None else []
            with ExitStack() as tracked:
                if log is not None and log.trackers:
                    observers.append(tracked.enter_context(TrialObserver(group_dirs, [configs[i] for i in group], log)))
                batch = Batch.build([configs[i] for i in group], group_dirs, resume, device, dtype, observers)
                for i, r in zip(group, batch.run(progress)):
                    results[i] = r
    return results


def run_trial(config: TrialConfig, out_dir: Path, resume: bool = True,
              progress: Callable[[int], None] | None = None, record: bool = False,
              log: Destination | None = None) -> dict:
    return run_trials([config], [out_dir], resume, progress, record, log=log)[0]


def _saved(config: TrialConfig, out: Path, named: dict) -> TrialConfig:
    """The configuration a resume runs: the one the trial saved (a finished trial's result.json,
    else its manifest.json), with the options the command line named (`named`, flat settings) in
    place of its values; `config` where out holds neither readable. The run then checks the
    trial's files against it, as every resume does (damaged ones are reported there)."""
    for name in ("result.json", "manifest.json"):
        try:
            saved = json.loads((out / name).read_text())["config"]
            base = TrialConfig.from_dict(saved)
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if "robot" not in named and not robot_exists(base.physics.robot):
            named = named | {"robot": config.physics.robot}   # a moved checkout: compared by content
        config = base.replace(**named)
        was = saved.get("generations")
        if name == "result.json" and was is not None and config.ga.generations != was:
            raise TrialError(f"--generations {config.ga.generations}: {out} holds a finished trial of {was} "
                             "generations, which is final (--generations may grow only while a trial is "
                             "unfinished); use another --out")
        return config
    return config


def _parser() -> Parser:
    """The command line: one option per stored setting, then where the trial goes and how it runs."""
    p = Parser(prog="python -m evolution.trial", description=summary(__doc__))
    p.add_argument("--robot", default=DEFAULTS["robot"], help="URDF of a legged robot")
    p.add_argument("--arm", help="scope-K1xK2[-pP][-dense], first54, sum or current (default: the robot's "
                   "scope-LEGSx(3 x joints per leg), scope-6x9 on the Mantis)")
    p.add_argument("--protocol", default=DEFAULTS["protocol"], choices=sorted(PROTOCOLS),
                   help="protocol of method section 8")
    p.add_argument("--optimizer", default=DEFAULTS["optimizer"], choices=OPTIMIZERS,
                   help="the optimizer (evolution.optimizers): the steady-state GA of method section 6, "
                   "or another with its budget of evaluations")
    p.add_argument("--generations", type=int, default=DEFAULTS["generations"],
                   help="generations after the initial population, two evaluations each (the paper's 5000: "
                   "10,100 evaluations with a population of 100)")
    p.add_argument("--population", type=int, default=DEFAULTS["population"], help="the GA's population")
    p.add_argument("--seed", type=int, default=DEFAULTS["seed"], help="study seed")
    p.add_argument("--trial", type=int, default=DEFAULTS["trial"], help="trial index (with --seed fixes the streams)")
    p.add_argument("--sensor-noise", type=float, default=DEFAULTS["sensor_noise"], help="std (rad) on joint readings")
    p.add_argument("--backend", default=DEFAULTS["backend"], choices=BACKENDS, help="physics backend")
    p.add_argument("--substep", type=float, default=DEFAULTS["substep"], help="physics substep (s)")
    p.add_argument("--friction", type=float, default=DEFAULTS["friction"], help="Coulomb friction coefficient")
    p.add_argument("--fitness", default=DEFAULTS["fitness"], choices=FITNESS_MODES,
                   help="distance walked per evaluation, or times the share of frames above the support polygon")
    p.add_argument("--checkpoint-every", type=int, default=DEFAULTS["checkpoint_every"], help="generations between checkpoints")
    p.add_argument("--tournament", type=int, default=DEFAULTS["tournament"], help="tournament size of the GA")
    p.add_argument("--mutation-rate", type=float, default=DEFAULTS["mutation_rate"],
                   help="probability that a gene of a child mutates")
    p.add_argument("--mutation-scale", type=float, default=DEFAULTS["mutation_scale"],
                   help="standard deviation of a mutation's Gaussian step")
    p.add_argument("--feet", default=DEFAULTS["feet"], help="comma-separated foot links (python -m dynamics.robot "
                   "URDF lists what is found)")
    p.add_argument("--joint-limits", default=DEFAULTS["joint_limits"],
                   help="limits for joints that have none: R (every one gets [-R, R] rad) or a TOML file")
    p.add_argument("--effort", default=DEFAULTS["effort"], help="efforts for leg joints that have none: N "
                   "(every one gets N, in N m or N) or a TOML file (default = N, [joints] name = N)")
    p.add_argument("--contact", default=DEFAULTS["contact"], help="contact parameters: webots or project (a base "
                   "set), or NAME=VALUE,... changes of the robot's default set (dynamics.parameters; empty: "
                   "webots on the Mantis, project on any other robot)")
    p.add_argument("--servo", default=DEFAULTS["servo"], help="servo parameters, likewise")
    p.add_argument("--fall-scores-zero", action="store_true", help="an evaluation in which the robot fell "
                   "(its base upside down, or its body on the ground most of the time: docs/method.md, "
                   "section 5) scores distance and fitness 0; falls are logged either way (log.csv's Fell)")
    p.add_argument("--damage", default=DEFAULTS["damage"], help="what breaks and when: KIND:PART[:FACTOR]@gen=N "
                   "or @t=SECONDS, KIND limp, locked, weak or lost, PART a leg or joint as python -m dynamics.robot "
                   "names them, e.g. lost:LM@gen=1000 or weak:RA:0.3@t=300 (dynamics.damage; docs/method.md)")
    p.add_argument("--gait-space", default=GAIT_AUTO, choices=(GAIT_AUTO, *SPACES), help="how the policy's "
                   "outputs become joint targets (dynamics.gait_space): raw radians (the authors' mapping), "
                   "or relative to the stance and the joint ranges; auto: raw on the Mantis, stance elsewhere")
    p.add_argument("--cpg-frequency", type=float, default=DEFAULTS["cpg_frequency"], help="the pattern "
                   "generator's frequency in Hz (0: the gait space's own; stance scales the protocol's with leg length)")
    p.add_argument("--on-fall", default=DEFAULTS["on_fall"], choices=FALL_POLICIES, help="stay: a fallen robot "
                   "is never reset (the authors' protocol); right: after an evaluation in which it fell it is "
                   "righted in place in its stance (log.csv's Reset)")
    p.add_argument("--out", type=nonempty_path, help="output directory of the trial (default: "
                   "runs/ARM-seedSEED-trialTRIAL)")
    p.add_argument("--resume", action="store_true", help="continue a killed trial from its checkpoint, with "
                   "the configuration it saved (options given change it: refused where the "
                   "trial would be another one; --generations may grow while the trial is unfinished, a "
                   "finished trial is final)")
    p.add_argument("--check", action="store_true", help="check the configuration and --out, run nothing")
    p.add_argument("--record", action="store_true", help="keep the best evaluation frame by frame "
                   "(best_evaluation.npz; evolution.replay DIR --recorded --html OUT.html shows it)")
    p.add_argument("--log", help="experiment trackers, comma-separated: " + ", ".join(TRACKERS) + " (each "
                   "generation's figures; TensorBoard into OUT/tensorboard; docs/tracking.md)")
    p.add_argument("--tracking-uri", default="", help="MLflow's tracking URI (default: the file store ./mlruns)")
    return p


def main(argv=None) -> int:
    p = _parser()
    args = vars(p.parse_args(argv))
    named = given(p, argv)
    record = args.pop("record")
    trackers, uri = args.pop("log"), args.pop("tracking_uri")
    out, resume, check = args.pop("out"), args.pop("resume"), args.pop("check")
    arm = args.pop("arm")
    try:
        config = TrialConfig.of(**args)
        if arm is None:
            robot = config.load_robot()
            arm = default_arm(robot.n_legs, robot.joints_per_leg)
        config = dataclasses.replace(config, arm=arm)
        out = out or Path("runs") / f"{config.arm}-seed{config.seed}-trial{config.trial}"
        if resume:
            config = _saved(config, out, {k: v for k, v in args.items() if k in named} | (
                {"arm": arm} if "arm" in named else {}))
        config.validate()
        warn(config.load_robot())
        if not resume and (out / "log.csv").exists():
            raise TrialError(f"{out} already holds a trial; pass --resume to continue it or choose another --out")
        if record and (out / "result.json").exists():
            raise TrialError(f"--record: {out} holds a finished trial; its best evaluation's motion can only be "
                             "recorded while the trial runs (it depends on where the robot stood when it ran); "
                             f"python -m evolution.replay {out} replays its best genome from a standing start")
        preflight(config, out, resume)
        log = Destination(check_trackers(t.strip() for t in trackers.split(",") if t.strip()) if trackers else (), uri)
        if not check:
            total = config.evaluations
            done = resume_frame(config, out) // config.protocol.rules().evaluation_frames if resume else 0
            # A trial of the default 5,000 generations runs for hours: a terminal sees it move
            # (disable=None: no bar where stderr is not a terminal, as in the study's workers' logs).
            with tqdm(total=total, initial=min(done, total), unit="eval", desc=f"{config.arm} trial {config.trial}",
                      disable=None, file=sys.stderr, dynamic_ncols=True, smoothing=0.05) as bar:
                result = run_trial(config, out, resume=resume, record=record, progress=bar.update, log=log)
    except (ValueError, DirectoryBusy, OSError, SimulationDiverged) as err:  # bad input, busy or unusable --out
        p.error(str(err))
    if check:
        print(f"ok: {config.arm} trial {config.trial} into {out}")
        return 0
    print(f"{config.arm} trial {config.trial}: best distance {result['final_best']:.3f} m "
          f"after {result['evaluations']} evaluations ({result['wall_seconds']:.1f} s)")
    return 0

