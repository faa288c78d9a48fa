"""benchmarks.validation.fidelity: the Webots conversions, the authors' generation 0, a small run end to end."""
import contextlib
import io
import shutil

import numpy as np
import pytest

from benchmarks.analysis import authors
from benchmarks.validation import fidelity, variants
from dynamics import MANTIS_URDF


def test_ode_spring_of_the_authors_world():
    # ODE manual: k = ERP / (h CFM), c = (1 - ERP) / CFM. With h = 32 ms and CFM = 1e-5:
    assert variants.ode_spring(0.62, 1e-5, 0.032) == pytest.approx((1.9375e6, 3.8e4))
    assert variants.ode_spring(0.2, 1e-5, 0.032) == pytest.approx((6.25e5, 8.0e4))
    contact = variants.VARIANTS["webots-contact"].contact
    assert (contact.stiffness, contact.damping) == pytest.approx((6.25e5, 8.0e4))
    assert contact.friction == 12.0


def test_authors_generation0_agrees_with_their_500_runs():
    """Generation 0 of the 10 shipped logs per arm (100 random genomes each), as fidelity reads
    it, against the authors' own figures over their 500 runs per arm (mean-curves.csv, generation
    0): the mean distance and the mean of each run's best lie within 3 standard errors of the 10
    runs (measured: within 1)."""
    curves = authors.mean_curves(authors.MEAN_CURVES)
    for arm in ("scope", "baseline"):
        sample = fidelity.authors_sample(arm)
        row = sample.row()
        assert row["runs"] == 10 and row["n"] == 1000
        assert all(d.size == 100 for d in sample.distances)
        means, bests = (np.array([f(d) for d in sample.distances]) for f in (np.mean, np.max))
        for ours, per_run, theirs in ((row["mean"], means, curves[f"{arm}_mean_generation_average"][0]),
                                      (row["best"], bests, curves[f"{arm}_mean_best_so_far"][0])):
            assert ours == pytest.approx(per_run.mean(), rel=1e-12)
            assert abs(ours - theirs) < 3 * per_run.std(ddof=1) / np.sqrt(per_run.size), (arm, ours, theirs)


SMALL = ["--quick", "--population", "5", "--contact", "stiffness=3e5", "--workers", "1"]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """(folder holding runs/ and fidelity.md, stdout) of one small run: the 'ours' and a custom variant,
    and a --before-robot with the Mantis's bytes (whose trial is the 'ours' one)."""
    tmp = tmp_path_factory.mktemp("fidelity")
    before = tmp / "before.urdf"     # the same robot in another file: its finished trial is reused
    before.write_bytes(MANTIS_URDF.read_bytes())
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert fidelity.main(SMALL + ["--before-robot", str(before), "--runs", str(tmp / "runs"),
                                      "--report", str(tmp / "fidelity.md")]) == 0
    return tmp, out.getvalue()


def test_small_run_writes_the_report(small_run):
    tmp_path, out = small_run
    assert "2 trial(s) ran in 2 batch(es)" in out   # the before-robot's trial is the 'ours' one, run once
    text = (tmp_path / "fidelity.md").read_text()
    assert "python -m benchmarks.validation.fidelity --quick --population 5 --contact stiffness=3e5" in text
    rows = [line for line in text.splitlines() if line.startswith("| ours, ")]
    assert len(rows) == 2 and "ours, custom" in rows[1] and "stiffness=3e+05" in text
    first = next(line for line in text.splitlines() if line.startswith("| before: ours, ours,"))
    assert first.split("|")[2:] == rows[0].split("|")[2:]   # before (same robot): the same numbers
    log = next((tmp_path / "runs").glob("custom-*/scope-6x9/population5-seed0/log.csv"))
    assert log.read_text().count("\n") == 6          # header + 5 evaluations
    # The custom variant's parameters reached the simulator: another physics, other distances.
    ours = [float(r.split("|")[5]) for r in rows]   # the mean distance
    assert np.isfinite(ours).all() and ours[0] != ours[1]


