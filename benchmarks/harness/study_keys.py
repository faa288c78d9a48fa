"""The study file's keys and their meaning, and the reference page docs/study.md made from them.

The reader (benchmarks.harness.study) accepts exactly these keys: the top level's (TOP_KEY_HELP:
type, meaning) and [settings]' (SETTING_DEFAULTS: TrialConfig's fields but the per-trial ones,
with SETTING_HELP's meaning), so the page cannot drift from what is read.
"""
from __future__ import annotations

import json
from pathlib import Path

from benchmarks.harness.paths import portable_path
from benchmarks.harness.presets import DEFAULT_PRESET, PRESETS
from dynamics.urdf import PACKAGE
from evolution.io.bounds import BOUNDS
from evolution.io.cli import Parser
from evolution.io.files import write_text
from evolution.trial.config import DEFAULTS, GAIT_AUTO
from evolution.optimizers import NAMES as OPTIMIZERS
from evolution.trial.protocols import PROTOCOLS
from evolution.trial.tracking import TRACKERS

__all__ = ["DEFAULT_KEEPS", "DEFAULT_SPARSITIES", "TOP_KEY_HELP", "TOP_KEYS", "SETTING_DEFAULTS", "SETTING_HELP",
           "reference_page"]

DEFAULT_KEEPS, DEFAULT_SPARSITIES = ["6x9"], [0]
TOP_KEY_HELP = {
    "extends": ("string", "The preset the file starts from: " + ", ".join(PRESETS) + ". "
                "`--preset` overrides it; without either the study starts from the "
                f"`{DEFAULT_PRESET}` preset."),
    "seed": (f"integer in [0, {BOUNDS['seed']:,}]", "The study seed: with a trial's index it fixes the trial's random streams "
             "(GA and sensor noise), whatever the batch or the process that runs it."),
    "trials": (f"integer in [1, {BOUNDS['trials']:,}]", "Trials per arm and setting."),
    "arms": ("list of strings", "The arms, as `python -m evolution.trial --arm` names them: "
             "`scope-K1xK2`, `scope-K1xK2-pP` (sparsity percentile P), `scope-K1xK2-dense`, `first54`, "
             "`sum`, `current`. A file that sets `arms`, `keeps` or `sparsities` names all its arms: the "
             "preset's are dropped."),
    "keeps": ("list of strings", "Adds an arm `scope-K1xK2[-pP][-dense]` for every keep (`K1xK2` or "
              f"`K1xK2-dense`) and every sparsity; `{json.dumps(DEFAULT_KEEPS)}` where only `sparsities` is set."),
    "sparsities": ("list of numbers in [0, 100)", "Sparsity percentiles crossed with `keeps` (0: no "
                   f"sparsification); `{json.dumps(DEFAULT_SPARSITIES)}` where only `keeps` is set."),
    "settings": ("table", "The trials' settings, the keys of the next table; a list of values is a grid "
                 "axis (every combination of the lists is a setting, each run with every arm)."),
    "log": ("list of strings", "Experiment trackers the study logs to: " + ", ".join(f"`{t}`" for t in TRACKERS)
            + " (docs/tracking.md; `--log` overrides it). How a study is reported, not what it runs: a "
            "rerun may change it."),
    "tracking_uri": ("string", "MLflow's tracking URI (\"\": the file store `./mlruns`); `--tracking-uri` "
                     "overrides it."),
}
TOP_KEYS = tuple(TOP_KEY_HELP)
_PER_TRIAL = ("arm", "seed", "trial")
# the gait space's default is `auto` (resolved per robot where a trial is made), not the Mantis' `raw`
SETTING_DEFAULTS = {k: v for k, v in DEFAULTS.items() if k not in _PER_TRIAL} | {"gait_space": GAIT_AUTO}
SETTING_HELP = {
    "robot": "URDF of a legged robot; a relative path is relative to the study file, and package://NAME/PATH "
             "is found in its package (ROS_PACKAGE_PATH, then the installed cmeel packages). The preset's arms "
             "adapt to its legs (6x9 on the Mantis, 4x9 on a 3-joint quadruped); the arm `scope` is each "
             "robot's own default keep.",
    "protocol": "The trials' protocol of method section 8: " + " or ".join(f"`{name}`" for name in PROTOCOLS)
                + " (`reference`: what the authors' code does; `paper`: what the paper says). A study file "
                "may still call it `preset`, its former name.",
    "generations": "Generations per trial after the initial population; each evaluates two children.",
    "population": "The GA's population; generation 0 evaluates it one individual at a time.",
    "sensor_noise": "Standard deviation (rad) of Gaussian noise on the joint readings the policy sees.",
    "backend": "Physics backend: `native` (C++ on Pinocchio) or `torch` "
               "(the same physics in batched tensor code).",
    "substep": "Physics substep (s); it must divide the 32 ms control frame.",
    "friction": "Coulomb friction coefficient of the robot's contact with the ground.",
    "fitness": "`distance` (the distance walked in an evaluation) or `distance_x_stability` (times the "
               "share of its frames with the body above the feet's support polygon).",
    "checkpoint_every": "Generations between checkpoints (a killed trial resumes from its last one).",
    "tournament": "Tournament size: the two fittest of it are the parents, the children replace its two worst.",
    "mutation_rate": "Probability that each gene of a child mutates.",
    "mutation_scale": "Standard deviation of a mutation's Gaussian step.",
    "feet": "Comma-separated foot links, where the robot's cannot be told apart (\"\": found from the URDF).",
    "joint_limits": "Limits for joints that have none: R (every one gets [-R, R] rad) or a TOML file "
                    "(\"\": none needed).",
    "effort": "Efforts (motor limits, N m or N) for leg joints that have none: N (every one gets N) or a TOML "
              "file (\"\": none needed).",
    "contact": "Contact parameters: \"\" (the robot's default set), `project`, `webots`, or NAME=VALUE,... "
               "changes (dynamics.parameters).",
    "servo": "Servo parameters, likewise.",
    "optimizer": "The optimizer (evolution.optimizers): " + ", ".join(f"`{name}`" for name in OPTIMIZERS)
                 + "; `ssga` is the steady-state GA of method section 6.",
    "damage": "What breaks and when, `KIND:PART[:FACTOR]@gen=N` or `@t=SECONDS` (dynamics.damage; "
              "docs/method.md, section 9): `limp` (motors off), `locked` (joint held), `weak` (torque "
              "limits times FACTOR) or `lost` (the leg below a joint no longer touches the ground), PART a "
              "leg or joint as `python -m dynamics.robot` names them; \"\" none.",
    "fall_scores_zero": "An evaluation in which the robot fell (docs/method.md, section 5) scores 0 distance "
                        "and fitness; false: its distance counts as it is.",
    "gait_space": "How the policy's outputs become joint targets (dynamics.gait_space): `raw` (radians as "
                  "they come, the authors' mapping for the Mantis), `stance` (offsets relative to the stance, "
                  "amplitudes scaled to the joint ranges, both within the limits, the frequency scaled with "
                  "leg length at the Mantis' Froude number) or `auto` (`raw` on the Mantis, `stance` elsewhere).",
    "cpg_frequency": "The pattern generator's frequency (Hz); 0: the gait space's own (the protocol's for "
                     "`raw`, scaled with leg length for `stance`).",
    "on_fall": "`stay`: a robot that fell is never reset (the authors' protocol); `right`: after an "
               "evaluation in which it fell it is righted in place in its stance (same x, y and heading, "
               "zero velocities) and goes on; log.csv's Reset column and results.csv's resets count it.",
}


