"""The trial log, in the authors' format, and the figures read from it.

One owner for the format: its columns, the text of a row, the reader, and best-so-far. Our
trials write it (evolution.trial); the authors' Webots logs (benchmarks.analysis.authors) are read with
it. Distances are written with repr(), so a row reads back as exactly the number written.
Our trials add a last column, Fell (1 where the robot fell during the evaluation, else 0:
docs/method.md, section 5); a log without it (the authors', or ours begun before it was
written) reads as one whose falls are unknown. A trial that rights a fallen robot (on_fall
"right") adds Reset after it: 1 where the robot was righted after the evaluation; a log
without it is one of a robot that was never reset.

An optimizer with figures of its own per step (evolution.optimizers: step_figures, e.g.
MAP-Elites' archive coverage and QD score) also gets the steps log, steps.csv: one row per
optimizer step (the log's Generation), its figures as of the end of that step.
"""
from __future__ import annotations

import csv
import gzip
import io
import math
from pathlib import Path

import numpy as np

from dynamics.urdf import NUMBER

from ..io.files import read_regular

__all__ = ["COLUMNS", "FELL", "RESET", "HEADER", "ROW_BYTES", "header", "resets", "log_bytes", "format_row",
           "read_table", "read_log", "log_columns", "falls", "best_so_far", "best_so_far_by_budget", "final_best",
           "offspring_mean", "step_header", "format_step_row", "read_steps"]

# A log of the largest run evolution.io.bounds allows (1,000,000 generations, 2 rows each) is
# about 130 MB; the longest of the authors' shipped logs is 0.7 MB.
TABLE_BYTES = 256 * 2**20
COLUMNS = ("Generation", "Individual", "DistanceDifference", "StabilityRatio", "Fitness")   # the authors'
FELL = "Fell"
HEADER = ",".join((*COLUMNS, FELL)) + "\n"
RESET = "Reset"
# The longest row format_row writes: generation and slot of at most 7 digits each (evolution.io.bounds:
# 1,000,000 generations, a population of 100,000), three floats in repr (at most 24 characters,
# as "-2.2250738585072014e-308"), the Fell and Reset flags, six commas and the newline.
ROW_BYTES = 2 * 7 + 3 * 24 + 2 + 6 + 1


def header(resets: bool = False) -> str:
    """The log's header line: with the Reset column where the trial rights fallen robots."""
    return HEADER if not resets else ",".join((*COLUMNS, FELL, RESET)) + "\n"


def log_bytes(evaluations: int) -> int:
    """The most bytes our log of `evaluations` rows holds, its header included."""
    return len(header(True)) + int(evaluations) * ROW_BYTES


def format_row(generation: int, individual: int, distance: float, ratio: float, fitness: float,
               fell: bool | None = None, reset: bool | None = None) -> str:
    """One evaluation: generation, 1-based population slot, distance (m), stability ratio, fitness
    and, unless None (a log without the column), whether the robot fell and whether it was
    righted after the evaluation."""
    row = f"{int(generation)},{int(individual)},{float(distance)!r},{float(ratio)!r},{float(fitness)!r}"
    row += "" if fell is None else f",{int(bool(fell))}"
    return row + ("" if reset is None else f",{int(bool(reset))}") + "\n"


def _number(text: str) -> str:
    """text once it is a number of the one grammar (dynamics.urdf.NUMBER: ASCII digits, no '_')."""
    if not NUMBER.fullmatch(text):
        raise ValueError(f"{text!r} is not a number")
    return text


def integer(text: str) -> int:
    """A whole number of the one grammar ('0_0', '٠' and '1.0' are not)."""
    return int(_number(text))


def finite(text: str) -> float:
    value = float(_number(text))
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not a finite number")
    return value


