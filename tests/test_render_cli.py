"""``chore-eval render`` and report galleries end to end on the synthetic session tree."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from chore_eval.behave import read_mesh
from chore_eval.behave.predictions import PersonPrediction, write_prediction
from chore_eval.cli.eval import main
from chore_eval.render.gltf import read_scene_glb

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def naive_run(synth_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "naive"
    assert main(["run", "--method", "naive", str(synth_root), "-o", str(out), "--split", "all",
                 "--workers", "1"]) == 0
    return out


def test_render_draws_every_view_with_the_gt(synth_root, naive_run, tmp_path, capsys):
    out = tmp_path / "pictures"
    assert main(["render", str(naive_run), "--gt", str(synth_root), "-o", str(out), "--workers", "1"]) == 0
    record = json.loads((out / "render.json").read_text())
    views = sorted(p.parent for p in naive_run.rglob("k1.person.ply"))
    assert len(record["rendered"]) == len(views) > 0 and record["failures"] == []
    for folder in views:
        rel = folder.relative_to(naive_run)
        pictures = {name: cv2.imread(str(out / rel / f"k1.{name}.png")) for name in
                    ("overlay", "side", "gt_overlay", "gt_side", "panel")}
        color = cv2.imread(str(synth_root / "sequences" / rel / "k1.color.jpg"))
        assert all(p is not None for p in pictures.values())
        assert pictures["overlay"].shape == color.shape and pictures["side"].shape == color.shape
        assert pictures["panel"].shape == (2 * color.shape[0], 2 * color.shape[1], 3)
        assert np.abs(pictures["overlay"].astype(int) - color).max() > 50  # something is drawn on it
        nodes = read_scene_glb(out / rel / "k1.scene.glb")
        assert {"prediction/human", "prediction/object", "gt/human", "gt/object"} <= set(nodes)
        body, _ = read_mesh(folder / "k1.person.ply")
        obj, _ = read_mesh(folder / "k1.object.ply")
        assert len(nodes["prediction/human"][0]) == len(body)
        assert len(nodes["prediction/object"][0]) == len(obj)


def test_render_without_gt_uses_the_runs_dataset_and_notes_unplaced_bodies(synth_root, naive_run, tmp_path):
    folder = next(naive_run.rglob("k1.person.ply")).parent
    rel = folder.relative_to(naive_run)
    body, faces = read_mesh(folder / "k1.person.ply")
    unplaced = tmp_path / "unplaced"
    write_prediction(unplaced, rel.parts[0], rel.parts[1], 1,
                     person=PersonPrediction(vertices=body - body.mean(axis=0), faces=faces))
    (unplaced / "run.json").write_text(json.dumps({"method": "mocap", "gt_root": str(synth_root)}))
    assert main(["render", str(unplaced), "-o", str(unplaced), "--workers", "1"]) == 0
    record = json.loads((unplaced / "render.json").read_text())
    assert not record["failures"] and "not in front of the camera" in record["rendered"][0]["notes"][0]
    assert sorted(record["rendered"][0]["files"]) == sorted(f"{rel.as_posix()}/k1.{n}" for n in
                                                            ("side.png", "panel.png", "scene.glb"))


def test_render_bad_input_is_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    capsys.readouterr()
    assert main(["render", str(tmp_path / "empty"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no run.json" in err and err.count("\n") == 1


def test_report_gallery_shows_best_median_worst(synth_root, naive_run, tmp_path):
    scores = tmp_path / "score"
    assert main(["score", str(naive_run), "--gt", str(synth_root), "--split", "all", "--min-visibility", "0",
                 "--no-joints", "--workers", "1", "-o", str(scores)]) == 0
    report = tmp_path / "report"
    assert main(["report", str(scores), "-o", str(report), "--workers", "1"]) == 0
    md = (report / "report.md").read_text()
    assert "## Gallery" in md and "### naive" in md
    for rank in ("best", "median", "worst"):
        assert f"](gallery/naive/{rank}.jpg)" in md
        panel = cv2.imread(str(report / "gallery" / "naive" / f"{rank}.jpg"))
        assert panel is not None and max(panel.shape[:2]) <= 2 * 400
    no_gallery = tmp_path / "plain"
    assert main(["report", str(scores), "-o", str(no_gallery), "--no-gallery"]) == 0
    assert "## Gallery" not in (no_gallery / "report.md").read_text()
    assert not (no_gallery / "gallery").exists()
