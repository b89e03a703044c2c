"""A demo run's tables against the committed reference: identical, within tolerance, or beyond it.

A reports root holds ``demo/`` and ``ablation/`` (``make demo`` writes one under its work folder; the
committed reference is the repository's ``reports/``). Each CSV table of :data:`TABLES` is compared
cell by cell, rows matched by their key columns. A numeric cell belongs to a metric (its row's
``metric``, or the metric its column's prefix names; frame and pair counts to :data:`COUNT`) and
passes when it is within that table's tolerance for the metric, in the table's unit. The tolerances
(``tolerance.csv`` beside the reference) are derived by :func:`derive_tolerances` from the spread of
demo runs on different CPU code paths. Verdict columns (``holds``, ``not resolved ...``) may flip: at
demo scale an ordering rests on a few sequences, so a flip is reported as noise, never as a failure.

``python -m chore_eval.evaluation.reference_check check RUN_ROOT`` compares a run; ``derive RUN_ROOT ...``
measures the spread of several runs and the reference and writes the tolerance table.
"""

from __future__ import annotations

import argparse
import itertools
import math
import numbers
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from chore_eval.common.atomic import write_text_atomic

#: The metric of frame, pair and sequence counts (in a long table: ``"<metric> count"``).
COUNT = "count"
#: Column names ending so hold counts.
COUNT_SUFFIXES = ("frames", "pairs", "pair_sequences")
#: Columns derived from an interval's width and estimate (the sequences an unresolved ordering needs):
#: they move with the interval as a verdict does, so a change is listed with the verdicts, never a failure.
DERIVED_COLUMNS = ("sequences_to_resolve",)
#: Free-text columns whose numbers are descriptive (row a's neural point counts): a difference is
#: listed, never a failure.
NOTE_COLUMNS = ("note",)
#: How many differences a verdict line names.
LISTED = 5


@dataclass(frozen=True)
class TableSpec:
    """One compared table: its path under a reports root, the columns naming a row, and for a wide
    table (one row per method, one column group per metric) the metric of each column prefix; a long
    table (a ``metric`` column) has no prefixes."""

    path: str
    keys: tuple[str, ...]
    prefixes: tuple[tuple[str, str], ...] = ()


_CHAMFERS = (("smpl_", "chamfer_human"), ("object_", "chamfer_object"))
_CATEGORIES = (("chamfer_human_", "chamfer_human"), ("chamfer_object_", "chamfer_object"))

#: Every table ``make demo`` writes and compares.
TABLES: tuple[TableSpec, ...] = (
    TableSpec("demo/summary.csv", ("method", "metric")),
    TableSpec("demo/categories.csv", ("method", "category"), _CATEGORIES),
    TableSpec("ablation/ablation.csv", ("name",), _CHAMFERS),
    TableSpec("ablation/orderings.csv", ("table", "claim", "metric")),
    TableSpec("ablation/table1.csv", ("name",), _CHAMFERS),
    TableSpec("ablation/table2.csv", ("name",), (("v2v_", "v2v_human"), ("chamfer_", "chamfer_human_body"))),
    TableSpec("ablation/summary.csv", ("method", "metric")),
    TableSpec("ablation/categories.csv", ("method", "category"), _CATEGORIES),
)

IDENTICAL, WITHIN, BEYOND = "identical", "within tolerance", "different beyond tolerance"


class ReferenceCheckError(ValueError):
    """A table or tolerance file cannot be read."""


@dataclass(frozen=True)
class CellDiff:
    """One numeric cell that differs: where, its metric, both values, the difference and tolerance."""

    row: str
    column: str
    metric: str
    reference: float
    value: float
    difference: float  # absolute; inf where one side is empty
    tolerance: float

    @property
    def beyond(self) -> bool:
        return not self.difference <= self.tolerance

    def describe(self, unit: str = "") -> str:
        unit = f" {unit}" if unit else ""
        return (f"{self.row} {self.column}: {_fmt(self.reference)} -> {_fmt(self.value)} (difference "
                f"{_fmt(self.difference)}{unit}, tolerance {_fmt(self.tolerance)}{unit})")