def read_table(path, columns: dict, whole: bool = False, optional: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read CSV `path` (or `path.gz`) into a structured array of `columns` (name -> (parser, dtype)).

    The header must name every column (others are ignored); each row must have as many
    fields as the header. Columns of `optional` (alike) are read where the header names them.
    Errors name the file and line. Returns (table, line numbers).
    A dtype of None means text, sized to the longest value. With `whole`, a file whose last
    line lacks its newline (a write cut short) is an error.
    """
    path = Path(path)
    data = read_regular(path, TABLE_BYTES)   # a pipe or device is refused, not waited on
    if path.suffix == ".gz":
        with gzip.GzipFile(fileobj=io.BytesIO(data)) as f:
            data = f.read(TABLE_BYTES + 1)
        if len(data) > TABLE_BYTES:
            raise ValueError(f"{path}: more than {TABLE_BYTES:,} bytes uncompressed, the limit for a table")
    text = data.decode()
    if whole and text and not text.endswith("\n"):
        raise ValueError(f"{path}: the last line is incomplete (no newline): a write was cut short")
    reader = csv.reader(text.splitlines())
    header = [h.strip() for h in next(reader, [])]
    missing = [name for name in columns if name not in header]
    if missing:
        raise ValueError(f"{path}:1: header {header} lacks column(s) {missing}")
    columns = columns | {name: kind for name, kind in (optional or {}).items() if name in header}
    fields = [(name, header.index(name), parse) for name, (parse, _) in columns.items()]
    rows, lines = [], []
    for row in reader:
        if len(row) != len(header):
            raise ValueError(f"{path}:{reader.line_num}: expected {len(header)} fields, got {len(row)}")
        values = []
        for name, i, parse in fields:
            try:
                values.append(parse(row[i].strip()))
            except ValueError as e:
                raise ValueError(f"{path}:{reader.line_num}: column {name}: {e}") from None
        rows.append(tuple(values))
        lines.append(reader.line_num)
    if not rows:
        raise ValueError(f"{path}: no data rows")
    dtype = [(name, dt or f"U{max(len(r[k]) for r in rows)}") for k, (name, (_, dt)) in enumerate(columns.items())]
    return np.array(rows, dtype=dtype), np.array(lines)


def _check_generations(path, generation: np.ndarray, lines: np.ndarray) -> None:
    """Generations must run 0, 1, 2, ... in order, none missing, so that arrays index them."""
    steps = np.diff(generation, prepend=-1)
    bad = np.flatnonzero((steps != 0) & (steps != 1))
    if bad.size or generation[0] != 0:
        i = bad[0] if bad.size else 0
        prev = generation[i - 1] if i else "the header"
        raise ValueError(
            f"{path}:{lines[i]}: generation {generation[i]} follows {prev}; "
            "expected generations 0, 1, 2, ... in order"
        )


def read_log(path) -> np.ndarray:
    """One raw log, `Generation,Individual,DistanceDifference,StabilityRatio,Fitness`.

    Returns a structured array with those fields (Generation and Individual int, the rest
    float) and Fell (0 or 1) where the log has it. Generation 0 holds the initial evaluations
    (100 in the authors' runs), each later generation the children (2). Raises ValueError
    naming file and line on malformed input.
    """
    columns = {name: (integer, np.int64) for name in COLUMNS[:2]}
    columns.update({name: (finite, np.float64) for name in COLUMNS[2:]})
    log, lines = read_table(path, columns, whole=True, optional={FELL: (_flag, np.int8), RESET: (_flag, np.int8)})
    _check_generations(path, log["Generation"], lines)
    return log


def _flag(text: str) -> int:
    if text not in ("0", "1"):
        raise ValueError(f"{text!r} is not 0 or 1")
    return int(text)


def read_text(path) -> str:
    """A log's whole text (a pipe or device refused, not waited on; at most TABLE_BYTES)."""
    return read_regular(Path(path), TABLE_BYTES).decode()


def log_columns(path) -> list[str]:
    """The column names of a log's header line."""
    first = read_text(path).partition("\n")[0]
    return [name.strip() for name in next(csv.reader([first]), [])]


def falls(log: np.ndarray) -> int | None:
    """How many evaluations of `log` fell; None where the log does not record falls."""
    return int(log[FELL].sum()) if FELL in (log.dtype.names or ()) else None


def resets(log: np.ndarray) -> int:
    """How many times the robot of `log` was righted (0 where the log has no Reset column)."""
    return int(log[RESET].sum()) if RESET in (log.dtype.names or ()) else 0


def _generation_starts(log: np.ndarray) -> np.ndarray:
    """Index of each generation's first row (read_log guarantees 0, 1, 2, ... in order)."""
    return np.flatnonzero(np.diff(log["Generation"], prepend=-1))


def best_so_far(log: np.ndarray) -> np.ndarray:
    """Per generation 0..G, the best DistanceDifference seen so far (the paper's statistic)."""
    starts = _generation_starts(log)
    return np.maximum.accumulate(np.maximum.reduceat(log["DistanceDifference"], starts))


def best_so_far_by_budget(log: np.ndarray, population: int) -> np.ndarray:
    """Per SSGA generation g = 0..G of budget, the best DistanceDifference of the first
    population + 2 g evaluations: one axis for every optimizer, whatever its own step (a CMA-ES
    generation is 4 + 3 ln n evaluations). For an SSGA log this is `best_so_far`."""
    spent = population + 2 * np.arange((log.size - population) // 2 + 1)
    if log.size < population or spent[-1] != log.size:
        raise ValueError(f"a log of {log.size} evaluations is not population {population} + 2 per generation")
    return np.maximum.accumulate(log["DistanceDifference"])[spent - 1]


def final_best(log: np.ndarray) -> float:
    """The best DistanceDifference of the whole run: best_so_far at the last generation."""
    return float(best_so_far(log)[-1])


def offspring_mean(log: np.ndarray) -> np.ndarray:
    """Per generation 0..G, the mean DistanceDifference of that generation's evaluations."""
    starts = _generation_starts(log)
    counts = np.diff(starts, append=log.size)
    return np.add.reduceat(log["DistanceDifference"], starts) / counts


# --- the steps log (steps.csv) ---------------------------------------------------------------
# Column names of the optimizers' step figures (evolution.optimizers: step_figures); a figure
# not named here is its own column name.
STEP_COLUMNS = {"coverage": "Coverage", "qd_score": "QDScore"}


def step_header(figures) -> str:
    """The steps log's header line for figures named `figures` (in order)."""
    return ",".join(("Generation", *(STEP_COLUMNS.get(name, name) for name in figures))) + "\n"


def format_step_row(generation: int, values) -> str:
    """One finished optimizer step: its generation and its figures, written with repr()."""
    return ",".join((str(int(generation)), *(repr(float(v)) for v in values))) + "\n"


def read_steps(path) -> np.ndarray:
    """A steps log: Generation (int) and every other column of its header (float), the
    generations 0, 1, 2, ... in order. ValueError naming file and line on malformed input."""
    columns = {"Generation": (integer, np.int64)} | {name: (finite, np.float64) for name in log_columns(path)
                                                 if name != "Generation"}
    steps, lines = read_table(path, columns, whole=True)
    _check_generations(path, steps["Generation"], lines)
    steps_done = np.diff(steps["Generation"], prepend=-1)
    if (steps_done != 1).any():
        i = int(np.flatnonzero(steps_done != 1)[0])
        raise ValueError(f"{path}:{lines[i]}: generation {steps['Generation'][i]} repeats; one row per step")
    return steps
