"""Tables that set methods (or ablation rows) against a reference, beside the paper's numbers.

One builder serves the ablation table, Table 1 and Table 2: for each entry, the mean ± std of each
metric over its scored frames; the paper's value; the paired difference to the reference entry over the
views both scored, with its sequence-bootstrap 95 % interval (:mod:`chore_eval.evaluation.bootstrap`); and,
for each of the paper's orderings (:mod:`chore_eval.evaluation.paper`), a verdict:

- ``holds``: the interval of rhs − lhs lies above zero;
- ``reversed``: it lies below zero;
- ``not resolved``: it contains zero (the point estimate's direction is given, and the sequences a run
  would need to resolve it, :func:`~chore_eval.evaluation.bootstrap.sequences_to_resolve`);
- ``no interval``: fewer than two sequences were scored by both;
- ``not run``: an entry has no scores.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from chore_eval.evaluation.bootstrap import (
    DEFAULT_RESAMPLES,
    Interval,
    paired_bootstrap,
    sequences_to_resolve,
)
from chore_eval.evaluation.paper import PAPER_UNIT, Ordering
from chore_eval.evaluation.report import ScoreRun
from chore_eval.evaluation.tables import mean_std
from chore_eval.metrics import UNIT_SCALES, Protocol


@dataclass
class Entry:
    """One line of a comparison: ``name`` is what orderings refer to (a row letter or a method name)."""

    name: str
    label: str
    run: ScoreRun | None
    note: str = ""  # why there are no scores, or a remark shown under the table
    paper: dict[str, tuple[float, float | None]] | None = None  # metric → (mean, std or None), cm


@dataclass(frozen=True)
class Metric:
    column: str  # frames.csv column (SI units)
    short: str  # CSV column prefix
    label: str  # table header


class Comparison:
    """Paired differences between entries on ``metrics`` in ``display``'s unit, each computed once (and
    negated when asked the other way round), every one from its own seeded random stream."""

    def __init__(self, entries: list[Entry], display: Protocol, seed: int,
                 resamples: int = DEFAULT_RESAMPLES):
        self.entries = {e.name: e for e in entries}
        self.display = display
        self.unit = display.unit
        self.seed = seed
        self.resamples = resamples
        self._cache: dict[tuple[str, str, str], Interval] = {}

    def difference(self, lhs: str, rhs: str, metric: str) -> Interval | None:
        """Mean of lhs − rhs over the views both scored (display unit); None when either has no scores."""
        a, b = self.entries.get(lhs), self.entries.get(rhs)
        if a is None or b is None or a.run is None or b.run is None:
            return None
        if (rhs, lhs, metric) in self._cache:
            i = self._cache[(rhs, lhs, metric)]
            return Interval(-i.estimate, -i.high, -i.low, i.frames, i.sequences, i.level)
        key = (lhs, rhs, metric)
        if key not in self._cache:
            self._cache[key] = paired_bootstrap(a.run.frames, b.run.frames, metric, seed=self.seed,
                                                key=f"{lhs}-{rhs}:{metric}", scale=self.display.unit_scale,
                                                resamples=self.resamples)
        return self._cache[key]

    def verdict(self, ordering: Ordering) -> tuple[str, Interval | None]:
        """The verdict on ``ordering`` (module docstring) and the interval of rhs − lhs."""
        interval = self.difference(ordering.rhs, ordering.lhs, ordering.metric)
        return verdict(interval), interval


def verdict(interval: Interval | None) -> str:
    """Verdict on "lhs < rhs" from the interval of rhs − lhs (see the module docstring)."""
    if interval is None:
        return "not run"
    if interval.frames == 0:
        return "no common frames"
    if not np.isfinite(interval.low):
        return f"no interval ({interval.sequences} sequence)"
    if interval.low > 0:
        return "holds"
    if interval.high < 0:
        return "reversed"
    if interval.estimate == 0:
        return "not resolved (no difference)"
    direction = "agrees" if interval.estimate > 0 else "disagrees"
    return f"not resolved (estimate {direction})"


def _paper_in(value: float | None, unit: str) -> float:
    return np.nan if value is None else value * UNIT_SCALES[unit] / UNIT_SCALES[PAPER_UNIT]


def _stats(run: ScoreRun | None, column: str, scale: float) -> tuple[float, float, int]:
    if run is None:
        return np.nan, np.nan, 0
    scored = run.frames[run.frames["status"] == "scored"]
    values = scored[column].astype(float).dropna() * scale
    if not len(values):
        return np.nan, np.nan, 0
    return float(values.mean()), float(values.std(ddof=0)), int(len(values))


def comparison_frame(comparison: Comparison, reference: str, metrics: list[Metric],
                     orderings: list[Ordering]) -> pd.DataFrame:
    """One row per entry: mean, std, frames, paper value, difference to ``reference`` with its interval,
    and the verdict of the ordering between this entry and the reference on each metric."""
    scale = comparison.display.unit_scale
    records = []
    for entry in comparison.entries.values():
        record: dict[str, Any] = {"name": entry.name, "label": entry.label,
                                  "status": "scored" if entry.run is not None else "not run",
                                  "note": entry.note}
        for m in metrics:
            mean, std, frames = _stats(entry.run, m.column, scale)
            paper_mean, paper_std = (entry.paper or {}).get(m.column, (None, None))
            record.update({f"{m.short}_mean": mean, f"{m.short}_std": std, f"{m.short}_frames": frames,
                           f"{m.short}_paper": _paper_in(paper_mean, comparison.unit),
                           f"{m.short}_paper_std": _paper_in(paper_std, comparison.unit)})
            diff = None if entry.name == reference else comparison.difference(entry.name, reference, m.column)
            for field, value in (("diff", "estimate"), ("diff_low", "low"), ("diff_high", "high"),
                                 ("pairs", "frames"), ("pair_sequences", "sequences")):
                record[f"{m.short}_{field}"] = getattr(diff, value) if diff is not None else np.nan
            claim = next((o for o in orderings if o.metric == m.column and {o.lhs, o.rhs} ==
                          {entry.name, reference}), None)
            record[f"{m.short}_ordering"] = claim.text if claim else ""
            record[f"{m.short}_verdict"] = comparison.verdict(claim)[0] if claim else ""
        records.append(record)
    return pd.DataFrame.from_records(records)


def orderings_frame(comparison: Comparison, orderings: list[Ordering], table: str) -> pd.DataFrame:
    """Every ordering: claim, metric, the paper's two values, rhs − lhs here with its interval, verdict,
    and for an unresolved one the sequences that would resolve it (``sequences_to_resolve``)."""
    records = []
    for o in orderings:
        result, interval = comparison.verdict(o)
        needed = sequences_to_resolve(interval) if interval is not None else None
        records.append({"table": table, "claim": o.text, "metric": o.metric,
                        "paper_lhs": _paper_in(o.paper_lhs, comparison.unit),
                        "paper_rhs": _paper_in(o.paper_rhs, comparison.unit),
                        "margin": interval.estimate if interval else np.nan,
                        "margin_low": interval.low if interval else np.nan,
                        "margin_high": interval.high if interval else np.nan,
                        "pairs": interval.frames if interval else 0,
                        "pair_sequences": interval.sequences if interval else 0,
                        "verdict": result,
                        "sequences_to_resolve": pd.NA if needed is None else needed})
    frame = pd.DataFrame.from_records(records)
    return frame.astype({"sequences_to_resolve": "Int64"}) if len(frame) else frame


# ---- markdown ------------------------------------------------------------------------------------------

def signed_interval(estimate: float, low: float, high: float, digits: int = 2) -> str:
    """"+1.23 [+0.45, +2.01]"; "–" without an estimate; the bracket is left out without an interval."""
    if not np.isfinite(estimate):
        return "–"
    text = f"{estimate:+.{digits}f}"
    if np.isfinite(low) and np.isfinite(high):
        text += f" [{low:+.{digits}f}, {high:+.{digits}f}]"
    return text


def _number(value: float, digits: int = 2) -> str:
    return "–" if not np.isfinite(value) else f"{value:.{digits}f}"


def _paper_cell(mean: float, std: float) -> str:
    if not np.isfinite(mean):
        return "–"
    return mean_std(mean, std) if np.isfinite(std) else _number(mean)


def markdown_table(frame: pd.DataFrame, metrics: list[Metric], unit: str, reference: str,
                   reference_label: str, first: str = "Method") -> list[str]:
    """``first`` | metric means | frames | paper | Δ to the reference [95 % CI] | the paper's ordering."""
    header = [first, *(f"{m.label} ({unit})" for m in metrics), "frames",
              *(f"paper {m.label}" for m in metrics),
              *(f"Δ {m.label} to {reference_label} [95 % CI]" for m in metrics),
              *(f"paper's ordering, {m.label}" for m in metrics)]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for r in frame.to_dict("records"):
        if r["status"] != "scored":
            cells = [r["label"], *(["–"] * len(metrics)), "0", *(_paper_cell(r[f"{m.short}_paper"],
                     r[f"{m.short}_paper_std"]) for m in metrics), *(["–"] * len(metrics)),
                     *(f"{r[f'{m.short}_ordering']}: not run" if r[f"{m.short}_ordering"] else ""
                       for m in metrics)]
        else:
            frames = max(int(r[f"{m.short}_frames"]) for m in metrics)
            cells = [r["label"], *(mean_std(r[f"{m.short}_mean"], r[f"{m.short}_std"]) for m in metrics),
                     str(frames),
                     *(_paper_cell(r[f"{m.short}_paper"], r[f"{m.short}_paper_std"]) for m in metrics),
                     *("(reference)" if r["name"] == reference else signed_interval(
                         r[f"{m.short}_diff"], r[f"{m.short}_diff_low"], r[f"{m.short}_diff_high"])
                       for m in metrics),
                     *(f"{r[f'{m.short}_ordering']}: {r[f'{m.short}_verdict']}" if r[f"{m.short}_ordering"]
                       else "" for m in metrics)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def orderings_markdown(frame: pd.DataFrame, labels: dict[str, str], unit: str) -> list[str]:
    """Claim | metric | paper | rhs − lhs here [95 % CI] | pairs (sequences) | verdict."""
    names = {"chamfer_human": "SMPL Chamfer", "chamfer_object": "Object Chamfer", "v2v_human": "SMPL v2v",
             "chamfer_human_body": "SMPL Chamfer (body-aligned)"}
    lines = [f"| Paper's claim | metric | paper ({unit}) | margin here: rhs − lhs ({unit}) [95 % CI] | "
             "frames (sequences) | verdict |", "| --- | --- | --- | --- | --- | --- |"]
    for r in frame.to_dict("records"):
        lhs, rhs = r["claim"].split(" < ")
        claim = f"{labels.get(lhs, lhs)} < {labels.get(rhs, rhs)}"
        paper = f"{_number(r['paper_lhs'])} < {_number(r['paper_rhs'])}"
        margin = signed_interval(r["margin"], r["margin_low"], r["margin_high"])
        lines.append(f"| {claim} | {names.get(r['metric'], r['metric'])} | {paper} | {margin} | "
                     f"{int(r['pairs'])} ({int(r['pair_sequences'])}) | {r['verdict']} |")
    return lines