@dataclass
class TableResult:
    """The comparison of one table: its verdict and what differs."""

    table: str
    status: str = IDENTICAL
    diffs: list[CellDiff] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # structural and text differences: failures
    flips: list[str] = field(default_factory=list)  # verdict flips: noise
    notes: list[str] = field(default_factory=list)  # differing free-text notes
    sequences: int | None = None  # the pairs' sequences behind the table's verdicts
    units: dict[str, str] = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        return self.status == BEYOND


def unit_of(units: Mapping[str, str], metric: str) -> str:
    """The unit of ``metric`` in ``units`` (metric -> unit, from the long tables); counts are counts."""
    return COUNT if metric.endswith(COUNT) else units.get(metric, "")


def _fmt(x: float) -> str:
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def read_table(path: str | Path) -> pd.DataFrame:
    """A CSV table (pandas); ReferenceCheckError naming the file when it is missing or unreadable."""
    try:
        return pd.read_csv(path)
    except FileNotFoundError:
        raise ReferenceCheckError(f"{path}: no such table") from None
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise ReferenceCheckError(f"{path}: not a readable CSV table ({str(exc).splitlines()[0]})") from None


def cell_metric(spec: TableSpec, column: str, row: pd.Series) -> str | None:
    """The metric a numeric cell belongs to; None for a column outside every metric's group."""
    if column.endswith(COUNT_SUFFIXES):  # a long table's counts are per metric: contacts exist or not
        return f"{row['metric']} {COUNT}" if not spec.prefixes and "metric" in row.index else COUNT
    if not spec.prefixes:
        return str(row["metric"]) if "metric" in row.index else None
    for prefix, metric in spec.prefixes:
        if column.startswith(prefix):
            return metric
    return None


def _row_name(key: tuple) -> str:
    return " ".join(str(k) for k in key)


def _indexed(df: pd.DataFrame, spec: TableSpec, name: str) -> pd.DataFrame:
    missing = [k for k in spec.keys if k not in df.columns]
    if missing:
        raise ReferenceCheckError(f"{name}: no key column {missing[0]!r}")
    if df.duplicated(list(spec.keys)).any():
        raise ReferenceCheckError(f"{name}: rows with the same {', '.join(spec.keys)}")
    return df.set_index(list(spec.keys), drop=False)


