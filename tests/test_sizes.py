"""Product modules of at most MODULE_LINES lines and functions of at most FUNCTION_LINES, so
that each module holds one concept and each function reads at one sitting.

PACKAGES names the packages held to it: benchmarks/. scope/, dynamics/ and evolution/ are held
to the same limits by tests/test_array_world.py; adding them here holds the whole product in
one place.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("benchmarks",)
MODULE_LINES, FUNCTION_LINES = 450, 80


def too_long(path: Path, source: str | None = None) -> list[str]:
    """'file: N lines' and 'file:line name: N lines' for the module and each function (methods
    and nested functions included, decorators counted) above the limits."""
    source = path.read_text() if source is None else source
    where = path.relative_to(ROOT).as_posix()
    found = []
    lines = len(source.splitlines())
    if lines > MODULE_LINES:
        found.append(f"{where}: {lines} lines (at most {MODULE_LINES})")
    for node in ast.walk(ast.parse(source, filename=str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            start = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            length = node.end_lineno - start + 1
            if length > FUNCTION_LINES:
                found.append(f"{where}:{start} {node.name}: {length} lines (at most {FUNCTION_LINES})")
    return found


def test_modules_and_functions_are_within_the_limits():
    found = [line for package in PACKAGES for path in sorted((ROOT / package).rglob("*.py"))
             for line in too_long(path)]
    assert not found, "\n".join(found)


@pytest.mark.parametrize("source, caught", [
    ("x = 1\n" * (MODULE_LINES + 1), f"{MODULE_LINES + 1} lines"),
    ("def f():\n" + "    x = 1\n" * FUNCTION_LINES, f"f: {FUNCTION_LINES + 1} lines"),
    ("class A:\n    @property\n    def g(self):\n" + "        x = 1\n" * (FUNCTION_LINES - 1),
     f"g: {FUNCTION_LINES + 1} lines"),
])
def test_the_scan_catches_a_long_module_and_a_long_function(source, caught):
    found = too_long(ROOT / "benchmarks" / "_sizes_example.py", source)
    assert any(caught in line for line in found), found


def test_a_function_at_the_limit_passes():
    assert not too_long(ROOT / "benchmarks" / "_sizes_example.py", "def f():\n" + "    x = 1\n" * (FUNCTION_LINES - 1))
