"""reports/chore_fitter/comparison/pooled.py: the held-out sets' targets, per set and pooled."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reports" / "chore_fitter" / "comparison"))
import pooled  # noqa: E402


def _write_set(root: Path, chore: list[float], phosa: list[float], names: list[str]) -> Path:
    """A folder of score folders with one frames.csv per method (SMPL columns constant)."""
    for method, objects in (("chore", chore), ("phosa", phosa), ("mocap", phosa)):
        rows = [{"sequence": name, "frame": "t0003.000", "kinect": 1, "category": "boxlarge",
                 "status": "scored", "chamfer_object": obj, "chamfer_human_body": 0.04 if method == "chore"
                 else 0.05} for name, obj in zip(names, objects, strict=True)]
        rows.append({**rows[0], "sequence": "unscored", "status": "below visibility",
                     "chamfer_object": np.nan})
        (root / method).mkdir(parents=True)
        pd.DataFrame(rows).to_csv(root / method / "frames.csv", index=False)
    return root


def test_pooled_ratio_is_over_all_views_and_keeps_same_named_sequences_apart(tmp_path: Path) -> None:
    a = _write_set(tmp_path / "a", [0.1, 0.3], [0.2, 0.2], ["Date03_Sub01_x", "Date03_Sub02_x"])
    b = _write_set(tmp_path / "b", [0.05, 0.05, 0.2], [0.1, 0.3, 0.1],
                   ["Date03_Sub01_x", "Date01_Sub01_y", "Date02_Sub01_z"])  # one name shared with a
    table = pd.DataFrame(pooled.summary_rows([("a", a), ("b", b)], seed=0)).set_index(["target", "set"])
    obj = table.loc["object"]
    assert obj.loc["a", "ratio"] == pytest.approx(0.4 / 0.4)
    assert obj.loc["b", "ratio"] == pytest.approx(0.3 / 0.5)
    assert obj.loc["all", "ratio"] == pytest.approx(0.7 / 0.9)  # the ratio of the pooled means
    assert obj.loc["all", "frames"] == 5 and obj.loc["all", "sequences"] == 5  # the unscored view dropped
    assert obj.loc["all", "wins"] == 3
    assert obj.loc["all", "ratio_low"] <= obj.loc["all", "ratio"] <= obj.loc["all", "ratio_high"]
    assert table.loc[("smpl_body", "all"), "ratio"] == pytest.approx(0.8)
    text = pooled.markdown(table.reset_index(), "cmd")
    assert "| **all** | 5 | 5 |" in text and "0.78×" in text and "-20.0 %" in text


@pytest.mark.parametrize("item", ["{}", "all={}"])  # no name; the pooled row's name
def test_a_set_needs_its_own_name(tmp_path: Path, item: str) -> None:
    with pytest.raises(SystemExit):
        pooled.main([item.format(tmp_path), "-o", str(tmp_path / "out")])


def test_paired_change_of_two_networks_is_per_view_and_pooled_over_sets(tmp_path: Path) -> None:
    sys.path.insert(0, str(Path(pooled.__file__).parent / "heldout" / "tuned"))
    import paired

    names = ["Date03_Sub01_x", "Date03_Sub02_x"]
    before = _write_set(tmp_path / "before", [0.10, 0.30], [0.2, 0.2], names)
    after = _write_set(tmp_path / "after", [0.05, 0.32], [0.2, 0.2], names)
    other = _write_set(tmp_path / "other", [0.10, 0.10], [0.2, 0.2], names)  # same names, another set
    sets = [("a", before / "chore", after / "chore"), ("b", other / "chore", other / "chore")]
    table = pd.DataFrame(paired.change_rows(sets, seed=0)).set_index(["metric", "set"])
    obj = table.loc["chamfer_object"]
    assert obj.loc["a", "change_cm"] == pytest.approx(100 * (-0.05 + 0.02) / 2)
    assert obj.loc["a", "better"] == 1 and obj.loc["a", "before_cm"] == pytest.approx(20.0)
    assert obj.loc["all", "frames"] == 4 and obj.loc["all", "sequences"] == 4
    assert obj.loc["all", "change_cm"] == pytest.approx(100 * -0.03 / 4)
    assert obj.loc["all", "low_cm"] <= obj.loc["all", "change_cm"] <= obj.loc["all", "high_cm"] <= 2.0 + 1e-9
    assert table.loc[("chamfer_human_body", "all"), "change_cm"] == pytest.approx(0.0)
    text = paired.markdown(table.reset_index(), "cmd")
    assert "| **all** | 4 | 15.00 | 14.25 | -0.75 |" in text
