"""Protocol details that change numbers: the body-only human table, frames without a full object mask,
and the RHOBIN human track (no visibility filter, coverage rule)."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pandas as pd
import pytest
import trimesh

from chore_eval.cli.eval import main
from chore_eval.evaluation.report import HUMAN_CAPTION
from chore_eval.metrics import Reconstruction, get_protocol, score_reconstruction
from tests.fixtures.behave_tree import MONITOR, frame_names, gt_in_view, write_small_behave_tree


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return write_small_behave_tree(tmp_path_factory.mktemp("gt") / "behave")


def _scene():
    body = trimesh.creation.capsule(height=1.2, radius=0.2, count=[12, 12])
    box = trimesh.creation.icosphere(subdivisions=3, radius=0.2)  # as many vertices as the body
    box.apply_translation([0.6, 0.0, 0.0])
    return (np.asarray(body.vertices) + [0, 0, 2.2], np.asarray(body.faces),
            np.asarray(box.vertices) + [0, 0, 2.2], np.asarray(box.faces))


def test_human_metrics_are_aligned_on_the_body_alone() -> None:
    bv, bf, ov, of = _scene()
    gt = Reconstruction(bv, bf, object_vertices=ov, object_faces=of)
    # An exact body with an object 30 cm off: the combined Procrustes moves the body, the body's does not.
    pred = Reconstruction(bv.copy(), bf, object_vertices=ov + [0.0, 0.3, 0.0], object_faces=of)
    protocol = get_protocol("chore-paper")
    out = score_reconstruction(pred, gt, protocol, protocol.frame_rng("x"), contacts=False)
    assert out["alignment"] == "body+object"
    assert out["v2v_human"] < 1e-9
    assert out["chamfer_human_body"] < 0.5 * out["chamfer_human"]
    # Without an object both alignments are the body's: the two SMPL Chamfers are the same number.
    human = score_reconstruction(Reconstruction(bv.copy(), bf), gt, protocol, protocol.frame_rng("x"))
    assert human["chamfer_human_body"] == human["chamfer_human"]


def _results(tree, frames, object_too=True):
    results = {}
    for frame in frames:
        gt = gt_in_view(tree, MONITOR, frame)
        entry = {"vertices": gt["body"][0]}
        if object_too:
            entry.update(obj_rot=gt["R"], obj_trans=gt["t"] + [0.0, 0.2, 0.0])
        results[f"{MONITOR}/{frame}/k1"] = entry
    return results


def _score(tree, tmp_path, results, name, *extra, status=0):
    path = tmp_path / f"{name}.pkl"
    path.write_bytes(pickle.dumps(results))
    out = tmp_path / name
    assert main(["score", str(path), "--gt", str(tree), "--format", "rhobin", "--no-joints", "--no-contacts",
                 "--workers", "1", "-o", str(out), *extra]) == status
    return out, pd.read_csv(out / "frames.csv")


def test_report_human_table_is_body_aligned_for_every_method(tree, tmp_path) -> None:
    out, df = _score(tree, tmp_path, _results(tree, frame_names(tree, MONITOR)), "offset")
    assert (df["status"] == "scored").all() and (df["alignment"] == "body+object").all()
    assert (df["v2v_human"] < 1e-6).all()  # the body is exact; only the object is 20 cm off
    md = (out / "report.md").read_text()
    human = md[md.index("## Human"):md.index("## Object pose")]
    assert HUMAN_CAPTION in human and "SMPL Chamfer" in human
    summary = pd.read_csv(out / "summary.csv").set_index("metric")
    assert summary.loc["chamfer_human_body", "mean"] < summary.loc["chamfer_human", "mean"]


def test_frames_without_a_full_object_mask_are_dropped_and_listed(tree, tmp_path) -> None:
    gt = tmp_path / "behave"
    shutil.copytree(tree, gt)
    frames = frame_names(gt, MONITOR)
    (gt / "sequences" / MONITOR / frames[1] / "k1.obj_rend_full.jpg").unlink()
    results = _results(gt, frames)
    out, df = _score(gt, tmp_path, results, "dropped")
    row = df[df["frame"] == frames[1]].iloc[0]
    assert row["status"] == "no_full_mask" and "obj_rend_full" in row["message"]
    assert (df["status"] == "scored").sum() == 2
    md = (out / "report.md").read_text()
    assert "1 without obj_rend_full (dropped, as CHORE does)" in md
    assert f"`{MONITOR}/{frames[1]}/k1` no_full_mask" in md
    assert json.loads((out / "score.json").read_text())["counts"]["no_full_mask"] == 1
    _, kept = _score(gt, tmp_path, results, "kept", "--keep-unknown-visibility")
    assert (kept["status"] == "scored").all() and kept["visibility"].isna().sum() == 1


def test_rhobin_human_track_scores_every_frame_and_checks_coverage(tree, tmp_path) -> None:
    frames = frame_names(tree, MONITOR)
    # Visibility threshold above 1: every frame leaves the joint track, none the human track.
    out, df = _score(tree, tmp_path, _results(tree, frames), "track", "--protocol", "rhobin",
                     "--min-visibility", "1.01")
    assert (df["status"] == "human_track").all()
    assert df["v2v_human"].notna().all() and df["chamfer_human_body"].notna().all()
    assert df["chamfer_object"].isna().all() and df["chamfer_human"].isna().all() and df["mssd"].isna().all()
    coverage = json.loads((out / "score.json").read_text())["coverage"]
    assert coverage["human"] == {"frames": 3, "predicted": 3, "fraction": 1.0, "complete": True}
    assert coverage["joint"]["frames"] == 0 and not coverage["joint"]["complete"]
    summary = pd.read_csv(out / "summary.csv").set_index("metric")
    assert summary.loc["v2v_human", "frames"] == 3 and summary.loc["chamfer_object", "frames"] == 0
    # One of three frames missing: 67 % < 97.5 %, the submission is incomplete for both tracks.
    out, _ = _score(tree, tmp_path, _results(tree, frames[:2]), "partial", "--protocol", "rhobin")
    md = (out / "report.md").read_text()
    assert "human track coverage: 2/3 frames predicted (66.7 %" in md and "**incomplete**" in md
    # chore-paper keeps its visibility filter for every metric (here it drops every frame: exit 1).
    _, paper = _score(tree, tmp_path, _results(tree, frames), "paper", "--min-visibility", "1.01", status=1)
    assert (paper["status"] == "low_visibility").all()
