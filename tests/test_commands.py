"""What the commands do by default: a trial shows its progress in a terminal, a benchmark writes
under runs/ (never over a tracked file unless asked), and an impossible size is one line."""
from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.validation import fidelity
from evolution.io import cli
from evolution.trial import run as trial


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_trial_shows_its_progress_in_a_terminal(tmp_path, monkeypatch, capsys):
    terminal = _Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    args = ["--generations", "1", "--population", "4", "--tournament", "2", "--out", str(tmp_path / "t")]
    assert trial.main(args) == 0
    shown = terminal.getvalue()
    assert "scope-6x9 trial 0" in shown and "6/6" in shown and "eval" in shown   # 4 + 2 x 1 evaluations
    assert "best distance" in capsys.readouterr().out


@pytest.mark.parametrize("evaluations", ["3", "-2"])
def test_trial_speed_refuses_too_few_evaluations_in_one_line(evaluations):
    run = subprocess.run([sys.executable, "-m", "benchmarks.speed.trial_speed", "--evaluations", evaluations],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and run.stderr.count("\n") == 1
    assert f"--evaluations {evaluations}: need at least 5" in run.stderr and "Traceback" not in run.stderr


def test_fidelity_writes_under_runs_not_over_docs(tmp_path, monkeypatch):
    """Without --report the report goes to RUNS/report.md; docs/fidelity.md only when asked."""
    monkeypatch.chdir(tmp_path)
    args = ["--seeds", "0", "--population", "5", "--arm", "scope", "--variant", "ours", "--runs", "runs/fidelity"]
    assert fidelity.main(args) == 0
    assert (tmp_path / "runs" / "fidelity" / "report.md").is_file()
    assert not (tmp_path / "docs").exists()


@pytest.mark.parametrize("command", [
    ["benchmarks.harness.study"],   # the study file's reference page
    ["benchmarks.ablate", "--preset", "robots", "--check"],
    ["benchmarks.analysis.findings", "docs/results/robots/stats.csv", "--generations", "1000"],
    ["evolution.trial", "--check", "--out", "{tmp}"],
    # its progress lines are printed where its errors are caught
    ["benchmarks.validation.fidelity", "--seeds", "0", "--population", "5", "--variant", "ours", "--runs", "{tmp}"],
])
def test_output_cut_short_by_its_reader_ends_quietly(command, tmp_path):
    """`command | head`: the reader closes the pipe before the command writes; the command stops
    with a closed pipe's status (141, as if killed by SIGPIPE) and says nothing, no traceback."""
    root = Path(__file__).resolve().parents[1]
    command = [word.format(tmp=tmp_path / "runs") for word in command]
    process = subprocess.Popen([sys.executable, "-m", *command], cwd=root, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    process.stdout.close()
    err = process.stderr.read()
    assert process.wait(timeout=120) == cli.BROKEN_PIPE_STATUS == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err and "Exception ignored" not in err, err
