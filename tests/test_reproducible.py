"""A trial's bits do not depend on its batch nor on the CPU's kernels.

Other x86-64 CPUs are imitated on this one: torch's kernels by ATEN_CPU_CAPABILITY (default,
avx2, avx512, whichever this CPU offers), MKL's by MKL_CBWR, numpy's by NPY_DISABLE_CPU_FEATURES.
Each setting runs in a fresh process, so the kernels are chosen anew.
"""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.harness.machine import cpu_features
from dynamics.state import SOLVER_REVISION

ROOT = Path(__file__).resolve().parents[1]
ARMS = ("scope-6x9", "scope-3x18-p50", "scope-6x18-dense", "scope-2x27-p90-dense", "first54", "sum", "current")


def capabilities() -> list:
    """The torch CPU capabilities this CPU can run (torch needs AVX2 with FMA, or AVX-512)."""
    flags = cpu_features()
    offered = ["default"]
    if {"avx2", "fma"} <= flags:
        offered.append("avx2")
    if {"avx512f", "avx512bw", "avx512vl", "avx512dq"} <= flags:
        offered.append("avx512")
    return offered


def _numpy_without_avx2() -> str:
    """NPY_DISABLE_CPU_FEATURES for numpy's baseline kernels (numpy >= 2.4 names feature groups;
    an unknown name is ignored, so the older names are given where the groups do not exist)."""
    import numpy as np

    groups = "X86_V3" in np._core._multiarray_umath.__cpu_features__
    return "X86_V3 X86_V4" if groups else "AVX2 FMA3 AVX512F AVX512CD AVX512_SKX"


# Kernel settings that imitate other CPUs, each run in its own process. Not imitated: glibc's
# libm without FMA (GLIBC_TUNABLES=glibc.cpu.hwcaps=-FMA,-AVX2), whose sin, cos and exp give
# other bits; the README states that limit.
SETTINGS = [{"ATEN_CPU_CAPABILITY": c} for c in capabilities()] + [
    {"MKL_CBWR": "COMPATIBLE"},
    {"NPY_DISABLE_CPU_FEATURES": _numpy_without_avx2()},
    {"OPENBLAS_CORETYPE": "Prescott"},   # numpy's and scipy's OpenBLAS on its generic x86-64 kernels
]

_POLICY_DIGESTS = """
import hashlib, json, torch
from scope.arms import build_policy
def digest(t):
    return hashlib.sha256(t.numpy().tobytes()).hexdigest()
out = {}
for arm in %r:
    policy = build_policy(arm, 6, 3, 50, "row")
    generator = torch.Generator().manual_seed(7)
    genomes = torch.rand(30, policy.genome_size, generator=generator, dtype=torch.float64) * 2 - 1
    history = torch.randn(30, 6, 450, generator=generator, dtype=torch.float64)
    alone = torch.cat([policy(history[i:i + 1], genomes[i:i + 1]) for i in range(30)])
    batched = {b: digest(torch.cat([policy(history[i:i + b], genomes[i:i + b]) for i in range(0, 30, b)]))
               for b in (3, 10, 15, 30)}
    out[arm] = {"alone": digest(alone), "batches differing": [b for b, d in batched.items() if d != digest(alone)]}
print(json.dumps(out))
""" % (ARMS,)

_TRIAL_DIGESTS = """
import hashlib, json, sys, tempfile
from pathlib import Path
from evolution.trial import TrialConfig, run_trials
out = {}
with tempfile.TemporaryDirectory() as tmp:
    for arm in %r:
        dirs = [Path(tmp) / arm / str(k) for k in (3, 4)]
        run_trials([TrialConfig.of(arm=arm, trial=k, sensor_noise=0.035, population=6, generations=2,
                                checkpoint_every=1) for k in (3, 4)], dirs)
        out[arm] = [hashlib.sha256((d / "log.csv").read_bytes()).hexdigest() for d in dirs]
print(json.dumps(out))
""" % (("scope-6x9", "scope-3x18-p50", "scope-6x18-dense", "sum"),)


