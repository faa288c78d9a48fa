"""Experiment tracking (evolution.trial.tracking, benchmarks.harness.tracking), read back with each
tracker's own reader (TensorBoard's EventAccumulator, MLflow's MlflowClient) and compared with
what log.csv and steps.csv say, computed here from the CSV rows."""

import csv
import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mlflow")
pytest.importorskip("tensorboard")

from mlflow.tracking import MlflowClient  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

from benchmarks import ablate  # noqa: E402
from evolution.trial import run as trial_cli
from evolution.trial.tracking import STATE, Destination  # noqa: E402
from evolution.trial.run import TrialConfig, run_trials  # noqa: E402
from test_optimizer_trials import Kill  # noqa: E402

TINY = dict(population=6, generations=8, checkpoint_every=2)


@pytest.fixture(autouse=True)
def _file_store(monkeypatch):
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")


def _expected(d: Path) -> dict:
    """Per generation of d/log.csv (and d/steps.csv): the figures as the tracker is to log them."""
    with open(d / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    out, best = {}, -np.inf
    for g in sorted({int(r["Generation"]) for r in rows}):
        mine = [r for r in rows if int(r["Generation"]) == g]
        distance = np.array([float(r["DistanceDifference"]) for r in mine])
        fitness = np.array([float(r["Fitness"]) for r in mine])
        best = max(best, distance.max())
        out[g] = {"distance/best_so_far": best, "fitness/mean": fitness.mean(), "fitness/max": fitness.max(),
                  "fitness/min": fitness.min(), "fitness/std": fitness.std(), "distance/mean": distance.mean(),
                  "distance/max": distance.max(), "falls": sum(int(r["Fell"]) for r in mine)}
    if (d / "steps.csv").exists():
        with open(d / "steps.csv", newline="") as f:
            for r in csv.DictReader(f):
                out[int(r["Generation"])] |= {"optimizer/coverage": float(r["Coverage"]),
                                              "optimizer/qd_score": float(r["QDScore"])}
    return out


def _tensorboard(logdir: Path) -> dict:
    events = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


def _mlflow(client, run_id: str, keys) -> dict:
    return {key: [(m.step, m.value) for m in client.get_metric_history(run_id, key)] for key in keys}


def _assert_logged(d: Path, tensorboard: dict, mlflow: dict):
    """Each tracker holds every generation once, with log.csv's values (TensorBoard: float32)."""
    expected = _expected(d)
    keys = set().union(*expected.values())
    assert set(tensorboard) == set(mlflow) == keys
    for key in keys:
        want = [(g, figs[key]) for g, figs in expected.items() if key in figs]
        assert [s for s, _ in mlflow[key]] == [s for s, _ in tensorboard[key]] == [g for g, _ in want]
        assert np.allclose([v for _, v in mlflow[key]], [v for _, v in want], rtol=1e-15, atol=0)
        assert np.allclose([v for _, v in tensorboard[key]], [v for _, v in want], rtol=1e-6, atol=1e-6)


def _run_id(d: Path, uri: str) -> str:
    import json

    return json.loads((d / STATE).read_text())["mlflow"][uri]


def test_a_killed_trial_resumes_its_runs_and_logs_each_generation_once(tmp_path):
    uri = (tmp_path / "mlruns").as_uri()
    dest = Destination(("tensorboard", "mlflow"), uri)
    config = TrialConfig.of(trial=1, **TINY)
    d = tmp_path / "t"
    # generation g ends with evaluation 6 + 2 g; the last checkpoint before the kill at 17 is
    # taken after generation 4, so generation 5 is logged beyond what it holds
    with pytest.raises(KeyboardInterrupt):
        run_trials([config], [d], observer=Kill(17), log=dest)
    first = _run_id(d, uri)
    client = MlflowClient(tracking_uri=uri)
    assert [s for s, _ in _mlflow(client, first, ["distance/best_so_far"])["distance/best_so_far"]] == [0, 1, 2, 3, 4, 5]
    assert client.get_run(first).info.status == "FAILED"
    run_trials([config], [d], log=dest)
    run_trials([config], [d], log=dest)   # finished: nothing more to log
    assert _run_id(d, uri) == first
    [experiment] = [e for e in client.search_experiments() if e.name == "trials"]
    assert [r.info.run_id for r in client.search_runs([experiment.experiment_id])] == [first]
    assert client.get_run(first).info.status == "FINISHED"
    assert client.get_run(first).data.params["arm"] == "scope-6x9"
    keys = set().union(*_expected(d).values())
    _assert_logged(d, _tensorboard(d / "tensorboard"), _mlflow(client, first, keys))


def test_map_elites_logs_its_coverage_and_qd_score(tmp_path):
    uri = (tmp_path / "mlruns").as_uri()
    config = TrialConfig.of(optimizer="map-elites", population=3, tournament=2, generations=1, checkpoint_every=1)
    d = tmp_path / "m"
    run_trials([config], [d])     # run without a tracker: logged from its files once finished
    assert not (d / "tensorboard").exists()
    run_trials([config], [d], log=Destination(("tensorboard", "mlflow"), uri))
    assert "optimizer/coverage" in set().union(*_expected(d).values())
    keys = set().union(*_expected(d).values())
    _assert_logged(d, _tensorboard(d / "tensorboard"), _mlflow(MlflowClient(tracking_uri=uri), _run_id(d, uri), keys))


def test_a_missing_tracker_library_fails_in_one_line_naming_the_extra(tmp_path, monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "mlflow" else real(name, *a))
    with pytest.raises(SystemExit) as stop:
        trial_cli.main(["--generations", "1", "--population", "6", "--out", str(tmp_path / "t"), "--log", "mlflow"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and len(err.splitlines()) == 1
    assert "--log mlflow: the mlflow package is not installed (pip install 'scope-hexapod[track]')" in err
    assert ablate.main(["--log", "mlflow", "--out", str(tmp_path / "s"), "--check"]) == 2
    assert "pip install 'scope-hexapod[track]'" in capsys.readouterr().err
    assert ablate.main(["--log", "neptune", "--out", str(tmp_path / "s"), "--check"]) == 2
    assert "--log: unknown tracker 'neptune'; choose tensorboard, mlflow" in capsys.readouterr().err
    (tmp_path / "study.toml").write_text('extends = "quick"\nlog = ["tensorbord"]\n')
    assert ablate.main(["--config", str(tmp_path / "study.toml"), "--out", str(tmp_path / "s"), "--check"]) == 2
    assert "study.toml:2: unknown tracker 'tensorbord'" in capsys.readouterr().err


def test_a_study_logs_its_trials_once_and_its_tables_figures_and_report(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)   # the default store, ./mlruns
    out = tmp_path / "study"
    (tmp_path / "s.toml").write_text('extends = "quick"\ntrials = 1\narms = ["scope-6x9", "first54"]\n'
                                     'log = ["tensorboard", "mlflow"]\n[settings]\ngenerations = 2\npopulation = 6\n')
    argv = ["--config", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "1"]
    assert ablate.main(argv) == 0
    assert ablate.main(argv) == 0     # a rerun: every trial found finished, nothing logged twice
    uri = (tmp_path / "mlruns").as_uri()
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("s")
    runs = {r.info.run_name: r for r in client.search_runs([experiment.experiment_id])}
    assert sorted(runs) == ["study s", "trials/first54/trial-0", "trials/scope-6x9/trial-0"]
    study = runs["study s"]
    assert study.info.run_id == _run_id(out, uri) and study.data.params["settings.generations"] == "2"
    artifacts = {a.path for a in client.list_artifacts(study.info.run_id)}
    assert {"results.csv", "stats.csv", "report.md", "curves.png", "study.toml"} <= artifacts
    for arm in ("scope-6x9", "first54"):
        d = out / "trials" / arm / "trial-0"
        run = runs[f"trials/{arm}/trial-0"]
        assert run.data.tags["mlflow.parentRunId"] == study.info.run_id and run.info.run_id == _run_id(d, uri)
        keys = set().union(*_expected(d).values())
        _assert_logged(d, _tensorboard(out / "tensorboard" / "trials" / arm / "trial-0"),
                       _mlflow(client, run.info.run_id, keys))
    board = EventAccumulator(str(out / "tensorboard" / "study"))
    board.Reload()
    assert {"curves.png"} <= set(board.Tags()["images"]) and "report.md/text_summary" in board.Tags()["tensors"]
    assert os.path.isdir(tmp_path / "mlruns")
