"""The paper's ablation table, Table 1 and Table 2 from score folders, with paired bootstrap intervals.

Files written into the output folder (each table also as CSV; distances in the protocol's unit):

- ``ablation.md`` / ``ablation.csv``: row | SMPL | object Chamfer mean ± std | frames | paper | the
  difference to row g with its 95 % interval | whether each of the paper's orderings holds here;
  ``orderings.csv``: every ordering of the three tables with its margin and verdict;
- ``ablation_cdf.png`` (error CDF per row), ``ablation_categories.png`` (per-category bars per row),
  ``ablation_differences.png`` (each row's difference to g with its interval, beside the paper's);
- ``table1.md`` / ``table1.csv``: CHORE vs PHOSA-style vs naive (combined alignment), overall and per
  category, ``table1_cdf.png``, ``table1_categories.png``;
- ``table2.md`` / ``table2.csv``: human only (FrankMocap, PHOSA-style, CHORE), v2v and Chamfer after
  Procrustes on the body alone.

Entries are score folders (``frames.csv`` + ``score.json``); an entry without one (a row that was not
run) is listed with the reason. Differences pair the views both entries scored and resample sequences
(:mod:`chore_eval.evaluation.bootstrap`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pandas as pd

from chore_eval.common.atomic import write_text_atomic
from chore_eval.evaluation.bootstrap import DEFAULT_RESAMPLES
from chore_eval.evaluation.comparison import (
    Comparison,
    Entry,
    Metric,
    comparison_frame,
    markdown_table,
    orderings_frame,
    orderings_markdown,
)
from chore_eval.evaluation.interval_plot import plot_differences
from chore_eval.evaluation.paper import (
    ABLATION_BY_KEY,
    ABLATION_ROWS,
    PAPER_SOURCE,
    REFERENCE_ROW,
    TABLE1,
    TABLE2,
    ablation_orderings,
    table1_orderings,
    table2_orderings,
)
from chore_eval.evaluation.plots import plot_category_bars, plot_error_cdf
from chore_eval.evaluation.report import ScoreRun, per_category_table
from chore_eval.metrics import PROTOCOLS, Protocol
from chore_eval.render.colors import method_colors

CHAMFER_METRICS = [Metric("chamfer_human", "smpl", "SMPL"), Metric("chamfer_object", "object", "Object")]
#: Table 2's metrics, after a Procrustes on the body alone for every method (every score folder has them).
HUMAN_METRICS = [Metric("v2v_human", "v2v", "v2v"), Metric("chamfer_human_body", "chamfer", "Chamfer")]
METHOD_LABELS = {"chore": "CHORE (row g)", "phosa": "PHOSA-style", "naive": "naive",
                 "mocap": "FrankMocap (simulated)"}


@dataclass(frozen=True)
class ReportSettings:
    """Bootstrap settings shared by every table of one report."""

    seed: int = 0
    resamples: int = DEFAULT_RESAMPLES


def _csv(frame: pd.DataFrame) -> str:
    return frame.to_csv(index=False, float_format="%.6g", lineterminator="\n")


def _display(entries: list[Entry]) -> Protocol:
    """The protocol whose display unit the scored entries share (``chore-paper``'s cm when none is
    scored); ValueError when their units differ."""
    protocols = [e.run.protocol for e in entries if e.run is not None]
    units = {p.unit for p in protocols}
    if len(units) > 1:
        raise ValueError(f"cannot compare runs in different units ({', '.join(sorted(units))}): "
                         "score them with the same protocol")
    return protocols[0] if protocols else PROTOCOLS["chore-paper"]


def _protocols(entries: list[Entry]) -> str:
    return ", ".join(sorted({e.run.protocol.name for e in entries if e.run is not None})) or "none"


def _notes(entries: list[Entry]) -> list[str]:
    return [f"- **{e.label}**: {e.note}" for e in entries if e.note]


def _intro(unit: str, settings: ReportSettings, entries: list[Entry], alignment: str) -> list[str]:
    protocol = _protocols(entries)
    return [f"Protocol {protocol}: distances in {unit} after Procrustes alignment on {alignment}, mean ± "
            "std over the scored frames. Δ: the mean paired difference to the reference over the views "
            "both scored, with a 95 % interval from a bootstrap that resamples whole sequences "
            f"({settings.resamples} resamples, seed {settings.seed}). An ordering *holds* when its "
            "interval excludes zero on the paper's side, is *reversed* when it excludes zero on the other "
            "side, and is *not resolved* otherwise. Paper: " + PAPER_SOURCE + "."
            + ("" if unit == "cm" else f" The paper's numbers (cm, 10 000 samples per mesh) are shown in "
               f"{unit} for orientation only: this protocol samples differently.")
            + _few_sequences(entries), ""]


#: Below this many scored sequences the report warns that its intervals are rough.
FEW_SEQUENCES = 10


def _few_sequences(entries: list[Entry]) -> str:
    """A warning when few sequences were scored: a sequence bootstrap of n sequences has only
    C(2n − 1, n) distinct resamples, and with two its interval is the span of their mean differences."""
    counts = [e.run.frames.loc[e.run.frames["status"] == "scored", "sequence"].nunique() for e in entries
              if e.run is not None and "sequence" in e.run.frames]
    n = max(counts, default=0)
    if not 2 <= n < FEW_SEQUENCES:
        return ""
    resamples = math.comb(2 * n - 1, n)
    if n == 2:
        return (f" **Only 2 sequences were scored:** the bootstrap has only {resamples} distinct resamples "
                "and each interval is the span between the two sequences' mean differences, so read "
                "*holds* as both sequences agreeing with the paper, not as 95 % confidence.")
    return (f" **Only {n} sequences were scored:** the bootstrap has {resamples} distinct resamples and "
            "percentile intervals cover less than their nominal rate at this size; read the verdicts as "
            "indicative.")


# ---- the ablation table --------------------------------------------------------------------------------

def ablation_row_key(folder: str) -> str | None:
    """Letter of the paper row a folder name stands for: ``g_full`` or ``g`` or ``g_anything`` → "g"."""
    for row in ABLATION_ROWS:
        if folder == row.folder:
            return row.key
    match = re.fullmatch(r"([a-g])(?:_.*)?", folder)
    return match.group(1) if match else None


def reference_entry(names: set[str], requested: str | None) -> str | None:
    """The entry every ablation difference is taken against: ``requested`` (an entry name, or a folder
    name that :func:`ablation_row_key` maps to one), else row ``REFERENCE_ROW`` ("g") when present, else
    None. ValueError when ``requested`` names none of ``names``."""
    if requested is None:
        return REFERENCE_ROW if REFERENCE_ROW in names else None
    if requested in names:
        return requested
    key = ablation_row_key(requested)
    if key in names:
        return key
    raise ValueError(f"{requested}: not one of the entries ({', '.join(sorted(names))})")


def ablation_entries(runs: dict[str, ScoreRun | None], notes: dict[str, str] | None = None) -> list[Entry]:
    """Entries named by paper row letter where the folder name gives one (else by the folder name)."""
    entries = []
    for folder, run in runs.items():
        key = ablation_row_key(folder)
        paper = ABLATION_BY_KEY.get(key) if key else None
        entries.append(Entry(name=key or folder, label=paper.label if paper else folder, run=run,
                             note=(notes or {}).get(folder, ""),
                             paper={"chamfer_human": (paper.smpl, None),
                                    "chamfer_object": (paper.object, None)} if paper else None))
    return entries


def write_ablation(out_dir: str | Path, entries: list[Entry], settings: ReportSettings,
                   definitions: dict[str, str] | None = None, reference: str = REFERENCE_ROW) -> pd.DataFrame:
    """ablation.md, ablation.csv and the three ablation plots; returns the orderings table."""
    out = Path(out_dir)
    names = [e.name for e in entries]
    if reference not in names:
        raise ValueError(f"no reference row {reference!r} among {', '.join(names)} (the differences are "
                         "taken to it)")
    display = _display(entries)
    unit = display.unit
    comparison = Comparison(entries, display, settings.seed, settings.resamples)
    orderings = [o for o in ablation_orderings() if o.lhs in names and o.rhs in names]
    frame = comparison_frame(comparison, reference, CHAMFER_METRICS, orderings)
    ordering_table = orderings_frame(comparison, orderings, "ablation")
    labels = {e.name: e.label for e in entries}
    ref_label = labels[reference].split(".")[0] if reference in ABLATION_BY_KEY else labels[reference]
    lines = ["# Ablation", "", *_intro(unit, settings, entries, "body + object vertices"),
             *markdown_table(frame, CHAMFER_METRICS, unit, reference, ref_label, first="Row"), ""]
    if len(ordering_table):
        lines += ["## The paper's orderings", "", *orderings_markdown(ordering_table, labels, unit), ""]
    if definitions:
        lines += ["## Rows", "", *(f"- **{labels.get(k, k)}**: {text}" for k, text in definitions.items()
                                   if k in labels), ""]
    if _notes(entries):
        lines += ["## Notes", "", *_notes(entries), ""]
    lines += ["## Plots", "", "![Chamfer error CDF per row](ablation_cdf.png)", "",
              "![Chamfer per category and row](ablation_categories.png)", "",
              "![Difference to the full method](ablation_differences.png)", ""]
    scored = {e.label: e.run.frames for e in entries if e.run is not None}
    colors = method_colors(e.label for e in entries)  # one colour per row in the three plots
    plot_error_cdf(scored, display, out / "ablation_cdf.png", colors)
    plot_category_bars(scored, display, out / "ablation_categories.png", colors)
    plot_differences(frame, CHAMFER_METRICS, reference, ref_label, unit, out / "ablation_differences.png",
                     colors)
    write_text_atomic(out / "ablation.csv", _csv(frame))
    write_text_atomic(out / "ablation.md", "\n".join(lines))
    return ordering_table


# ---- Tables 1 and 2 ------------------------------------------------------------------------------------

def method_entries(runs: dict[str, ScoreRun | None], table: dict[str, tuple[float, ...]],
                   metrics: list[Metric], notes: dict[str, str] | None = None) -> list[Entry]:
    """Entries for methods named as in the paper's tables (``chore``, ``phosa``, ``naive``, ``mocap``)."""
    entries = []
    for name, run in runs.items():
        paper = None
        if name in table:
            values = table[name]
            if len(values) == 4:  # Table 1: SMPL mean, std, object mean, std
                paper = {metrics[0].column: (values[0], values[1]), metrics[1].column: (values[2], values[3])}
            else:  # Table 2: v2v, Chamfer
                paper = {m.column: (v, None) for m, v in zip(metrics, values, strict=True)}
        entries.append(Entry(name, METHOD_LABELS.get(name, name), run, (notes or {}).get(name, ""), paper))
    return entries


