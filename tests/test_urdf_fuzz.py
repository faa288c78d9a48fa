"""Every mutant URDF is refused with a URDFError naming its file, or loads a model that
passes the physics checks; nothing else escapes (benchmarks/validation/urdf_fuzz.py runs 2,000+)."""
import pytest

from benchmarks.validation.urdf_fuzz import COLUMNS, HOSTILE_KINDS, format_table, run


@pytest.mark.slow
def test_three_hundred_mutants_are_refused_clearly_or_load_valid(tmp_path):
    result = run(300, seed=1, folder=tmp_path)
    table = result["table"]
    total = {c: sum(counts[c] for counts in table.values()) for c in COLUMNS}
    assert result["failures"] == [], format_table(table) + "\n" + "\n".join(result["failures"][:10])
    assert total["refused clearly"] + total["accepted valid"] == 300
    # Neither outcome is vacuous: both happen, for several kinds of change.
    assert total["refused clearly"] > 100 and total["accepted valid"] > 30
    assert len(table) >= 8


def test_hostile_families_are_refused_clearly_or_load_read_one_way(tmp_path):
    """Many attributes, huge magnitudes, non-ASCII numbers, encodings, literal whitespace, XML
    bounds and FIFOs: each refused with a URDFError naming its file, or loaded valid with
    Pinocchio's masses and joint placements those the screen read; none takes 10 s."""
    result = run(140, seed=2, folder=tmp_path, kinds=HOSTILE_KINDS)
    table = result["table"]
    assert result["failures"] == [], format_table(table) + "\n" + "\n".join(result["failures"][:10])
    assert set(table) == set(HOSTILE_KINDS)
    assert all(table[kind]["refused clearly"] > 0 for kind in HOSTILE_KINDS if kind != "whitespace")
    # At or within their bounds the same families load: the bounds refuse no real robot.
    assert all(table[kind]["accepted valid"] > 0 for kind in ("many-attributes", "magnitude", "encoding",
                                                              "whitespace", "xml-bounds"))
