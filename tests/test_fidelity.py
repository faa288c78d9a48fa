"""benchmarks.validation.fidelity: the Webots conversions, the authors' generation 0, a small run end to end."""
import numpy as np
import pytest

from benchmarks.validation import fidelity, reference
from dynamics import MANTIS_URDF


def test_ode_spring_of_the_authors_world():
    # ODE manual: k = ERP / (h CFM), c = (1 - ERP) / CFM. With h = 32 ms and CFM = 1e-5:
    assert fidelity.ode_spring(0.62, 1e-5, 0.032) == pytest.approx((1.9375e6, 3.8e4))
    assert fidelity.ode_spring(0.2, 1e-5, 0.032) == pytest.approx((6.25e5, 8.0e4))
    contact = fidelity.VARIANTS["webots-contact"].contact
    assert (contact.stiffness, contact.damping) == pytest.approx((6.25e5, 8.0e4))
    assert contact.friction == 12.0


def test_authors_generation0_agrees_with_their_500_runs():
    """Generation 0 of the 10 shipped logs per arm (100 random genomes each), as fidelity reads
    it, against the authors' own figures over their 500 runs per arm (mean-curves.csv, generation
    0): the mean distance and the mean of each run's best lie within 3 standard errors of the 10
    runs (measured: within 1)."""
    curves = reference.mean_curves(reference.MEAN_CURVES)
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


def test_small_run_writes_the_report(tmp_path, capsys):
    report = tmp_path / "fidelity.md"
    before = tmp_path / "before.urdf"     # the same robot in another file: its finished trial is reused
    before.write_bytes(MANTIS_URDF.read_bytes())
    args = ["--quick", "--population", "5", "--runs", str(tmp_path / "runs"), "--report", str(report),
            "--contact", "stiffness=3e5", "--before-robot", str(before)]
    assert fidelity.main(args) == 0
    text = report.read_text()
    assert "python -m benchmarks.validation.fidelity --quick --population 5" in text
    rows = [line for line in text.splitlines() if line.startswith("| ours, ")]
    assert len(rows) == 2 and "ours, custom" in rows[1] and "stiffness=3e+05" in text
    first = next(line for line in text.splitlines() if line.startswith("| before: ours, ours,"))
    assert first.split("|")[2:] == rows[0].split("|")[2:]   # before (same robot): the same numbers
    log = next((tmp_path / "runs").glob("custom-*/scope-6x9/population5-seed0/log.csv"))
    assert log.read_text().count("\n") == 6          # header + 5 evaluations
    # The custom variant's parameters reached the simulator: another physics, other distances.
    ours = [float(r.split("|")[5]) for r in rows]   # the mean distance
    assert np.isfinite(ours).all() and ours[0] != ours[1]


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
])
def test_bad_input_is_one_line(args, message, capsys):
    assert fidelity.main(args) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