@dataclass
class _MethodTable:
    """A method table's pieces: the entries, the protocol of their display unit, the comparison frame,
    the orderings table and each method's label."""

    entries: list[Entry]
    display: Protocol
    frame: pd.DataFrame
    orderings: pd.DataFrame
    labels: dict[str, str]

    @property
    def unit(self) -> str:
        return self.display.unit


def _method_table(runs: dict[str, ScoreRun | None], paper: dict, metrics, orderings, key: str,
                  settings: ReportSettings, notes: dict[str, str] | None) -> _MethodTable:
    """Entries of ``runs`` beside the ``paper`` numbers, compared on ``metrics`` against CHORE with the
    paper's ``orderings`` that both sides of which were run (``key`` names the table in orderings.csv)."""
    entries = method_entries(runs, paper, metrics, notes)
    display = _display(entries)
    comparison = Comparison(entries, display, settings.seed, settings.resamples)
    kept = [o for o in orderings if o.lhs in runs and o.rhs in runs]
    frame = comparison_frame(comparison, "chore", metrics, kept)
    return _MethodTable(entries, display, frame, orderings_frame(comparison, kept, key),
                        {e.name: e.label for e in entries})


def write_table1(out_dir: str | Path, runs: dict[str, ScoreRun | None], settings: ReportSettings,
                 notes: dict[str, str] | None = None) -> pd.DataFrame:
    """table1.md, table1.csv, table1_cdf.png, table1_categories.png; ``runs`` maps chore, phosa, naive
    to their score folders (combined alignment). Returns the orderings table."""
    out = Path(out_dir)
    table = _method_table(runs, TABLE1, CHAMFER_METRICS, table1_orderings(), "table1", settings, notes)
    entries, unit, frame, ordering_table, labels = (table.entries, table.unit, table.frame, table.orderings,
                                                    table.labels)
    scored_runs = [_labelled(e) for e in entries if e.run is not None]
    lines = ["# Table 1: CHORE against the PHOSA-style baseline and the naive floor", "",
             *_intro(unit, settings, entries, "body + object vertices"),
             *markdown_table(frame, CHAMFER_METRICS, unit, "chore", "CHORE"), ""]
    if len(ordering_table):
        lines += ["## The paper's orderings", "", *orderings_markdown(ordering_table, labels, unit), ""]
    if scored_runs:
        lines += ["## Per category", "", *per_category_table(scored_runs), ""]
    if _notes(entries):
        lines += ["## Notes", "", *_notes(entries), ""]
    lines += ["## Plots", "", "![Chamfer error CDF](table1_cdf.png)", "",
              "![Chamfer per category](table1_categories.png)", ""]
    scored = {e.label: e.run.frames for e in entries if e.run is not None}
    plot_error_cdf(scored, table.display, out / "table1_cdf.png")
    plot_category_bars(scored, table.display, out / "table1_categories.png")
    write_text_atomic(out / "table1.csv", _csv(frame))
    write_text_atomic(out / "table1.md", "\n".join(lines))
    return ordering_table


