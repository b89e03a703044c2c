"""ablation.md/csv, table1.md, table2.md and their plots from hand-made score tables."""

import numpy as np
import pandas as pd
import pytest

from chore_eval.evaluation.ablation import (
    CHAMFER_METRICS,
    ReportSettings,
    ablation_entries,
    ablation_row_key,
    method_entries,
    reference_entry,
    write_ablation,
    write_orderings,
    write_table1,
    write_table2,
)
from chore_eval.evaluation.paper import TABLE1
from chore_eval.evaluation.report import ScoreRun
from chore_eval.evaluation.tables import frames_frame
from chore_eval.metrics import get_protocol

SETTINGS = ReportSettings(seed=0, resamples=2000)


def _run(name, human, obj, alignment="body+object", v2v=None, sequences=6, per_sequence=3, protocol=None):
    """A score run: ``human``/``obj`` are per-frame Chamfer values in metres (arrays or constants)."""
    n = sequences * per_sequence
    human = np.broadcast_to(np.asarray(human, float), (n,))
    obj = np.broadcast_to(np.asarray(obj, float), (n,))
    rows = [{"sequence": f"Date03_Sub0{i // per_sequence}_{'box' if (i // per_sequence) % 2 else 'chair'}",
             "frame": f"t{i % per_sequence:04d}.000", "kinect": 1, "status": "scored", "message": "",
             "category": "box" if (i // per_sequence) % 2 else "chair", "human_only": bool(np.isnan(obj[i])),
             "alignment": alignment, "chamfer_human": human[i], "chamfer_object": obj[i],
             "chamfer_human_body": human[i] * 0.9,
             "v2v_human": human[i] * 1.1 if v2v is None else v2v} for i in range(n)]
    protocol = protocol or ("body-only" if alignment == "body" else "chore-paper")
    return ScoreRun(name, "synthetic", get_protocol(protocol), frames_frame(rows), {})


def _noise(seed, n=18, scale=0.01):
    return np.random.default_rng(seed).normal(0, scale, n)


def test_row_keys_from_folder_names():
    assert ablation_row_key("g_full") == "g"
    assert ablation_row_key("b") == "b"
    assert ablation_row_key("d_my_variant") == "d"
    assert ablation_row_key("h_other") is None and ablation_row_key("full") is None



def test_the_reference_entry_is_g_by_default_or_the_one_asked_for():
    names = {"b", "g", "phosa"}
    assert reference_entry(names, None) == "g"
    assert reference_entry({"b", "phosa"}, None) is None
    assert reference_entry(names, "phosa") == "phosa"
    assert reference_entry(names, "b_weak_perspective") == "b"
    with pytest.raises(ValueError, match="c_direct_perspective: not one of the entries"):
        reference_entry(names, "c_direct_perspective")

def test_ablation_report_differences_orderings_and_missing_rows(tmp_path):
    base = 0.10 + _noise(0)
    runs = {
        "a_neural_recon": _run("a", base + 0.05, base + 0.2 + _noise(1, scale=0.002)),  # worse: holds
        "b_weak_perspective": None,
        "d_no_rotation_init": _run("d", base, base - 0.03),  # object better than g: reversed
        "f_no_contact": _run("f", base + _noise(2, scale=0.02), base + _noise(3, scale=0.02)),
        "g_full": _run("g", base, base),
    }
    entries = ablation_entries(runs, {"b_weak_perspective": "not run: no weak-perspective checkpoint"})
    orderings = write_ablation(tmp_path, entries, SETTINGS, definitions={"e": "unused", "g": "the release"})
    for name in ("ablation.md", "ablation.csv", "ablation_cdf.png", "ablation_categories.png",
                 "ablation_differences.png"):
        assert (tmp_path / name).is_file(), name
    table = pd.read_csv(tmp_path / "ablation.csv").set_index("name")
    assert list(table.index) == ["a", "b", "d", "f", "g"]
    assert table.loc["a", "object_diff"] == pytest.approx(20.0, abs=0.5)  # cm
    assert table.loc["a", "object_diff_low"] > 15 and table.loc["a", "object_verdict"] == "holds"
    assert table.loc["a", "object_ordering"] == "g < a"
    assert table.loc["d", "object_diff"] == pytest.approx(-3.0)
    assert table.loc["d", "object_verdict"] == "reversed"
    assert table.loc["d", "object_diff_low"] == table.loc["d", "object_diff_high"]  # constant difference
    assert table.loc["f", "smpl_ordering"] == "f < g"  # the paper has f 5.51 < g 5.58 on SMPL
    assert table.loc["f", "smpl_verdict"].startswith("not resolved")
    assert table.loc["b", "status"] == "not run" and np.isnan(table.loc["b", "smpl_mean"])
    assert np.isnan(table.loc["g", "smpl_diff"]) and table.loc["g", "smpl_paper"] == 5.58
    assert table.loc["a", "smpl_frames"] == 18 and table.loc["a", "smpl_pair_sequences"] == 6
    md = (tmp_path / "ablation.md").read_text()
    assert "not run: no weak-perspective checkpoint" in md and "(reference)" in md
    assert "**g. full**: the release" in md and "unused" not in md  # definitions only for rows present
    # c < b needs both rows: absent here; every other claim names present rows only
    assert set(orderings["claim"]) == {"g < a", "g < b", "g < d", "f < g", "g < f"}
    assert (orderings.loc[orderings["claim"] == "g < b", "verdict"] == "not run").all()


def test_reported_interval_matches_the_ordering_direction(tmp_path):
    # f < g on SMPL: the claim's margin (g − f) must be exactly minus the table's Δ (f − g).
    base = 0.1 + _noise(5)
    entries = ablation_entries({"f_no_contact": _run("f", base + _noise(6), base),
                                "g_full": _run("g", base, base)})
    orderings = write_ablation(tmp_path, entries, SETTINGS).set_index(["claim", "metric"])
    table = pd.read_csv(tmp_path / "ablation.csv").set_index("name")
    claim = orderings.loc[("f < g", "chamfer_human")]
    assert claim["margin"] == pytest.approx(-table.loc["f", "smpl_diff"])
    assert claim["margin_low"] == pytest.approx(-table.loc["f", "smpl_diff_high"])


def test_two_sequences_are_warned_about_and_the_interval_is_their_span(tmp_path):
    # Two sequences: resamples AA, AB, BB only, so the 95 % interval is [mean of A, mean of B] and the
    # report says so; at six sequences the warning is milder, at ten there is none.
    diff = np.array([0.01, 0.01, 0.01, 0.03, 0.03, 0.03])  # m: sequence A +1 cm, sequence B +3 cm
    base = np.full(6, 0.1)
    entries = ablation_entries({"d_no_rotation_init": _run("d", base, base + diff, sequences=2),
                                "g_full": _run("g", base, base, sequences=2)})
    write_ablation(tmp_path, entries, SETTINGS)
    table = pd.read_csv(tmp_path / "ablation.csv").set_index("name")
    assert (table.loc["d", "object_diff_low"], table.loc["d", "object_diff_high"]) == \
        (pytest.approx(1.0), pytest.approx(3.0))
    md = (tmp_path / "ablation.md").read_text()
    assert "Only 2 sequences were scored" in md and "3 distinct resamples" in md and "span" in md
    for sequences in (6, 10):
        folder = tmp_path / str(sequences)
        folder.mkdir()
        g = _run("g", 0.1, 0.1, sequences=sequences)
        write_ablation(folder, ablation_entries({"g_full": g}), SETTINGS)
        md = (folder / "ablation.md").read_text()
        assert ("Only 6 sequences were scored" in md and "span" not in md) if sequences == 6 else \
            "sequences were scored" not in md


def test_ablation_needs_its_reference(tmp_path):
    with pytest.raises(ValueError, match="reference row 'g'"):
        write_ablation(tmp_path, ablation_entries({"a_neural_recon": _run("a", 0.1, 0.2)}), SETTINGS)


def test_table1_per_category_and_paper_numbers(tmp_path):
    base = 0.06 + _noise(7, scale=0.005)
    runs = {"chore": _run("chore", base, base + 0.05), "phosa": _run("phosa", base + 0.02, base + 0.15),
            "naive": _run("naive", base + 0.02, base + 0.25)}
    orderings = write_table1(tmp_path, runs, SETTINGS)
    assert set(orderings["verdict"]) == {"holds"}
    table = pd.read_csv(tmp_path / "table1.csv").set_index("name")
    assert table.loc["phosa", "object_paper"] == TABLE1["phosa"][2]
    assert table.loc["phosa", "object_paper_std"] == TABLE1["phosa"][3]
    assert np.isnan(table.loc["naive", "smpl_paper"])
    md = (tmp_path / "table1.md").read_text()
    assert "## Per category" in md and "| box |" in md and "| chair |" in md
    assert "26.62 ± 21.87" in md
    assert (tmp_path / "table1_categories.png").is_file() and (tmp_path / "table1_cdf.png").is_file()


def test_table2_reads_the_body_aligned_metrics(tmp_path):
    nan = float("nan")
    runs = {"mocap": _run("mocap", 0.065, nan, alignment="body"),
            "phosa": _run("phosa", 0.064, 0.1),
            "chore": _run("chore", 0.055 + _noise(8, scale=0.003), 0.1)}
    orderings = write_table2(tmp_path, runs, SETTINGS)
    table = pd.read_csv(tmp_path / "table2.csv").set_index("name")
    assert table.loc["mocap", "chamfer_paper"] == 6.12 and table.loc["chore", "v2v_paper"] == 5.46
    # the Chamfer column is the body-aligned one (0.9 × the combined-alignment SMPL Chamfer here)
    assert table.loc["phosa", "chamfer_mean"] == pytest.approx(0.9 * 6.4)
    assert table.loc["phosa", "v2v_mean"] == pytest.approx(1.1 * 6.4)
    assert set(orderings["claim"]) == {"chore < mocap", "chore < phosa"}
    assert set(orderings["verdict"]) == {"holds"}
    assert "FrankMocap (simulated)" in (tmp_path / "table2.md").read_text()
    write_orderings(tmp_path, [orderings])
    assert len(pd.read_csv(tmp_path / "orderings.csv")) == 4


def test_method_entries_keep_unknown_methods():
    entries = method_entries({"chore": None, "mine": None}, TABLE1, CHAMFER_METRICS)
    assert [e.label for e in entries] == ["CHORE (row g)", "mine"] and entries[1].paper is None
