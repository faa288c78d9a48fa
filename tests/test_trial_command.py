"""`python -m evolution.trial` as a newcomer runs it: --out defaults under runs/, a resume takes the
saved configuration, a finished trial is final (no larger --generations, no --record), and
benchmarks.analysis.trials plots and sums up trial directories."""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from benchmarks.analysis import trials as plot_trials
from evolution.trial import run as trial
from evolution.trial.logs import read_log

SMALL = ["--arm", "first54", "--generations", "2", "--population", "6", "--checkpoint-every", "1"]


def test_out_defaults_under_runs_and_a_resume_reads_the_saved_configuration(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert trial.main([*SMALL, "--seed", "3"]) == 0
    out = tmp_path / "runs" / "first54-seed3-trial0"
    first = capsys.readouterr().out
    assert (out / "result.json").is_file() and "after 10 evaluations" in first
    # --resume alone (the default seed would be 0, the default generations 5,000): the saved trial
    assert trial.main(["--out", str(out), "--resume"]) == 0
    assert capsys.readouterr().out == first
    # an option given with --resume changes the saved configuration: another trial is refused
    with pytest.raises(SystemExit) as stop:
        trial.main(["--out", str(out), "--resume", "--population", "8"])
    assert stop.value.code == 2 and "population 6 (saved) != 8 (asked)" in capsys.readouterr().err


def test_a_finished_trial_is_final(tmp_path, capsys):
    out = tmp_path / "t"
    assert trial.main([*SMALL, "--out", str(out)]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        trial.main(["--out", str(out), "--resume", "--generations", "3"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "holds a finished trial of 2 generations, which is final" in err
    with pytest.raises(SystemExit) as stop:
        trial.main(["--out", str(out), "--resume", "--record"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "--record:" in err and "python -m evolution.replay" in err
    assert not (out / "best_evaluation.npz").exists()


def test_an_unfinished_trial_grows_its_generations_on_resume(tmp_path, capsys):
    """A resume with more generations continues the saved trial: 6 + 2 x 2, then + 2 x 1."""
    out = tmp_path / "t"
    assert trial.main([*SMALL, "--out", str(out)]) == 0
    (out / "result.json").unlink()   # as a trial killed at its last checkpoint, with all its rows
    assert trial.main(["--out", str(out), "--resume", "--generations", "3"]) == 0
    assert "after 12 evaluations" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["arm"] == "first54" and manifest["config"]["population"] == 6


def test_trials_command_plots_and_sums_up_trial_directories(tmp_path, capsys):
    dirs = []
    for seed in (0, 1):
        dirs.append(tmp_path / f"s{seed}")
        assert trial.main([*SMALL, "--seed", str(seed), "--out", str(dirs[-1])]) == 0
    capsys.readouterr()
    figure = tmp_path / "cmp.png"
    assert plot_trials.main([*map(str, dirs), "--out", str(figure)]) == 0
    lines = capsys.readouterr().out.splitlines()
    for d, line in zip(dirs, lines):
        log = read_log(d / "log.csv")
        best = float(np.max(log["DistanceDifference"]))
        assert line.startswith(f"first54 trial 0 ({d}): 10 evaluations (finished), best distance {best:.3f} m")
    with Image.open(figure) as image:
        assert image.format == "PNG" and np.asarray(image.convert("L")).std() > 5
    with pytest.raises(SystemExit) as stop:
        plot_trials.main([str(tmp_path / "missing")])
    assert stop.value.code == 2


def test_trial_help_lists_the_contact_sets(capsys):
    with pytest.raises(SystemExit):
        trial.main(["--help"])
    assert "webots or project" in " ".join(capsys.readouterr().out.split())
