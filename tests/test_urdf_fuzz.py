"""Issue 13: every mutant URDF is refused with a URDFError naming its file, or loads a model that
passes the physics checks; nothing else escapes (benchmarks/urdf_fuzz.py runs 2,000+)."""
from benchmarks.urdf_fuzz import COLUMNS, format_table, run


def test_three_hundred_mutants_are_refused_clearly_or_load_valid(tmp_path):
    result = run(300, seed=1, folder=tmp_path)
    table = result["table"]
    total = {c: sum(counts[c] for counts in table.values()) for c in COLUMNS}
    assert result["failures"] == [], format_table(table) + "\n" + "\n".join(result["failures"][:10])
    assert total["refused clearly"] + total["accepted valid"] == 300
    # Neither outcome is vacuous: both happen, for several kinds of change.
    assert total["refused clearly"] > 100 and total["accepted valid"] > 30
    assert len(table) >= 8
