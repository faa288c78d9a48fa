"""A study: arms x settings x trials, described by a preset, a TOML file and flags, validated.

A study file (every key optional; a list in [settings] is a grid axis)::

    extends = "quick"                     # the preset it starts from: quick, medium, reference, paper
    seed = 0                              # study seed: with the trial index it fixes each trial
    trials = 4                            # per arm and setting
    arms = ["scope-6x9", "first54"]       # the names `python -m evolution.trial --arm` takes
    keeps = ["6x9", "3x18", "6x3-dense"]  # adds scope-K1xK2[-pP][-dense] for every keep ...
    sparsities = [0, 50, 90]              # ... and sparsity percentile
    [settings]                            # any TrialConfig field but arm, seed and trial
    protocol = "reference"                # the protocol of method section 8: reference or paper
    generations = 5
    population = 10
    sensor_noise = [0.0, 0.05]            # two settings: without and with noise

Values come from the preset, then the file, then the flags. Every problem (an unknown key, a
wrong type, an arm that does not exist or does not fit the robot, a bad setting) is a
StudyError naming where the value came from (`file:line`, `--flag` or `preset NAME`), raised
by `load_study` before anything runs.

The presets are benchmarks.harness.presets'. Every key, its type, default and meaning:
docs/study.md, which `python -m benchmarks.harness.study --out docs/study.md` writes from the
tables of benchmarks.harness.study_keys that the reader itself uses.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from benchmarks.harness.presets import DEFAULT_PRESET, PRESETS
from benchmarks.harness.study_keys import DEFAULT_KEEPS, DEFAULT_SPARSITIES, SETTING_DEFAULTS, TOP_KEYS
from benchmarks.harness.study_keys import main   # the reference page's command: python -m benchmarks.harness.study
from evolution.io.cli import run_main
from evolution.io.bounds import BOUNDS
from evolution.io.files import read_regular
from evolution.trial.config import FORMER_KEYS, OPTIONAL, ConfigError, TrialConfig
from evolution.trial.tracking import TRACKERS
from dynamics.urdf import PACKAGE
from scope.arms import arm_name, default_arm, parse_arm

__all__ = ["Study", "StudyError", "Trial", "load_study", "read_toml", "written_name"]

# Below these, rank tests have little power and the arms have not yet parted (the authors' mean
# curves part after about 150 generations): the report says the study is a smoke test.
SMOKE_TRIALS, SMOKE_GENERATIONS = 20, 150
_KEEP = re.compile(r"([1-9][0-9]*)x([1-9][0-9]*)(-dense)?")
# A study's name names its output and published folders, and is read back from its study.toml.
NAME = re.compile(r"[A-Za-z0-9_-]+")
NAME_RULE = "must be letters, digits, '-' and '_' only"
STUDY_BYTES = 1_000_000     # a study file is a few hundred bytes; the published ones are under 1 kB
WRITTEN = "# study {}, every value explicit"   # to_toml's first line: the study's name


class StudyError(ValueError):
    """A study that cannot run; the message starts with where the bad value came from."""


@dataclass(frozen=True)
class Trial:
    """One task: a trial's configuration, its output directory, and its place in the grid."""

    config: TrialConfig
    out: Path
    setting: str   # label of its setting ("" when the study has one)

    @property
    def evaluations(self) -> int:
        return self.config.evaluations