def _labelled(entry: Entry) -> ScoreRun:
    run = entry.run
    assert run is not None
    return replace(run, label=entry.label)


def write_table2(out_dir: str | Path, runs: dict[str, ScoreRun | None], settings: ReportSettings,
                 notes: dict[str, str] | None = None) -> pd.DataFrame:
    """table2.md and table2.csv; ``runs`` maps mocap, phosa, chore to score folders (their v2v and
    body-aligned SMPL Chamfer, after a Procrustes on the body alone whatever the protocol). Returns the
    orderings table."""
    out = Path(out_dir)
    table = _method_table(runs, TABLE2, HUMAN_METRICS, table2_orderings(), "table2", settings, notes)
    entries, unit, frame, ordering_table, labels = (table.entries, table.unit, table.frame, table.orderings,
                                                    table.labels)
    lines = ["# Table 2: the human alone", "",
             *_intro(unit, settings, entries, "the body vertices alone (every method)"),
             *markdown_table(frame, HUMAN_METRICS, unit, "chore", "CHORE"), ""]
    if len(ordering_table):
        lines += ["## The paper's orderings", "", *orderings_markdown(ordering_table, labels, unit), ""]
    if _notes(entries):
        lines += ["## Notes", "", *_notes(entries), ""]
    write_text_atomic(out / "table2.csv", _csv(frame))
    write_text_atomic(out / "table2.md", "\n".join(lines))
    return ordering_table


def write_orderings(out_dir: str | Path, tables: list[pd.DataFrame]) -> Path:
    """orderings.csv: every ordering of every table written."""
    path = Path(out_dir) / "orderings.csv"
    frames = [t for t in tables if len(t)]
    write_text_atomic(path, _csv(pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()))
    return path


def settings_record(settings: ReportSettings) -> dict[str, Any]:
    return {"bootstrap_seed": settings.seed, "bootstrap_resamples": settings.resamples,
            "bootstrap": "paired, sequences resampled with replacement, percentile 95 % interval"}
