"""The mask overlap every method's views record: the rendered object silhouette against its mask."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from chore_eval.cli.eval import main
from chore_eval.geometry.camera import intrinsics_matrix
from chore_eval.render.silhouette import RenderBox, exact_mask, mask_overlap
from tests.fixtures.behave_tree import BOX, frame_names, write_small_behave_tree

K = intrinsics_matrix(300.0, 300.0, 80.0, 60.0)
SIZE = (160, 120)


def _cube(centre, side=0.2):
    mesh = trimesh.creation.box(extents=(side, side, side))
    return np.asarray(mesh.vertices) + centre, np.asarray(mesh.faces)


def _mask(vertices, faces):
    return exact_mask(vertices, faces, K, RenderBox(0, 0, *SIZE, *SIZE))


def test_a_silhouette_on_its_mask_overlaps_fully_and_one_beside_it_not_at_all():
    vertices, faces = _cube([0.0, 0.0, 2.0])
    mask = _mask(vertices, faces)
    on = mask_overlap(vertices, faces, K, mask)
    assert on.iou > 0.95 and on.centre_offset_px < 1.0
    assert on.rendered_px == pytest.approx(mask.sum(), rel=0.05)
    off = mask_overlap(vertices + [0.3, 0.0, 0.0], faces, K, mask)  # 45 px to the right
    assert off.iou == 0.0 and off.centre_offset_px == pytest.approx(45.0, abs=1.5)


def test_pixels_hidden_by_the_person_do_not_count_against_the_fit():
    vertices, faces = _cube([0.0, 0.0, 2.0])
    full = _mask(vertices, faces)
    person = np.zeros_like(full)
    person[:, 80:] = True  # the person covers the object's right half
    visible = full & ~person
    assert mask_overlap(vertices, faces, K, visible, person).iou > 0.95
    assert mask_overlap(vertices, faces, K, visible).iou < 0.6


def test_every_method_with_an_object_records_its_overlap(tmp_path):
    tree = write_small_behave_tree(tmp_path / "behave")
    out = tmp_path / "naive"
    assert main(["run", "--method", "naive", str(tree), "-o", str(out), "--split", "all",
                 "--workers", "1"]) == 0
    record = json.loads((out / BOX / frame_names(tree, BOX)[0] / "k1.overlap.json").read_text())
    assert record["method"] == "naive" and 0.0 <= record["object_mask_iou"] <= 1.0
    assert record["threshold"] > 0 and record["low"] == (record["object_mask_iou"] < record["threshold"])
    summary = json.loads((out / "run.json").read_text())["object_overlap"]
    assert summary["measured"] == 6
    mocap = tmp_path / "mocap"
    assert main(["run", "--method", "mocap", str(tree), "-o", str(mocap), "--split", "all",
                 "--workers", "1"]) == 0
    assert not list(mocap.glob("*/*/k1.overlap.json"))  # human only: nothing to overlap


def test_a_fit_off_its_mask_is_flagged_in_the_run_and_the_score_report(synth_root, tmp_path, monkeypatch,
                                                                        capsys):
    import dataclasses

    from baselines.methods import run_naive
    from chore_eval import methods
    from chore_eval.fitting.rescue import OverlapRescue

    # what a fitter's rescue reports when its second fit did no better
    tried = OverlapRescue(10.0, ran=True, iou_before=0.0, iou_after=0.0).to_json()

    def run_shifted(frame, kinect, context):  # the naive floor, moved 1 m sideways: off every mask
        prediction = run_naive(frame, kinect, context)
        return dataclasses.replace(prediction, rescue=tried, obj=dataclasses.replace(
            prediction.obj, translation=prediction.obj.translation + [1.0, 0.0, 0.0],
            vertices=None if prediction.obj.vertices is None else prediction.obj.vertices + [1.0, 0.0, 0.0]))

    naive = methods.available_methods()["naive"]
    monkeypatch.setitem(methods.METHODS, "shifted", dataclasses.replace(naive, run=run_shifted))
    methods.available_methods.cache_clear()
    try:
        pred = tmp_path / "pred"
        capsys.readouterr()
        assert main(["run", "--method", "shifted", str(synth_root), "-o", str(pred), "--workers", "1"]) == 0
        record = json.loads((pred / "run.json").read_text())
        views, low = record["written"], record["object_overlap"]["low"]
        err = capsys.readouterr().err
        assert f"{views} of {views} fitted objects miss their mask" in err
        assert f"the overlap rescue ran on {views} of {views} views" in err and "0 kept the rescued" in err
        assert len(low) == views and all(v["object_mask_iou"] == 0.0 for v in low)
        rescues = record["object_overlap"]["rescues"]
        assert len(rescues) == views and record["object_overlap"]["rescued"] == 0
        first = rescues[0]
        view = json.loads((pred / first["sequence"] / first["frame"] / "k1.overlap.json").read_text())
        assert view["rescue"] == tried
        out = tmp_path / "score"
        assert main(["score", str(pred), "--gt", str(synth_root), "--no-joints", "--workers", "1",
                     "--min-visibility", "0", "-o", str(out)]) == 0
        assert "scored fits miss their object mask" in capsys.readouterr().err
        assert len(json.loads((out / "score.json").read_text())["low_overlap"]["views"]) == views
        assert f"{views} fitted objects miss their mask" in (out / "report.md").read_text()
    finally:
        methods.available_methods.cache_clear()