@dataclass(frozen=True)
class Study:
    name: str
    seed: int
    trials: int
    arms: tuple
    settings: dict                 # key -> value, or a tuple of values (a grid axis)
    log: tuple = ()                # experiment trackers (evolution.trial.tracking), and MLflow's URI
    tracking_uri: str = ""
    origin: dict = field(default_factory=dict, compare=False, repr=False)  # key -> where from

    @property
    def baselines(self) -> list:
        return [arm for arm in self.arms if parse_arm(arm).kind != "scope"]

    def grid(self) -> list:
        """[(label, {key: value})]: one entry per combination of the list-valued settings."""
        axes = [k for k, v in self.settings.items() if isinstance(v, tuple)]
        out = []
        for values in itertools.product(*(self.settings[k] for k in axes)):
            setting = dict(self.settings) | dict(zip(axes, values))
            label = ",".join(f"{k}={_short(k, v)}" for k, v in zip(axes, values))
            out.append((label, setting))
        return out

    @staticmethod
    def axes_of(label: str) -> dict:
        """{axis: value text} of a `grid` label (results.csv's setting); {} for the label ""."""
        return dict(part.split("=", 1) for part in label.split(",") if part)

    def tasks(self, out: Path) -> list:
        """Every trial, setting by setting, arm by arm; directories below out/trials."""
        tasks = []
        for label, setting in self.grid():
            base = Path(out) / "trials" / label if label else Path(out) / "trials"
            for arm in self.arms:
                first = TrialConfig.of(arm=arm, seed=self.seed, trial=0, **setting)
                for k in range(self.trials):   # the trials share their physics, protocol and GA
                    tasks.append(Trial(dataclasses.replace(first, trial=k), base / arm / f"trial-{k}", label))
        return tasks

    @property
    def smoke(self) -> bool:
        generations = self.settings["generations"]
        fewest = min(generations) if isinstance(generations, tuple) else generations
        return self.trials < SMOKE_TRIALS or fewest < SMOKE_GENERATIONS

    def to_dict(self) -> dict:
        settings = {k: list(v) if isinstance(v, tuple) else v for k, v in self.settings.items()
                    if not (k in OPTIONAL and v == SETTING_DEFAULTS[k])}   # as a study stored them before these keys
        tracking = {"log": list(self.log)} if self.log else {}
        tracking |= {"tracking_uri": self.tracking_uri} if self.tracking_uri else {}
        return {"name": self.name, "seed": self.seed, "trials": self.trials,
                "arms": list(self.arms), **tracking, "settings": settings}

    def to_toml(self) -> str:
        """The resolved study as a study file: `--config` reads it back to the same trials."""
        d = self.to_dict()
        # JSON strings, numbers, booleans and flat arrays are valid TOML values.
        lines = [WRITTEN.format(self.name)]
        lines += [f"{k} = {json.dumps(d[k])}" for k in ("seed", "trials", "arms", "log", "tracking_uri") if k in d]
        lines += ["", "[settings]"] + [f"{k} = {json.dumps(v)}" for k, v in d["settings"].items()]
        return "\n".join(lines) + "\n"


def written_name(path) -> str | None:
    """The study's name in the first line of a file to_toml wrote (a study's output directory
    keeps its study as study.toml), or None for any other file."""
    try:
        first = (read_regular(Path(path), STUDY_BYTES).decode(errors="replace").splitlines() or [""])[0]
    except (OSError, ValueError):
        return None
    name = re.fullmatch(re.escape(WRITTEN).replace(r"\{\}", r"(\S+)"), first)
    return name[1] if name else None


def _short(key: str, value) -> str:
    text = Path(value).stem if key == "robot" else "none" if key == "damage" and value == "" else str(value)
    return re.sub(r"[^\w.+-]", "_", text)


# --- reading a study file --------------------------------------------------------------------
def _key_lines(text: str) -> dict:
    """'key' or 'table.key' -> the line where it is set (tables: their header line)."""
    lines, table = {}, ""
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if m := re.match(r"\[\s*([\w.-]+)\s*\]", s):
            table = m[1] + "."
            lines.setdefault(m[1], n)
        elif m := re.match(r"""([\w.-]+|"[^"]*"|'[^']*')\s*=""", s):
            lines.setdefault(table + m[1].strip("\"'"), n)
    return lines


def _element_lines(text: str, start: int, values: list) -> list:
    """Line of each element of a list set on line `start` (the first line, at or after the
    previous element's, that shows it)."""
    rows, out, at = text.splitlines(), [], start
    for value in values:
        shown = (f'"{value}"', f"'{value}'") if isinstance(value, str) else (str(value),)
        for n in range(at, len(rows) + 1):
            if any(s in rows[n - 1] for s in shown):
                at = n
                break
        out.append(at)
    return out


