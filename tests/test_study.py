"""Study descriptions: presets, study files, flags; bad files fail before anything runs."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from benchmarks import ablate
from benchmarks.harness.presets import PRESETS
from benchmarks.harness.study import StudyError, load_study


def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip())
    return path


@pytest.mark.parametrize("name", list(PRESETS))
def test_presets_are_valid_studies(name):
    study = load_study(name)
    assert study.name == name
    assert list(study.arms) == PRESETS[name]["arms"]
    assert study.baselines and len(study.baselines) < len(study.arms)


def test_published_scale_and_smoke_flag():
    for name in ("reference", "paper"):
        study = load_study(name)
        assert study.trials == 500 and study.settings["generations"] == 5000
        assert study.settings["protocol"] == name and not study.smoke
    assert load_study("quick").smoke


def test_file_grid_of_keeps_sparsities_and_settings(tmp_path):
    path = write(tmp_path, """
        trials = 2
        seed = 7
        arms = ["first54"]
        keeps = ["6x9", "6x3-dense"]
        sparsities = [0, 50]
        [settings]
        generations = 3
        population = 6
        sensor_noise = [0, 0.05]
    """)
    study = load_study(config=path)
    assert study.arms == ("first54", "scope-6x9", "scope-6x9-p50", "scope-6x3-dense", "scope-6x3-p50-dense")
    assert [label for label, _ in study.grid()] == ["sensor_noise=0.0", "sensor_noise=0.05"]
    tasks = study.tasks(tmp_path / "out")
    assert len(tasks) == 2 * 5 * 2
    last = tasks[-1]
    assert last.out == tmp_path / "out" / "trials" / "sensor_noise=0.05" / "scope-6x3-p50-dense" / "trial-1"
    assert (last.config.seed, last.config.trial, last.config.protocol.sensor_noise) == (7, 1, 0.05)
    assert last.evaluations == 6 + 2 * 3
    assert len({t.out for t in tasks}) == len(tasks)


def test_flags_override_preset_and_file(tmp_path):
    path = write(tmp_path, """
        extends = "reference"
        trials = 9
        [settings]
        population = 12
    """)
    study = load_study(config=path, overrides={
        "trials": (3, "--trials"), "arms": (["scope-6x9", "current"], "--arms"),
        "settings.generations": (2, "--generations")})
    assert (study.trials, study.arms) == (3, ("scope-6x9", "current"))
    assert study.settings["generations"] == 2 and study.settings["population"] == 12
    assert study.settings["protocol"] == "reference"
    assert load_study("paper", config=path).settings["protocol"] == "paper"  # --preset beats extends


def test_resolved_study_reads_back_to_the_same_trials(tmp_path):
    study = load_study("quick", overrides={"settings.sensor_noise": ([0.0, 0.1], "--sensor-noise")})
    again = load_study(config=write(tmp_path, study.to_toml()))
    assert [(t.config, t.out) for t in again.tasks(tmp_path)] == [(t.config, t.out) for t in study.tasks(tmp_path)]


def test_relative_robot_path_is_relative_to_the_file(tmp_path):
    robot = Path(__file__).resolve().parents[1] / "urdf" / "mantis.urdf"
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "m.urdf").write_bytes(robot.read_bytes())
    study = load_study(config=write(tmp_path, '[settings]\nrobot = "robots/m.urdf"\n'))
    assert study.settings["robot"] == str((tmp_path / "robots" / "m.urdf").resolve())


BAD = {
    "unknown arm": ('trials = 2\narms = [\n  "scope-6x9",\n  "scope-6x9-turbo",\n]\n',
                    4, "unknown arm 'scope-6x9-turbo'"),
    "keep too large": ('arms = ["first54", "scope-7x9"]\n', 1, "keep=7x9 does not fit"),
    "keep not 54 features": ('trials = 2\nkeeps = ["6x9", "6x3"]\n', 2, "cannot drive 54 gait parameters"),
    "negative trials": ('seed = 1\ntrials = -4\n', 2, "trials must be >= 1, got -4"),
    "typo in a key": ("trials = 2\n[settings]\ngenerations = 3\npopulaton = 8\n", 4,
                      "unknown key 'settings.populaton'; did you mean 'population'?"),
    "typo at the top": ("trails = 3\n", 1, "unknown key 'trails'; did you mean 'trials'?"),
    "wrong type": ('[settings]\ngenerations = "many"\n', 2, "settings.generations must be int"),
    "population below tournament": ("[settings]\n\npopulation = 3\n", 3, "population=3"),
    "unknown protocol": ('[settings]\npreset = "webots"\n', 2, "unknown protocol 'webots'"),
    "missing robot": ('[settings]\nrobot = "nowhere.urdf"\n', 2, "URDF not found"),
    "bad sparsity": ('keeps = ["6x9"]\nsparsities = [0,\n 100]\n', 3, "percentile in [0, 100)"),
    "not TOML": ('trials = 2\narms = ["scope-6x9"\n', 2, "not valid TOML"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_study_file_fails_with_line_and_reason(tmp_path, case):
    text, line, reason = BAD[case]
    path = write(tmp_path, text)
    with pytest.raises(StudyError) as error:
        load_study(config=path)
    assert str(error.value).startswith(f"{path}:{line}: ")
    assert reason in str(error.value)


def test_keep_must_fit_the_robot_of_the_study(tmp_path, solo12_path):
    """The Mantis keep 6x9 does not fit a four-legged robot; 4x9 does (URDF swap-in)."""
    robot = f'[settings]\nrobot = "{solo12_path}"\n'
    path = write(tmp_path, f'arms = ["scope-4x9", "current",\n  "scope-6x9"]\n{robot}')
    with pytest.raises(StudyError, match=r"keep=6x9 does not fit .* \(robot solo12.urdf: 4 legs x 3 joints\)") as error:
        load_study(config=path)
    assert str(error.value).startswith(f"{path}:2: arm 'scope-6x9'")
    study = load_study(config=write(tmp_path, f'arms = ["scope-4x9", "current"]\n{robot}', "ok.toml"))
    assert study.arms == ("scope-4x9", "current")


def test_bad_study_file_runs_nothing(tmp_path, capsys):
    path = write(tmp_path, BAD["unknown arm"][0])
    out = tmp_path / "out"
    assert ablate.main(["--config", str(path), "--out", str(out)]) == 2
    assert f"{path}:4: unknown arm" in capsys.readouterr().err
    assert not out.exists()


def test_bad_flags_name_the_flag(tmp_path, capsys):
    assert ablate.main(["--trials", "0", "--out", str(tmp_path / "o")]) == 2
    assert "--trials: trials must be >= 1" in capsys.readouterr().err
    assert ablate.main(["--arms", "scope-6x9,nope", "--out", str(tmp_path / "o")]) == 2
    assert "--arms: unknown arm 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_check_validates_and_prints_without_running(tmp_path, capsys):
    out = tmp_path / "out"
    assert ablate.main(["--preset", "reference", "--check", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "2 arm(s) x 1 setting(s) x 500 trial(s) = 1000 trials" in printed
    assert 'arms = ["scope-6x9", "first54"]' in printed
    assert not out.exists()


DOCS_STUDY = Path(__file__).resolve().parent.parent / "docs" / "study.md"


def test_the_reference_page_is_generated_from_the_reader(capsys):
    """docs/study.md is what `python -m benchmarks.harness.study` prints: regenerate it with
    `python -m benchmarks.harness.study --out docs/study.md` after changing a key."""
    from benchmarks.harness import study

    assert study.main([]) == 0
    assert capsys.readouterr().out == DOCS_STUDY.read_text()


def test_the_reference_page_names_every_key_the_reader_takes():
    from benchmarks.harness.study_keys import SETTING_DEFAULTS, SETTING_HELP, TOP_KEYS, reference_page

    page = reference_page()
    rows = {line.split("|")[1].strip().strip("`") for line in page.splitlines() if line.startswith("| `")}
    assert set(TOP_KEYS) | set(SETTING_DEFAULTS) <= rows
    assert set(SETTING_HELP) == set(SETTING_DEFAULTS)                # no help for a setting that is gone
    assert "| `robot` | string | `\"urdf/mantis.urdf\"` |" in page     # relative, not this machine's path
    assert "| `generations` | integer | `5000` |" in page


def test_the_reference_page_example_is_a_valid_study(tmp_path):
    from benchmarks.harness.study_keys import reference_page

    example = reference_page().split("```toml\n", 1)[1].split("```", 1)[0]
    study = load_study(config=write(tmp_path, example))
    assert study.trials == 4 and study.settings["sensor_noise"] == (0.0, 0.035)
    assert set(study.arms) == {"scope-6x9", "scope-6x9-p50", "scope-3x18", "scope-3x18-p50", "first54"}


def test_a_setting_without_help_fails_the_page(monkeypatch):
    from benchmarks.harness import study_keys

    monkeypatch.setitem(study_keys.SETTING_DEFAULTS, "new_field", 1)
    with pytest.raises(RuntimeError, match="new_field"):
        study_keys.reference_page()
