"""The demo's comparison with the committed reference: identical, within tolerance, beyond it; verdict
flips are noise; the tolerance is derived from the spread of runs."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from chore_eval.evaluation.reference_check import (
    BEYOND,
    COUNT,
    IDENTICAL,
    WITHIN,
    ReferenceCheckError,
    TableSpec,
    compare_reports,
    compare_table,
    derive_tolerances,
    main,
    measure_spread,
    read_tolerances,
    verdict_lines,
)

SUMMARY = TableSpec("demo/summary.csv", ("method", "metric"))
ABLATION = TableSpec("ablation/ablation.csv", ("name",), (("object_", "chamfer_object"),))
TABLES = (SUMMARY, ABLATION)


def _summary(chore_object: float = 6.78239672, frames: int = 6) -> pd.DataFrame:
    return pd.DataFrame({
        "method": ["chore", "chore", "phosa"],
        "metric": ["chamfer_object", "pck", "chamfer_object"],
        "unit": ["cm", "fraction", "cm"],
        "mean": [chore_object, 0.736111111, 11.0519053],
        "frames": [frames, 6, 6],
    })


def _ablation(row_a: float = 45.8779, verdict: str = "holds", note: str = "1412 human") -> pd.DataFrame:
    return pd.DataFrame({
        "name": ["a", "g"], "note": [note, ""], "object_mean": [row_a, 10.907],
        "object_pair_sequences": [2, None], "object_verdict": [verdict, None],
    })


def _root(tmp_path, name, summary=None, ablation=None):
    root = tmp_path / name
    for spec, df in ((SUMMARY, summary if summary is not None else _summary()),
                     (ABLATION, ablation if ablation is not None else _ablation())):
        (root / spec.path).parent.mkdir(parents=True, exist_ok=True)
        df.to_csv(root / spec.path, index=False, float_format="%.9g")
    return root


TOLERANCES = {("demo/summary.csv", "chamfer_object"): 0.5, ("ablation/ablation.csv", "chamfer_object"): 3.0}


def test_identical_tables(tmp_path):
    ref, run = _root(tmp_path, "ref"), _root(tmp_path, "run")
    results = compare_reports(run, ref, TOLERANCES, TABLES)
    assert [r.status for r in results] == [IDENTICAL, IDENTICAL]
    assert verdict_lines(results) == ["demo/summary.csv: identical", "ablation/ablation.csv: identical"]


def test_within_tolerance_and_a_verdict_flip_is_noise(tmp_path):
    ref = _root(tmp_path, "ref")
    run = _root(tmp_path, "run", _summary(chore_object=6.9), _ablation(row_a=43.94, verdict="not resolved"))
    summary, ablation = compare_reports(run, ref, TOLERANCES, TABLES)
    assert summary.status == WITHIN and ablation.status == WITHIN
    (diff,) = summary.diffs
    assert diff.row == "chore chamfer_object" and diff.column == "mean"
    assert diff.difference == pytest.approx(6.9 - 6.78239672) and diff.tolerance == 0.5
    assert ablation.flips == ["a object_verdict: holds -> not resolved"] and ablation.sequences == 2
    lines = verdict_lines([summary, ablation])
    assert "within tolerance" in lines[0] and "tolerance 0.5 cm" in lines[0]
    assert "expected noise of a 2-sequence run, not a failure" in lines[1]
    assert len(lines) == 2  # nothing listed beneath a table within tolerance


def test_beyond_tolerance_lists_the_largest_differences(tmp_path):
    ref = _root(tmp_path, "ref")
    run = _root(tmp_path, "run", _summary(chore_object=8.0, frames=5), _ablation(row_a=40.0))
    summary, ablation = compare_reports(run, ref, TOLERANCES, TABLES)
    assert summary.status == BEYOND and ablation.status == BEYOND
    # the frame count has no tolerance: any change is beyond it
    beyond = {(d.column, d.metric) for d in summary.diffs if d.beyond}
    assert beyond == {("mean", "chamfer_object"), ("frames", f"chamfer_object {COUNT}")}
    lines = verdict_lines([summary, ablation])
    assert lines[0].startswith("demo/summary.csv: different beyond tolerance")
    assert any("chore chamfer_object mean: 6.782 -> 8" in line for line in lines[1:3])
    assert any(line.strip().startswith("a object_mean: 45.88 -> 40") for line in lines)


def test_text_and_row_changes_fail_notes_do_not(tmp_path):
    ref = _root(tmp_path, "ref")
    summary = _summary()
    summary.loc[1, "unit"] = "percent"
    run = _root(tmp_path, "run", summary.drop(index=2), _ablation(note="1399 human"))
    summary_result, ablation = compare_reports(run, ref, TOLERANCES, TABLES)
    assert summary_result.status == BEYOND
    assert "missing row phosa chamfer_object" in summary_result.problems
    assert "chore pck unit: fraction -> percent" in summary_result.problems
    assert ablation.status == WITHIN and ablation.notes == ["a note: 1412 human -> 1399 human"]


def test_an_empty_value_where_the_reference_has_one_is_beyond_any_tolerance(tmp_path):
    ref = _root(tmp_path, "ref")
    run = _root(tmp_path, "run", _summary(chore_object=math.nan))
    (summary, _) = compare_reports(run, ref, TOLERANCES, TABLES)
    assert summary.status == BEYOND and summary.diffs[0].difference == math.inf


def test_a_missing_table_fails_and_an_unreadable_one_names_its_file(tmp_path):
    ref = _root(tmp_path, "ref")
    run = _root(tmp_path, "run")
    (run / ABLATION.path).unlink()
    assert compare_reports(run, ref, TOLERANCES, TABLES)[1].status == BEYOND
    (run / ABLATION.path).write_bytes(b"\x00\x01garbage\n\"unclosed")
    with pytest.raises(ReferenceCheckError, match="ablation.csv"):
        compare_reports(run, ref, TOLERANCES, TABLES)


def test_spread_and_tolerance_derivation(tmp_path):
    ref = _root(tmp_path, "ref")
    a = _root(tmp_path, "a", _summary(chore_object=6.80), _ablation(row_a=44.0))
    b = _root(tmp_path, "b", _summary(chore_object=6.70), _ablation(row_a=45.8779))
    spread = measure_spread([ref, a, b], ["ref", "a", "b"], TABLES).set_index(["table", "metric"])
    row = spread.loc[("demo/summary.csv", "chamfer_object")]
    assert row["spread"] == pytest.approx(0.1) and row["between"] == "a / b" and row["unit"] == "cm"
    assert spread.loc[("ablation/ablation.csv", "chamfer_object"), "spread"] == pytest.approx(1.8779)
    assert spread.loc[("demo/summary.csv", "pck"), "spread"] == 0  # unchanged metrics are listed too
    tol = derive_tolerances(spread.reset_index(), 3.0).set_index(["table", "metric"])["tolerance"]
    assert tol[("demo/summary.csv", "chamfer_object")] == pytest.approx(0.3)
    assert tol[("ablation/ablation.csv", "chamfer_object")] == pytest.approx(5.7)  # 5.6337 rounded up


def test_command_line_check_and_derive(tmp_path, capsys):
    ref = _root(tmp_path, "ref")
    run = _root(tmp_path, "run", _summary(chore_object=6.8))
    out = ref / "demo" / "tolerance.csv"
    # the command line compares every table of the demo; here only two exist
    assert main(["derive", str(run), "--reference", str(ref), "-o", str(out)]) == 2
    assert "no such table" in capsys.readouterr().err
    tolerances = derive_tolerances(measure_spread([ref, run], tables=TABLES), 3.0)
    tolerances.to_csv(out, index=False)
    # 3 x 0.0176, rounded up
    assert read_tolerances(out)[("demo/summary.csv", "chamfer_object")] == pytest.approx(0.053)
    out.write_text("table,metric\n")
    with pytest.raises(ReferenceCheckError, match="no column 'tolerance'"):
        read_tolerances(out)


def test_the_sequences_an_ordering_needs_move_with_its_interval_like_a_verdict(tmp_path):
    spec = TableSpec("ablation/orderings.csv", ("table", "claim", "metric"))
    frame = pd.DataFrame({"table": ["ablation"], "claim": ["g < b"], "metric": ["chamfer_object"],
                          "margin": [13.5], "verdict": ["not resolved (estimate agrees)"],
                          "sequences_to_resolve": [5]})
    moved = frame.assign(sequences_to_resolve=[pd.NA], verdict=["holds"])
    result = compare_table(spec, frame, moved, {})
    assert result.status == WITHIN and not result.diffs and not result.problems
    assert result.flips == ["ablation g < b chamfer_object verdict: not resolved (estimate agrees) -> holds",
                            "ablation g < b chamfer_object sequences_to_resolve: 5 -> (empty)"]