def _numeric(value) -> float | None:
    """``value`` as a float when it is a number (numpy's included), else None."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    return None


def _units(df: pd.DataFrame) -> dict[str, str]:
    if {"metric", "unit"} <= set(df.columns):
        return {str(m): str(u) for m, u in zip(df["metric"], df["unit"], strict=True)}
    return {}


def compare_table(spec: TableSpec, reference: pd.DataFrame, run: pd.DataFrame,
                  tolerances: Mapping[tuple[str, str], float]) -> TableResult:
    """Compare ``run`` with ``reference`` (both the table ``spec``) under ``tolerances``, a map
    ``(table path, metric) -> largest allowed absolute difference`` (absent: 0)."""
    result = TableResult(spec.path, units=_units(reference))
    ref, new = _indexed(reference, spec, f"reference {spec.path}"), _indexed(run, spec, spec.path)
    for label, keys in (("missing", ref.index.difference(new.index)),
                        ("extra", new.index.difference(ref.index))):
        result.problems += [f"{label} row {_row_name(k if isinstance(k, tuple) else (k,))}" for k in keys]
    for label, cols in (("missing", [c for c in ref.columns if c not in new.columns]),
                        ("extra", [c for c in new.columns if c not in ref.columns])):
        result.problems += [f"{label} column {c}" for c in cols]
    columns = [c for c in ref.columns if c in new.columns and c not in spec.keys]
    for key in (k for k in ref.index if k in new.index):
        name = _row_name(key if isinstance(key, tuple) else (key,))
        a_row, b_row = ref.loc[key], new.loc[key]
        for column in columns:
            _compare_cell(spec, result, name, column, a_row, b_row, tolerances)
    pair_cols = [c for c in ref.columns if c.endswith("pair_sequences")]
    if pair_cols:
        counts = pd.concat([ref[c] for c in pair_cols]).dropna()
        result.sequences = int(counts.max()) if len(counts) else None
    if result.problems or any(d.beyond for d in result.diffs):
        result.status = BEYOND
    elif result.diffs or result.flips or result.notes:
        result.status = WITHIN
    return result


def _compare_cell(spec: TableSpec, result: TableResult, name: str, column: str, a_row: pd.Series,
                  b_row: pd.Series, tolerances: Mapping[tuple[str, str], float]) -> None:
    a, b = a_row[column], b_row[column]
    a_empty, b_empty = pd.isna(a), pd.isna(b)
    if a_empty and b_empty:
        return
    fa, fb = _numeric(a), _numeric(b)
    metric = None if column in DERIVED_COLUMNS else cell_metric(spec, column, a_row)
    if (fa is not None or a_empty) and (fb is not None or b_empty) and metric is not None:
        if fa == fb:
            return
        difference = math.inf if a_empty or b_empty else abs(fa - fb)
        result.diffs.append(CellDiff(name, column, metric, math.nan if a_empty else fa,
                                     math.nan if b_empty else fb, difference,
                                     float(tolerances.get((spec.path, metric), 0.0))))
        return
    if str(a) == str(b):
        return
    change = f"{name} {column}: {'(empty)' if a_empty else a} -> {'(empty)' if b_empty else b}"
    if column.endswith("verdict") or column in DERIVED_COLUMNS:
        result.flips.append(change)
    elif column in NOTE_COLUMNS:
        result.notes.append(change)
    else:
        result.problems.append(change)


def compare_reports(run_root: str | Path, reference_root: str | Path,
                    tolerances: Mapping[tuple[str, str], float],
                    tables: Sequence[TableSpec] = TABLES) -> list[TableResult]:
    """Every table of ``tables`` under ``run_root`` against the one under ``reference_root``; a table
    the run lacks is a failure, one the reference lacks is an error."""
    results, units = [], {}
    for spec in tables:
        ref_path, run_path = Path(reference_root) / spec.path, Path(run_root) / spec.path
        reference = read_table(ref_path)
        units.update(_units(reference))
        if not run_path.is_file():
            results.append(TableResult(spec.path, BEYOND, problems=[f"this run wrote no {run_path}"]))
        elif ref_path.read_bytes() == run_path.read_bytes():
            results.append(TableResult(spec.path))
        else:
            results.append(compare_table(spec, reference, read_table(run_path), tolerances))
    for result in results:  # wide tables name their metrics' units nowhere; the long tables do
        result.units = units
    return results


def verdict_lines(results: Sequence[TableResult]) -> list[str]:
    """One line per table (and, for a table beyond tolerance, its largest differences below it)."""
    lines = []
    for r in results:
        line = f"{r.table}: {r.status}"
        if r.diffs:
            worst = max(r.diffs, key=lambda d: d.difference / d.tolerance if d.tolerance else math.inf)
            largest = max(r.diffs, key=lambda d: d.difference)
            line += f"; {len(r.diffs)} values differ"
            if r.status == WITHIN:
                line += (f", the closest to its tolerance {worst.describe(unit_of(r.units, worst.metric))}")
            elif largest is not worst:
                line += f", the largest {largest.describe(unit_of(r.units, largest.metric))}"
        if r.flips:
            runs = f"a {r.sequences}-sequence run" if r.sequences else "a run on the demo's few sequences"
            line += (f"; {len(r.flips)} verdicts flipped ({'; '.join(r.flips)}): expected noise of {runs}, "
                     "not a failure")
        if r.notes:
            line += f"; notes differ ({'; '.join(r.notes)})"
        lines.append(line)
        if r.failed:
            beyond = sorted((d for d in r.diffs if d.beyond), key=lambda d: -d.difference)
            lines += [f"    {d.describe(unit_of(r.units, d.metric))}" for d in beyond[:LISTED]]
            if len(beyond) > LISTED:
                lines.append(f"    ... and {len(beyond) - LISTED} more values beyond tolerance")
            lines += [f"    {p}" for p in r.problems[:LISTED]]
            if len(r.problems) > LISTED:
                lines.append(f"    ... and {len(r.problems) - LISTED} more differences")
    return lines


def read_tolerances(path: str | Path) -> dict[tuple[str, str], float]:
    """``tolerance.csv`` (columns table, metric, tolerance, ...) as ``{(table, metric): tolerance}``."""
    df = read_table(path)
    missing = {"table", "metric", "tolerance"} - set(df.columns)
    if missing:
        raise ReferenceCheckError(f"{path}: no column {sorted(missing)[0]!r}")
    return {(str(t), str(m)): float(v) for t, m, v in zip(df["table"], df["metric"], df["tolerance"],
                                                          strict=True)}


def measure_spread(roots: Sequence[str | Path], names: Sequence[str] | None = None,
                   tables: Sequence[TableSpec] = TABLES) -> pd.DataFrame:
    """The largest absolute difference per table and metric over every pair of ``roots`` (reports roots:
    the reference and runs on other code paths), with the pair and cell where it occurs. Columns:
    table, metric, unit, spread, between, where."""
    names = list(names) if names is not None else [str(r) for r in roots]
    frames = {name: {s.path: read_table(Path(root) / s.path) for s in tables}
              for name, root in zip(names, roots, strict=True)}
    best: dict[tuple[str, str], tuple[float, str, str]] = {}
    units: dict[str, str] = {}
    for spec in tables:
        for name in names:
            units.update(_units(frames[name][spec.path]))
            _all_metrics(spec, frames[name][spec.path], best)
        for a, b in itertools.combinations(names, 2):
            for d in compare_table(spec, frames[a][spec.path], frames[b][spec.path], {}).diffs:
                key = (spec.path, d.metric)
                if math.isfinite(d.difference) and d.difference > best[key][0]:  # empty: a failure, no spread
                    best[key] = (d.difference, f"{a} / {b}", f"{d.row} {d.column}")
    rows = [{"table": t, "metric": m, "unit": unit_of(units, m),
             "spread": v[0], "between": v[1], "where": v[2]} for (t, m), v in best.items()]
    return pd.DataFrame(rows, columns=["table", "metric", "unit", "spread", "between", "where"])


def _all_metrics(spec: TableSpec, df: pd.DataFrame, best: dict[tuple[str, str], tuple[float, str, str]],
                 ) -> None:
    """Enter every metric of ``df`` in ``best`` (spread 0 where no pair differs)."""
    for _, row in df.iterrows():
        for column in df.columns:
            if column in spec.keys or _numeric(row[column]) is None:
                continue
            metric = cell_metric(spec, column, row)
            if metric is not None:
                best.setdefault((spec.path, metric), (0.0, "", ""))


def _round_up(x: float, digits: int = 2) -> float:
    if x <= 0 or not math.isfinite(x):
        return x
    scale = 10 ** (math.floor(math.log10(x)) - digits + 1)
    return math.ceil(x / scale - 1e-9) * scale


def derive_tolerances(spread: pd.DataFrame, factor: float) -> pd.DataFrame:
    """``spread`` (:func:`measure_spread`) with ``factor`` and ``tolerance`` = factor x spread, rounded
    up to two significant digits."""
    out = spread.copy()
    out["factor"] = factor
    out["tolerance"] = [float(f"{_round_up(factor * s):.3g}") for s in out["spread"]]
    return out


def _csv(df: pd.DataFrame) -> str:
    return df.to_csv(index=False, float_format="%.6g", lineterminator="\n")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m chore_eval.evaluation.reference_check",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser("check", help="compare a run's reports root with the reference")
    check.add_argument("run", type=Path, help="the run's reports root (holding demo/ and ablation/)")
    derive = sub.add_parser("derive", help="measure the spread of runs and the reference; write tolerances")
    derive.add_argument("runs", type=Path, nargs="+", help="reports roots of runs on other code paths")
    derive.add_argument("--factor", type=float, default=3.0, help="tolerance = factor x spread (default 3)")
    derive.add_argument("-o", "--output", type=Path, help="tolerance table to write (default: print it)")
    for p in (check, derive):
        p.add_argument("--reference", type=Path, default=Path("reports"),
                       help="reference root (default reports)")
    check.add_argument("--tolerances", type=Path,
                       help="tolerance table (default REFERENCE/demo/tolerance.csv)")
    args = parser.parse_args(argv)
    try:
        if args.command == "derive":
            table = derive_tolerances(measure_spread([args.reference, *args.runs],
                                                     ["reference", *map(str, args.runs)]), args.factor)
            if args.output:
                write_text_atomic(args.output, _csv(table))
            else:
                print(_csv(table), end="")
            return 0
        tolerances = read_tolerances(args.tolerances or args.reference / "demo" / "tolerance.csv")
        results = compare_reports(args.run, args.reference, tolerances)
    except ReferenceCheckError as exc:
        print(f"reference_check: {exc}", file=sys.stderr)
        return 2
    print("\n".join(verdict_lines(results)))
    return 1 if any(r.failed for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