def read_toml(path) -> tuple:
    """(raw dict, origin) from a study file; unknown keys fail here with a close match."""
    path = Path(path)
    try:
        text = read_regular(path, STUDY_BYTES).decode()
    except OSError as e:
        raise StudyError(f"{path}: cannot read the study file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise StudyError(f"{path}: not a text file, so not TOML (byte {e.start} is {e.object[e.start]:#04x})") from None
    except ValueError as e:   # a pipe or device, or too large
        raise StudyError(f"{e}; a study file is a regular TOML file") from None
    try:
        raw = tomllib.loads(text)
    except RecursionError:   # tomllib reads nested tables and arrays recursively
        raise StudyError(f"{path}: tables or arrays nested too deeply for TOML's reader; a study file "
                         "nests at most two levels") from None
    except tomllib.TOMLDecodeError as e:
        line = re.search(r"line (\d+)", str(e))
        line = line[1] if line else max(1, len(text.splitlines()))  # "at end of document"
        raise StudyError(f"{path}:{line}: not valid TOML ({e})") from None
    lines = _key_lines(text)

    def at(key):
        return f"{path}:{lines.get(key, 1)}"

    def unknown(keys, valid, prefix=""):
        for key in keys:
            if key not in valid:
                close = difflib.get_close_matches(key, valid, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else f"; valid keys: {', '.join(valid)}"
                raise StudyError(f"{at(prefix + key)}: unknown key {prefix + key!r}{hint}")

    unknown(raw, TOP_KEYS)
    settings = raw.get("settings", {})
    if not isinstance(settings, dict):
        raise StudyError(f"{at('settings')}: settings must be a table ([settings]), got {settings!r}")
    for old, new in FORMER_KEYS.items():   # a study file of an earlier version
        if old in settings and new not in settings:
            settings[new] = settings.pop(old)
            lines[f"settings.{new}"] = lines.get(f"settings.{old}", 1)
    unknown(settings, list(SETTING_DEFAULTS), "settings.")
    origin = {key: at(key) for key in raw if key != "settings"}
    origin |= {f"settings.{key}": at(f"settings.{key}") for key in settings}
    for key in ("arms", "keeps", "sparsities"):
        if isinstance(raw.get(key), list):
            for i, n in enumerate(_element_lines(text, lines.get(key, 1), raw[key])):
                origin[f"{key}[{i}]"] = f"{path}:{n}"

    def beside(robot):  # a relative robot path is relative to the study file; package://... is the package's
        if not isinstance(robot, str) or robot.startswith(PACKAGE):
            return robot
        return str((path.parent / robot).resolve())

    if "robot" in settings:
        robot = settings["robot"]
        settings["robot"] = [beside(r) for r in robot] if isinstance(robot, list) else beside(robot)
    return raw, origin


# --- building and checking a study -----------------------------------------------------------
def load_study(preset: str | None = None, config=None, overrides: dict | None = None) -> Study:
    """The study from a preset, a study file and overrides, checked in full before it runs.
    Its name: the one a resolved study file's first line gives (an output directory's study.toml),
    else the file's stem, else the preset's.

    overrides: key ('trials', 'arms', 'settings.population', ...) -> (value, where), e.g.
    {'trials': (8, '--trials')}; 'arms' given there replaces the file's arms, keeps and
    sparsities. preset: the preset to start from; default the file's `extends`, else quick.
    """
    raw, origin = read_toml(config) if config is not None else ({}, {})
    base = preset or raw.get("extends", DEFAULT_PRESET)
    if base not in PRESETS:
        where = "--preset" if preset else origin.get("extends", "extends")
        raise StudyError(f"{where}: unknown preset {base!r}; choose one of {', '.join(PRESETS)}")
    merged = copy.deepcopy(PRESETS[base])
    if any(key in raw for key in ("arms", "keeps", "sparsities")):
        del merged["arms"]  # a file that names arms names all of them
    where = {key: f"preset {base}" for key in merged if key != "settings"}
    where |= {f"settings.{key}": f"preset {base}" for key in merged["settings"]}
    for key, value in raw.items():
        if key == "settings":
            merged["settings"].update(value)
        elif key != "extends":
            merged[key] = value
    where |= origin
    for key, (value, flag) in (overrides or {}).items():
        if key == "arms":
            for generated in ("keeps", "sparsities"):
                merged.pop(generated, None)
            where |= {f"arms[{i}]": flag for i in range(len(value))}
        if key.startswith("settings."):
            merged["settings"][key.split(".", 1)[1]] = value
        else:
            merged[key] = value
        where[key] = flag
    name = (written_name(config) or Path(config).stem) if config is not None else base
    if not NAME.fullmatch(name):
        raise StudyError(f"{config}: the study's name {name!r} {NAME_RULE}")
    _adapt_preset_arms(merged, where)
    study = _resolve(name, merged, where)
    total = len(study.arms) * study.trials * math.prod(len(v) for v in study.settings.values() if isinstance(v, tuple))
    if total > BOUNDS["study trials"]:
        raise StudyError(f"{where.get('trials', 'trials')}: {total:,} trials (arms x settings x trials), above "
                         f"the limit of {BOUNDS['study trials']:,}")
    labels = [label for label, _ in study.grid()]
    if len(set(labels)) != len(labels):   # two robots named alike: two settings, one trials/ folder
        twice = next(label for label in labels if labels.count(label) > 1)
        raise StudyError(f"{where.get('settings.robot', 'settings')}: two settings share the folder trials/{twice}/ "
                         "(robot files of one name, or values that read alike); rename one")
    _check_runnable(study)
    return study


def _robot(setting: dict):
    return TrialConfig.of(robot=setting["robot"], feet=setting["feet"], joint_limits=setting["joint_limits"],
                       effort=setting["effort"]).load_robot()


def _adapt_preset_arms(merged: dict, where: dict) -> None:
    """A preset's SCOPE arms are written for the Mantis (6 legs, 9 features per leg: 6x9 keeps a
    row per leg, 3x18 a row per pair of legs). On another robot they become the same keeps of
    its own legs: 4x9 and 2x18 on a 3-joint quadruped."""
    if "arms" not in merged or not str(where.get("arms", "")).startswith("preset"):
        return
    setting = SETTING_DEFAULTS | merged["settings"]
    if not all(isinstance(setting[k], str) for k in ("robot", "feet", "joint_limits", "effort")):
        return   # a grid of robots shares its arms: they must fit every robot as written
    try:
        robot = _robot(setting)
        legs, per_leg = robot.n_legs, robot.joints_per_leg
    except (OSError, ValueError):
        return   # _check_runnable reports it
    if (legs, per_leg) == (6, 3):
        return
    arms = []
    for arm in merged["arms"]:
        spec = parse_arm(arm)
        if spec.kind != "scope" or spec.dense or spec.keep is None:   # `scope` fits every robot
            arms.append(arm)
            continue
        legs_per_row = max(6 // spec.keep[0], 1)
        if legs % legs_per_row == 0:
            suffix = arm[len(f"scope-{spec.keep[0]}x{spec.keep[1]}"):]
            arms.append(default_arm(legs // legs_per_row, per_leg * legs_per_row, suffix))
    merged["arms"] = list(dict.fromkeys(arms))
    where["arms"] = f"{where['arms']} (adapted to {Path(setting['robot']).name}: {legs} legs x {per_leg} joints)"


def _integer(value, where: str, key: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise StudyError(f"{where}: {key} must be an integer, got {value!r}")
    if value < low:
        raise StudyError(f"{where}: {key} must be >= {low}, got {value}")
    if value > high:   # a typo or an attack: the tasks alone would fill the memory
        raise StudyError(f"{where}: {key} must be <= {high:,}, got {value}")
    return value


def _list(value, where: str, key: str) -> list:
    if not isinstance(value, list) or not value:
        raise StudyError(f"{where}: {key} must be a non-empty list, got {value!r}")
    return value


def _resolve(name: str, d: dict, where: dict) -> Study:
    """Types and ranges of the top-level keys and settings; the arm list with its origins."""
    seed = _integer(d.get("seed", 0), where.get("seed", "seed"), "seed", 0, BOUNDS["seed"])
    trials = _integer(d.get("trials"), where.get("trials", "trials"), "trials", 1, BOUNDS["trials"])
    arms, origin = [], {}

    def add(arm, at):
        if not isinstance(arm, str):
            raise StudyError(f"{at}: an arm is a name such as 'scope-6x9' or 'first54', got {arm!r}")
        try:
            parse_arm(arm)
        except ValueError as e:
            raise StudyError(f"{at}: {e}") from None
        if arm in arms:
            raise StudyError(f"{at}: arm {arm!r} appears twice")
        arms.append(arm)
        origin[arm] = at

    size = lambda key, default: len(d[key]) if isinstance(d.get(key), list) else default
    many = size("keeps", 1) * size("sparsities", 1) if "keeps" in d or "sparsities" in d else 0
    many += size("arms", 0)
    if many > BOUNDS["arms"]:   # before any is built: a list of a thousand keeps by a thousand sparsities
        raise StudyError(f"{where.get('arms', where.get('keeps', 'arms'))}: {many:,} arms, above the limit of "
                         f"{BOUNDS['arms']:,}")
    if "arms" in d:
        for i, arm in enumerate(_list(d["arms"], where.get("arms", "arms"), "arms")):
            add(arm, where.get(f"arms[{i}]", where.get("arms", "arms")))
    if "keeps" in d or "sparsities" in d:
        keeps = _list(d.get("keeps", DEFAULT_KEEPS), where.get("keeps", "keeps"), "keeps")
        sparsities = _list(d.get("sparsities", DEFAULT_SPARSITIES), where.get("sparsities", "sparsities"), "sparsities")
        for i, keep in enumerate(keeps):
            at = where.get(f"keeps[{i}]", where.get("keeps", "keeps"))
            m = _KEEP.fullmatch(keep) if isinstance(keep, str) else None
            if m is None:
                raise StudyError(f"{at}: a keep is 'K1xK2' or 'K1xK2-dense' (e.g. '6x9'), got {keep!r}")
            for j, p in enumerate(sparsities):
                at_p = where.get(f"sparsities[{j}]", where.get("sparsities", "sparsities"))
                if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0 <= p < 100:
                    raise StudyError(f"{at_p}: a sparsity is a percentile in [0, 100), got {p!r}")
                add(arm_name((int(m[1]), int(m[2])), p, bool(m[3])), at)
    if not arms:
        raise StudyError(f"{where.get('arms', 'arms')}: the study has no arms")

    settings = {}
    for key, default in SETTING_DEFAULTS.items():
        at = where.get(f"settings.{key}", f"settings.{key}")
        value = d["settings"].get(key, default)
        values = _list(value, at, f"settings.{key}") if isinstance(value, list) else [value]
        checked = tuple(_setting(key, v, default, at) for v in values)
        if len(set(checked)) != len(checked):
            raise StudyError(f"{at}: settings.{key} lists a value twice: {value!r}")
        settings[key] = checked if len(checked) > 1 else checked[0]
        origin[f"settings.{key}"] = at
    log = tuple(_list(d["log"], where.get("log", "log"), "log")) if "log" in d else ()
    for i, tracker in enumerate(log):
        if tracker not in TRACKERS:
            raise StudyError(f"{where.get(f'log[{i}]', where.get('log', 'log'))}: unknown tracker {tracker!r}; "
                             f"choose {', '.join(TRACKERS)}")
    uri = d.get("tracking_uri", "")
    if not isinstance(uri, str):
        raise StudyError(f"{where.get('tracking_uri', 'tracking_uri')}: a tracking URI is a string, got {uri!r}")
    return Study(name, seed, trials, tuple(arms), settings, log=log, tracking_uri=uri, origin=origin)


def _setting(key: str, value, default, at: str):
    """A setting's value in the type of TrialConfig's default (an int is a fine float)."""
    kind = type(default)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value) if abs(value) < 2**1023 else math.inf   # refused below, not an OverflowError
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise StudyError(f"{at}: settings.{key} must be {kind.__name__}, got {value!r}")
    if kind is float and not math.isfinite(value):
        raise StudyError(f"{at}: settings.{key} must be finite, got {value!r}")
    return value


def _check_runnable(study: Study) -> None:
    """TrialConfig.validate accepts every arm in every setting (robots load, arms fit them); its
    error names the field at fault, reported where that field was set."""
    where = study.origin
    for _, setting in study.grid():
        for arm in study.arms:
            try:
                TrialConfig.of(arm=arm, seed=study.seed, **setting).validate()
            except ConfigError as e:
                place = where[arm] if e.field == "arm" else where.get(f"settings.{e.field}", where.get(e.field, "settings"))
                raise StudyError(f"{place}: {e}") from None


if __name__ == "__main__":
    run_main(main)