def _stamps(runs):
    """Every trial file under runs (the directory lock aside) -> its mtime in ns."""
    return {f: f.stat().st_mtime_ns for f in runs.rglob("*") if f.is_file() and not f.name.startswith(".")}


def test_a_second_run_reruns_nothing_and_a_diverged_trial_stays_diverged(small_run, tmp_path, capsys):
    runs, report = tmp_path / "runs", tmp_path / "fidelity.md"
    shutil.copytree(small_run[0] / "runs", runs)
    args = SMALL + ["--before-robot", str(small_run[0] / "before.urdf"), "--runs", str(runs), "--report", str(report)]
    stamps = _stamps(runs)
    assert fidelity.main(args) == 0
    out = capsys.readouterr().out
    assert "skipped 2 finished trial(s)" in out and "ran in" not in out and _stamps(runs) == stamps
    first = report.read_text()
    assert first.split("\n", 3)[3] == (small_run[0] / "fidelity.md").read_text().split("\n", 3)[3]  # the same rows
    # The custom trial as one that diverged in its fourth evaluation leaves it: no result, 3 rows, a marker.
    custom = next(runs.glob("custom-*/scope-6x9/population5-seed0"))
    (custom / "result.json").unlink()
    log = custom / "log.csv"
    log.write_text("".join(log.read_text().splitlines(keepends=True)[:4]))
    (custom / fidelity.DIVERGED).write_text("robot 0 diverged: non-finite state; joints running away")
    stamps = _stamps(runs)
    assert fidelity.main(args) == 0
    assert "ran in" not in capsys.readouterr().out and _stamps(runs) == stamps   # not rerun
    text = report.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| ours, custom,"))
    assert "[1 diverged] | 1 | 3 |" in row                                  # the 3 evaluations it finished
    assert "seed 0: robot 0 diverged: non-finite state, after 3 of 5 evaluations" in text


def test_mark_diverged_keeps_the_reason_and_raises_any_other_failure(tmp_path):
    from benchmarks.harness.study import Trial
    from dynamics import SimulationDiverged
    from evolution.trial.config import TrialConfig
    from evolution.trial.directory import TrialError
    tasks = [Trial(TrialConfig.of(seed=s), tmp_path / f"seed{s}", "") for s in range(3)]
    for task in tasks:
        task.out.mkdir()
    reason = "robot 0 diverged: non-finite state; base force held"
    with pytest.raises(TrialError, match="seed2: refused"):
        fidelity.mark_diverged(tasks, [SimulationDiverged(reason), {"final_best": 1.0}, TrialError("seed2: refused")])
    assert (tasks[0].out / fidelity.DIVERGED).read_text() == reason   # written before the failure is raised
    assert not any((t.out / fidelity.DIVERGED).exists() for t in tasks[1:])


@pytest.mark.parametrize("args, message", [
    (["--seeds", "-1"], "--seeds [-1]: need at most 1,000 distinct integers in [0, 4,294,967,295]"),
    (["--quick", "--seeds", "-1"], "--seeds [-1]: need at most 1,000 distinct integers"),   # --quick kept them
    (["--population", "3"], "--population 3: need 5 (the tournament size) to 100,000"),
    (["--quick", "--population", "0"], "--population 0: need 5"),
    (["--contact", "stiffnes=1"], "--contact 'stiffnes=1': expected NAME=VALUE"),
    (["--servo", "velocity_gain=x"], "--servo 'velocity_gain=x': 'x' is not a number"),
    (["--contact", "damping=-1"], "contact damping must be finite and >= 0"),
    (["--robot", "/nonexistent.urdf"], "--robot /nonexistent.urdf: no such file"),
    (["--substep", "0"], "--substep [0.0]: need positive seconds"),
    (["--workers", "0"], "--workers 0: need 1 to 4,096"),
])
def test_bad_input_is_one_line(args, message, capsys):
    assert fidelity.main(args) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
