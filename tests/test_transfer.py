"""A trial run elsewhere (benchmarks.harness.transfer): what it sends back makes the owner's directory
the one the run made, and a run lost after a checkpoint resumes from the owner's copy to the
same files; what does not fit the owner's copy is refused."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.harness.transfer import Outbox, receive_checkpoint, receive_finished, snapshot
from evolution.trial.run import TrialConfig, TrialError, run_trials

# 6 + 2 x 2 evaluations; checkpoints after the population and after the first generation.
CONFIG = TrialConfig.of(population=6, generations=2, checkpoint_every=1)
TIMING = ("wall_seconds", "seconds_per_evaluation", "cpu_seconds_per_evaluation")


def run_elsewhere(files: dict, d: Path, config: TrialConfig = CONFIG) -> tuple[list, dict]:
    """Run the trial in d from a snapshot's files: the checkpoints it packs, in order, and the
    finished trial."""
    box, sent = Outbox(d, files), []

    def progress(n):   # between two of the trial's writes, as a Ray batch calls it
        packed = box.checkpoint()
        if packed is not None:
            sent.append(packed)

    run_trials([config], [d], progress=progress)
    return sent, box.finished()


@pytest.fixture(scope="module")
def remote(tmp_path_factory):
    """A whole run elsewhere, in its own directory, from an empty owner's snapshot."""
    d = tmp_path_factory.mktemp("remote") / "trial"
    sent, done = run_elsewhere(snapshot(CONFIG, d.parent / "no-owner-yet")["files"], d)
    return d, sent, done


def same_files(a: Path, b: Path) -> None:
    for name in ("log.csv", "best.npz", "manifest.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ours, theirs = (json.loads((d / "result.json").read_text()) for d in (a, b))
    assert {k: v for k, v in ours.items() if k not in TIMING} == {k: v for k, v in theirs.items() if k not in TIMING}
    assert not (a / "checkpoint.pt").exists()


def test_what_is_sent_back_makes_the_owners_directory_the_runs(remote, tmp_path):
    d, sent, done = remote
    owner = tmp_path / "owner"
    assert [receive_checkpoint(CONFIG, owner, packed) for packed in sent] == [6, 8]
    assert [packed["offset"] for packed in sent][0] == 0 and all(p["rows"] for p in sent)
    result = receive_finished(CONFIG, owner, done)
    assert result["evaluations"] == 10 and result["final_best"] == json.loads((d / "result.json").read_text())["final_best"]
    same_files(owner, d)


def test_a_run_lost_after_a_checkpoint_resumes_from_the_owners_copy(remote, tmp_path):
    d, sent, _ = remote
    owner = tmp_path / "owner"
    receive_checkpoint(CONFIG, owner, sent[0])          # then the run is lost
    (owner / "log.csv").write_bytes((owner / "log.csv").read_bytes() + b"a row after the checkpoint\n")
    again = snapshot(CONFIG, owner)
    assert again["done"] == 6 and set(again["files"]) == {"manifest.json", "checkpoint.pt", "best.npz", "log.csv"}
    assert again["files"]["log.csv"] == (d / "log.csv").read_bytes()[:len(again["files"]["log.csv"])]
    resent, done = run_elsewhere(again["files"], tmp_path / "again")
    assert [receive_checkpoint(CONFIG, owner, packed) for packed in resent] == [8]
    receive_finished(CONFIG, owner, done)
    same_files(owner, d)


def test_what_does_not_fit_the_owners_copy_is_refused(remote, tmp_path):
    _, sent, done = remote
    rows = sent[1]["rows"]
    last = rows.rindex(b",")
    changed = dict(sent[1], rows=rows[:last] + b";" + rows[last + 1:])   # a last row the checkpoint did not see
    short = dict(sent[0], rows=sent[0]["rows"][:-1])
    for n, (packed, reason) in enumerate([(changed, "is not the one checkpoint.pt saw"),
                                          (done, "continued from byte"),   # the second checkpoint's rows are missing
                                          (short, "the log lost rows")]):
        owner = tmp_path / f"owner-{n}"
        if packed is not short:
            receive_checkpoint(CONFIG, owner, sent[0])
        with pytest.raises(TrialError, match=reason):
            (receive_finished if packed is done else receive_checkpoint)(CONFIG, owner, packed)


def test_the_steps_log_travels_cut_to_what_the_checkpoint_counts(tmp_path):
    # MAP-Elites writes steps.csv: its step 0 ends with the 6 initial genomes, checkpointed with them
    config = TrialConfig.of(optimizer="map-elites", population=6, tournament=2, generations=2, checkpoint_every=1)
    sent, done = run_elsewhere({}, tmp_path / "remote", config)
    whole = (tmp_path / "remote" / "steps.csv").read_bytes()
    assert whole.count(b"\n") == 2 and all("steps.csv" in p["files"] for p in sent)
    owner = tmp_path / "owner"
    assert receive_checkpoint(config, owner, sent[0]) == 6     # then the run is lost
    assert (owner / "steps.csv").read_bytes() == whole
    (owner / "steps.csv").write_bytes(whole + b"1,0.5,1.0\n")   # a row after the checkpoint
    again = snapshot(config, owner)
    assert again["files"]["steps.csv"] == whole
    resent, done = run_elsewhere(again["files"], tmp_path / "again", config)
    for packed in resent:
        receive_checkpoint(config, owner, packed)
    receive_finished(config, owner, done)
    same_files(owner, tmp_path / "remote")
    assert (owner / "steps.csv").read_bytes() == whole