_TYPE_NAMES = {str: "string", int: "integer", float: "number", bool: "boolean"}


def _shown(key: str, value) -> str:
    def robot(path):
        return path if path.startswith(PACKAGE) else portable_path(path)

    if key == "robot":
        value = [robot(v) for v in value] if isinstance(value, list) else robot(value)
    return f"`{json.dumps(value)}`"


def reference_page() -> str:
    """docs/study.md: every key of a study file with its type, default and meaning, and the
    presets' values, from the tables the reader uses (a setting without help is an error)."""
    missing = sorted(set(SETTING_DEFAULTS) - set(SETTING_HELP))
    if missing:
        raise RuntimeError(f"SETTING_HELP has no meaning for the TrialConfig field(s) {missing}")
    cell = lambda text: str(text).replace("|", "\\|")
    md = ["# The study file", "",
          "<!-- generated by `python -m benchmarks.harness.study --out docs/study.md` from benchmarks/harness/study_keys.py and presets.py; "
          "tests/test_study.py holds this page to it -->", "",
          "A study (`python -m benchmarks.ablate --config FILE.toml`) is a TOML file; every key is optional. "
          "Values come from the preset, then the file, then the command line's flags; an unknown key, a "
          "wrong type or an arm that does not fit the robot is refused before anything runs, with the "
          "file and line. `--check` validates a file and prints it resolved, every value explicit.", "",
          "```toml", 'extends = "quick"', "trials = 4", 'keeps = ["6x9", "3x18"]', "sparsities = [0, 50]",
          'arms = ["first54"]', "", "[settings]", "generations = 50", "population = 20",
          "sensor_noise = [0.0, 0.035]   # a grid axis: two settings", "```", "",
          "## Top-level keys", "", "| key | type | default | meaning |", "|---|---|---|---|"]
    for key, (kind, meaning) in TOP_KEY_HELP.items():
        default = {"extends": f"`{json.dumps(DEFAULT_PRESET)}`", "settings": "the preset's, else the next table's",
                   "keeps": "none", "sparsities": "none"}.get(key, "the preset's")
        md.append(f"| `{key}` | {kind} | {default} | {cell(meaning)} |")
    md += ["", "## `[settings]`", "",
           "Each value may also be a list of values of its type: a grid axis. The default is the "
           "preset's where the preset sets the key (next section), else this table's.", "",
           "| key | type | default | meaning |", "|---|---|---|---|"]
    for key, default in SETTING_DEFAULTS.items():
        md.append(f"| `{key}` | {_TYPE_NAMES[type(default)]} | {_shown(key, default)} | {cell(SETTING_HELP[key])} |")
    md += ["", "## Presets", "", "| preset | seed | trials | arms | settings |", "|---|---|---|---|---|"]
    for name, preset in PRESETS.items():
        settings = ", ".join(f"`{k}` = {_shown(k, v)}" for k, v in preset["settings"].items())
        md.append(f"| `{name}` | {preset['seed']} | {preset['trials']} | "
                  f"{', '.join(f'`{a}`' for a in preset['arms'])} | {settings} |")
    return "\n".join(md) + "\n"


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.harness.study",
               description="Print the reference page of the study file (docs/study.md): every key, its "
                           "type, default and meaning, and the presets.")
    p.add_argument("--out", type=Path, help="write the page to this file instead of printing it")
    args = p.parse_args(argv)
    page = reference_page()
    if args.out is None:
        print(page, end="")
        return 0
    try:
        write_text(args.out, page)
    except OSError as err:
        p.error(f"--out {args.out}: {err.strerror}")
    return 0
