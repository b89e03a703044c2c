"""reports/ablation-heldout/evidence.py: paired row − g differences of the fit diagnostics, same bodies."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from chore_eval.behave.writer import write_mesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reports" / "ablation-heldout"))
import evidence  # noqa: E402

FACES = np.array([[0, 1, 2]])


def _views(names: list[str]) -> pd.DataFrame:
    return pd.DataFrame({"sequence": names, "frame": "t0003.000", "kinect": 1})


def test_same_body_share_counts_views_within_a_millimetre(tmp_path: Path) -> None:
    body = np.array([[0.0, 0, 2], [0.1, 0, 2], [0, 0.1, 2]])
    moves = {"s1": 0.0, "s2": 0.0005, "s3": 0.004, "s4": 0.0}
    for name, move in moves.items():
        for row, shift in (("g_full", 0.0), ("d_no_rotation_init", move)):
            write_mesh(tmp_path / "pred" / row / name / "t0003.000" / "k1.person.ply", body + shift, FACES)
    share = evidence.same_body_share(tmp_path, "d_no_rotation_init", _views(list(moves)))
    assert share == pytest.approx(3 / 4)


def test_diagnostic_interval_pairs_views_and_drops_missing_values() -> None:
    views = _views(["a", "b", "c", "d"])
    row = views.assign(centre_fit_cm=[5.0, 7.0, np.nan, 9.0])
    reference = views.assign(centre_fit_cm=[4.0, 6.0, 1.0, 5.0])
    estimate, low, high, frames = evidence.diagnostic_interval(row, reference, "centre_fit_cm", 0, "key")
    assert frames == 3 and estimate == pytest.approx((1 + 1 + 4) / 3)
    assert 1.0 <= low <= estimate <= high <= 4.0


def test_per_view_spread_pairs_scored_views_in_centimetres() -> None:
    views = _views(["a", "b", "c", "d"])
    row = views.assign(status=["scored", "scored", "scored", "missing"],
                       chamfer_object=[0.05, 0.07, 0.06, 9.0])
    reference = views.assign(status=["scored", "scored", "scored", "scored"],
                             chamfer_object=[0.04, 0.04, 0.06, 0.01])
    spread = evidence.per_view_spread(row, reference, "chamfer_object")
    assert spread == pytest.approx(np.std([1, 3, 0], ddof=1))


def test_the_committed_heldout_ablation_covers_60_sequences_and_its_readme_counts_its_verdicts() -> None:
    report = Path(__file__).resolve().parents[1] / "reports" / "ablation-heldout"
    orderings = pd.read_csv(report / "orderings.csv")
    assert len(orderings) == 20 and (orderings["pair_sequences"] >= 60).all()
    holds = int((orderings["verdict"] == "holds").sum())
    reversed_ = int(orderings["verdict"].str.startswith("reversed").sum())
    readme = (report / "README.md").read_text(encoding="utf-8")
    assert f"**{holds} of the 20 orderings hold" in readme
    assert (reversed_ == 0) == ("none is reversed" in readme)
    steps = pd.read_json(report / "provenance.json", typ="series")["config"]["checkpoint_steps"]
    assert set(steps.values()) == {15000}  # the three alike-trained networks
