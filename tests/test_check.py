"""What `benchmarks.ablate --check` says before a run (the published study it is checked against,
what the records restore, how long the rest takes), `--records none`, the rerun comparison's
verdict on cells too small to test, and `--report-only`."""
from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from benchmarks import ablate
from benchmarks.harness.execute import BATCH_COST
from benchmarks.analysis.reproduce import compare_results, format_comparison

ROOT = Path(__file__).resolve().parents[1]
TINY = """\
trials = 2
arms = ["scope-6x9", "first54"]
[settings]
generations = 2
population = 6
"""


def _check(capsys, *args) -> str:
    assert ablate.main([*args, "--check"]) == 0
    return capsys.readouterr().out


def test_check_of_a_partial_rerun_names_the_part_and_accepts_it(tmp_path, capsys):
    out = _check(capsys, "--preset", "medium", "--arms", "scope-6x9,first54", "--trials", "10",
                 "--sensor-noise", "0", "--out", str(tmp_path / "check10"))
    assert "arms, trials and grid values may be a subset of its (a partial rerun)" in out
    assert ("# this run is a part of it: arms scope-6x9, first54 of 9; 10 of 30 trials per arm; "
            "settings.sensor_noise 0.0 of [0.0, 0.035]") in out
    whole = _check(capsys, "--preset", "medium", "--out", str(tmp_path / "whole"))
    assert "# this run is the whole study" in whole


def test_check_says_what_the_records_restore_and_records_none_restores_nothing(tmp_path, capsys):
    args = ["--preset", "long", "--arms", "scope-6x9", "--trials", "1", "--workers", "1", "--batch", "1"]
    restored = _check(capsys, *args, "--out", str(tmp_path / "a"))
    assert "# restores 1 finished trial(s) from the records in" in restored
    assert "# to run: nothing" in restored
    rerun = _check(capsys, *args, "--records", "none", "--out", str(tmp_path / "b"))
    assert "restores" not in rerun
    # one trial of 100 + 2 x 5,000 evaluations at batch 1 on one worker: the cost model's figure
    minutes = 10_100 * BATCH_COST[1] / 60
    assert f"# to run: 1 trial(s), 10,100 evaluations: about {minutes:.0f} min on 1 worker(s)" in rerun


def _results(path: Path, finals: list) -> Path:
    columns = ("setting", "arm", "trial", "protocol", "generations", "population", "sensor_noise", "optimizer",
               "backend", "final_best")
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        for trial, final in enumerate(finals):
            writer.writerow({"setting": "", "arm": "first54", "trial": trial, "protocol": "reference",
                             "generations": 5, "population": 10, "sensor_noise": 0.0, "optimizer": "ssga",
                             "backend": "native", "final_best": final})
    return path


def test_a_cell_of_too_few_trials_is_not_called_in_agreement(tmp_path):
    published = _results(tmp_path / "published.csv", [1.0, 2.0, 3.0, 4.0, 5.0])
    far = _results(tmp_path / "far.csv", [10.0, 11.0, 12.0])           # 3 trials, all far off
    rows = compare_results(far, published)
    assert rows[0]["verdict"] == "too few to test" and "too few trials" in format_comparison(rows)
    farther = _results(tmp_path / "farther.csv", [10.0, 11.0, 12.0, 13.0])   # 4: the test can tell
    assert compare_results(farther, published)[0]["verdict"] == "differ"
    close = _results(tmp_path / "close.csv", [1.0, 2.0, 3.0, 4.5])
    assert compare_results(close, published)[0]["verdict"] == "agree"


def test_report_only_redraws_a_finished_study_and_refuses_an_unfinished_one(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "run"
    assert ablate.main(["--config", str(config), "--out", str(out), "--workers", "1", "--no-report"]) == 0
    assert not (out / "report.md").exists()
    written = (out / "study.toml").read_text()
    assert written.startswith("# study tiny,")
    assert ablate.main(["--out", str(out), "--report-only", "--workers", "1"]) == 0
    assert (out / "report.md").is_file() and "restored" not in capsys.readouterr().out
    # the study keeps its name (not the file's stem, "study")
    assert (out / "study.toml").read_text() == written and json.loads((out / "manifest.json").read_text())["study"]["name"] == "tiny"
    shutil.rmtree(out / "trials" / "first54")
    assert ablate.main(["--out", str(out), "--report-only"]) == 2
    assert "--report-only: 2 of the 4 trials in" in capsys.readouterr().err
    assert ablate.main(["--out", str(tmp_path / "nothing"), "--report-only"]) == 2
    assert "is not a study's output directory" in capsys.readouterr().err


def test_ablate_help_shows_the_preset_defaults_and_the_contact_sets(capsys):
    with pytest.raises(SystemExit):
        ablate.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for shown in ("quick: 3)", "quick: 0)", "quick: 0.0)", "quick: scope-6x9,scope-6x9-p50"):
        assert shown in text.replace("- ", "-"), shown
    assert "webots or project" in text