def _run(script: str, setting: dict) -> dict:
    env = {**os.environ, **setting, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{setting}: {done.stderr[-2000:]}"
    return json.loads(done.stdout.splitlines()[-1])


def test_a_robots_policy_is_the_same_bits_alone_in_any_batch_and_under_every_kernel_setting():
    results = {json.dumps(s): _run(_POLICY_DIGESTS, s) for s in SETTINGS}
    for setting, digests in results.items():
        for arm, found in digests.items():
            assert found["batches differing"] == [], f"{arm} under {setting}: these batches differ from alone"
    first_setting, first = next(iter(results.items()))
    for setting, digests in results.items():
        assert {a: d["alone"] for a, d in digests.items()} == {a: d["alone"] for a, d in first.items()}, \
            f"under {setting} the policy's outputs differ from those under {first_setting}"


@pytest.mark.slow
def test_a_trial_log_is_the_same_bytes_under_every_kernel_setting():
    """Four arms, each a lockstep batch of two trials with sensor noise, two generations: the
    logs' bytes under each setting equal those under the first."""
    results = {json.dumps(s): _run(_TRIAL_DIGESTS, s) for s in SETTINGS}
    first_setting, first = next(iter(results.items()))
    for setting, digests in results.items():
        assert digests == first, f"trial logs under {setting} differ from those under {first_setting}"


def _results(path: Path, rows: list) -> Path:
    header = "setting,arm,sensor_noise,trial,final_best\n"
    path.write_text(header + "".join(f"{s},{a},0.0,{t},{d!r}\n" for s, a, t, d in rows))
    return path


def test_the_rerun_check_tells_identical_from_agreeing_from_differing(tmp_path):
    from benchmarks.analysis.reproduce import compare_results, format_comparison

    rng = np.random.default_rng(0)
    published = [("noise=0", arm, t, float(d)) for arm in ("a", "b") for t, d in enumerate(rng.lognormal(1.5, 0.3, 20))]
    theirs = _results(tmp_path / "published.csv", published)
    same = _results(tmp_path / "same.csv", published[:5] + published[20:23])      # a partial rerun
    rows = compare_results(same, theirs)
    assert [(r["arm"], r["trials"], r["identical"], r["verdict"]) for r in rows] == [("a", 5, 5, "identical"),
                                                                                      ("b", 3, 3, "identical")]
    assert format_comparison(rows).endswith("bit for bit")
    redrawn = [(s, a, t, float(d)) for (s, a, t, _), d in zip(published, rng.lognormal(1.5, 0.3, 40))]
    rows = compare_results(_results(tmp_path / "redrawn.csv", redrawn), theirs)
    assert [r["verdict"] for r in rows] == ["agree", "agree"]      # new draws of the same distribution
    shifted = [(s, a, t, d * (2.0 if a == "b" else 1.0)) for s, a, t, d in published]
    rows = compare_results(_results(tmp_path / "shifted.csv", shifted), theirs)
    assert [r["verdict"] for r in rows] == ["identical", "differ"] and rows[1]["p_holm"] < 1e-6
    assert "DIFFERS" in format_comparison(rows)


def test_a_table_that_names_the_protocol_matches_the_published_one_that_called_it_preset(tmp_path):
    """results.csv's column `protocol` was `preset` when the medium study was published: a rerun's
    table, written with today's name, still meets the published cells, matched on its value."""
    from benchmarks.analysis.tables import RESULT_COLUMNS
    from benchmarks.analysis.reproduce import compare_results

    published = ROOT / "docs" / "results" / "medium" / "results.csv"
    header, body = published.read_text().split("\n", 1)
    assert "protocol" in RESULT_COLUMNS and "preset" not in RESULT_COLUMNS and ",preset," in f",{header},"
    renamed = tmp_path / "results.csv"
    renamed.write_text(",".join("protocol" if c == "preset" else c for c in header.split(",")) + "\n" + body)
    rows = compare_results(renamed, published)
    assert len(rows) == 18 and all(r["verdict"] == "identical" and r["trials"] == 30 for r in rows)
    other = tmp_path / "paper.csv"   # the same trials under the other protocol are other cells
    other.write_text(renamed.read_text().replace(",reference,", ",paper,"))
    assert compare_results(other, published) == []


def _published_revision(study: str) -> int:
    """The solver revision a published study ran on, as its manifest records it."""
    manifest = json.loads((ROOT / "docs" / "results" / study / "manifest.json").read_text())
    return int(manifest["solver_revision"])


@pytest.mark.slow
@pytest.mark.skipif(_published_revision("optimizers") != SOLVER_REVISION,
                    reason="docs/results/optimizers ran on another solver revision: rerun and republish it")
def test_published_baseline_trials_rerun_bit_for_bit(tmp_path):
    """Two SSGA trials of the published optimizers study's first54 arm, rerun here (--records
    none: nothing restored from its records), end as published, and --check says so."""
    out = tmp_path / "rerun"
    command = [sys.executable, "-m", "benchmarks.ablate", "--preset", "optimizers", "--records", "none",
               "--arms", "first54", "--optimizer", "ssga", "--trials", "2", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    ran = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=2400)
    assert ran.returncode == 0, ran.stderr[-2000:]
    assert "restored" not in ran.stdout, ran.stdout[-2000:]
    checked = subprocess.run(command + ["--check"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert checked.returncode == 0, checked.stderr[-2000:]
    assert "2 of   2 trials identical" in checked.stdout and "bit for bit" in checked.stdout


def test_the_readme_states_what_reproduces_where_as_the_reports_do():
    from benchmarks.analysis.reproduce import STATEMENT

    block = re.search(r"<!-- reproduction: start -->\n(.*?)\n<!-- reproduction: end -->",
                      (ROOT / "README.md").read_text(), re.S)
    assert block and block[1] == STATEMENT
