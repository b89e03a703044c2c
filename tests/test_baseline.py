"""The PHOSA-style baseline: heuristics table, part derivation, human placement, object initialisation,
losses, joint optimisation and the ``chore-eval run --method phosa|naive`` path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from baselines.phosa.heuristics import HeuristicsError, derive_parts, load_heuristics
from baselines.phosa.init import (
    InitConfig,
    SilhouetteTarget,
    box_matched_translation,
    initialise_object,
)
from baselines.phosa.interaction import (
    coarse_interaction_loss,
    ordinal_depth_loss,
    part_interaction_loss,
)
from baselines.phosa.placement import place_human
from chore_eval.behave.templates import BEHAVE_OBJECTS
from chore_eval.geometry.camera import kinect_color_intrinsics, project
from chore_eval.geometry.masks import mask_bbox
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.render.silhouette import RenderBox, exact_mask
from chore_eval.synth.procedural import build_template

K = kinect_color_intrinsics(0.25)


@pytest.mark.slow
def test_heuristics_cover_all_categories_and_parts_exist_on_every_template():
    table = load_heuristics()
    assert sorted(table) == sorted(BEHAVE_OBJECTS)
    for name, row in table.items():
        template = build_template(name)
        parts = derive_parts(row, template.vertices, template.faces)
        assert set(parts) == set(row.parts)
        for part, ids in parts.items():
            assert 0 < len(ids) <= len(template.vertices), (name, part)
        for pairs in row.interactions.values():
            assert all(part in parts and body for part, body in pairs)
        assert row.scale > 0 and row.depth_threshold > 0


def test_parts_follow_the_geometry():
    table = load_heuristics()
    chair = build_template("chairwood")
    parts = derive_parts(table["chairwood"], chair.vertices, chair.faces)
    seat, back = chair.vertices[parts["seat"]], chair.vertices[parts["back"]]
    assert seat[:, 1].mean() == pytest.approx(0.45, abs=0.03)  # the seat's top surface is at 45 cm
    assert back[:, 1].min() > seat[:, 1].max()
    assert back[:, 2].mean() < chair.vertices[:, 2].mean()  # the back is behind (−z)
    box = build_template("boxlarge")
    sides = box.vertices[derive_parts(table["boxlarge"], box.vertices, box.faces)["sides"]]
    half = box.extents[0] / 2
    assert np.all(np.abs(np.abs(sides[:, 0] - box.vertices[:, 0].mean()) - half) < 0.1 * box.extents[0])


def test_bad_heuristics_are_reported_with_the_category(tmp_path):
    path = tmp_path / "h.yaml"
    path.write_text("categories:\n  stool:\n    parts: {seat: {y: [0.8, 1.0]}}\n"
                    "    interactions: {sit: [[seat, [bottom]]]}\n")
    with pytest.raises(HeuristicsError, match="stool.*unknown body parts"):
        load_heuristics(path)
    path.write_text("categories:\n  stool:\n    parts: {seat: {height: [0.8, 1.0]}}\n"
                    "    interactions: {sit: [[seat, [torso]]]}\n")
    with pytest.raises(HeuristicsError, match="unknown selector key 'height'"):
        load_heuristics(path)
    path.write_text("categories:\n  stool:\n    parts: {seat: {y: [0.99, 1.0], facing: down}}\n"
                    "    interactions: {sit: [[seat, [torso]]]}\n")
    stool = build_template("stool")
    with pytest.raises(HeuristicsError, match="selects no vertex"):
        derive_parts(load_heuristics(path)["stool"], stool.vertices, stool.faces)
    with pytest.raises(HeuristicsError, match="cannot read"):
        load_heuristics(tmp_path / "missing.yaml")


def test_human_placement_recovers_the_translation_from_keypoints():
    rng = np.random.default_rng(0)
    keypoints = rng.normal(scale=0.3, size=(25, 3)) * [1.0, 2.5, 0.5]
    t_true = np.array([0.2, -0.1, 2.8])
    detections = np.zeros((25, 3))
    detections[:, :2] = project(keypoints + t_true, K) + rng.normal(scale=0.5, size=(25, 2))
    detections[:, 2] = 0.9
    detections[3] = [10.0, 10.0, 0.1]  # a wrong, low-confidence detection is ignored
    detections[7] = [0.0, 0.0, 0.0]  # undetected
    t = place_human(keypoints, detections, K)
    assert np.abs(t - t_true).max() < 0.03
    none = place_human(keypoints, np.zeros((25, 3)), K, depth_guess=3.0)
    assert none[2] + keypoints[:, 2].mean() == pytest.approx(3.0)


def test_box_matched_translation_matches_the_mask_box():
    template = build_template("toolbox")
    centered = template.vertices - template.vertices.mean(0)
    R = axis_angle_to_matrix(np.array([0.3, -0.5, 0.2]))
    target = (150.0, 120.0, 230.0, 190.0)
    t = box_matched_translation((centered @ R.T)[None], K, target)[0]
    uv = project(centered @ R.T + t, K)
    box = (*uv.min(0), *uv.max(0))
    center = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
    assert np.allclose(center, [190.0, 155.0], atol=1.0)
    size = np.sqrt((box[2] - box[0]) * (box[3] - box[1]))
    assert size == pytest.approx(np.sqrt(80 * 70), rel=0.03)


def _scene_masks(vertices, faces, resolution=(512, 384)):
    """(H, W) mask of a mesh over a whole 512×384 image (ray cast at pixel centres)."""
    W, H = resolution
    return exact_mask(vertices, faces, K, RenderBox(0, 0, W, H, W, H))


@pytest.mark.slow
def test_object_initialisation_finds_a_pose_that_explains_the_mask():
    template = build_template("toolbox")
    centered = template.vertices - template.vertices.mean(0)
    R_gt = axis_angle_to_matrix(np.array([2.6, 0.4, -0.3]))
    gt = centered @ R_gt.T + [0.1, 0.05, 2.4]
    mask = _scene_masks(gt, template.faces)
    person = np.zeros_like(mask)
    box = mask_bbox(mask)
    target = SilhouetteTarget.from_masks(mask, person, RenderBox.around(box, 1.2, 48))
    result = initialise_object(centered, template.faces, K, target, box, np.random.default_rng(0),
                               InitConfig(hypotheses=48, refine=4, steps=15, resolution=48),
                               cull_backfaces=True)
    posed = centered @ result.rotation.T + result.translation
    assert np.allclose(result.rotation @ result.rotation.T, np.eye(3), atol=1e-5)
    box_eval = RenderBox.around(box, 1.2, 96)
    got, want = exact_mask(posed, template.faces, K, box_eval), exact_mask(gt, template.faces, K, box_eval)
    assert (got & want).sum() / (got | want).sum() > 0.75
    # Better than the box-matched identity rotation (the naive floor).
    naive = centered + box_matched_translation(centered[None], K, box)[0]
    naive_mask = exact_mask(naive, template.faces, K, box_eval)
    assert (got & want).sum() / (got | want).sum() > (naive_mask & want).sum() / (naive_mask | want).sum()


def test_interaction_and_depth_terms():
    body = torch.tensor([[0.0, 0.0, 2.0], [0.1, 0.0, 2.0], [0.0, 1.0, 2.0]])
    obj = torch.tensor([[0.5, 0.0, 2.0], [0.6, 0.0, 2.0]], requires_grad=True)
    pairs = [(np.array([0, 1]), np.array([1, 2]))]
    loss = part_interaction_loss(obj, body, pairs)
    assert loss.item() == pytest.approx(0.4 ** 2)  # nearest pair: obj 0 ↔ body 1
    loss.backward()
    assert obj.grad[0, 0] > 0 and obj.grad[1].abs().sum() == 0  # only the nearest object point moves
    expected = float(((obj.detach().mean(0) - body.mean(0)) ** 2).sum())
    assert coarse_interaction_loss(obj, body).item() == pytest.approx(expected)
    inf = float("inf")
    d_obj = torch.tensor([[2.0, 3.0], [inf, 2.0]])
    d_person = torch.tensor([[2.5, 2.5], [2.0, inf]])
    person_front = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    obj_front = torch.tensor([[0.0, 1.0], [0.0, 0.0]])
    wrong = ordinal_depth_loss(d_obj, d_person, obj_front, person_front)
    right = ordinal_depth_loss(d_person, d_obj, obj_front, person_front)  # the two swapped
    assert wrong.item() > 10 * right.item() >= 0.0
    assert torch.isfinite(wrong)


@pytest.mark.slow
def test_chore_eval_run_phosa_and_naive_write_resumable_predictions(synth_root, tmp_path, monkeypatch,
                                                                     capsys):
    from chore_eval.behave.predictions import prediction_paths, read_prediction
    from chore_eval.cli.eval import main

    fast = ["--phosa-hypotheses", "8", "--phosa-refine", "2", "--phosa-init-steps", "3", "--phosa-steps", "3"]
    outputs = {}
    for method in ("naive", "phosa"):
        out = tmp_path / method
        args = ["run", "--method", method, str(synth_root), "-o", str(out), "--workers", "1", *fast]
        assert main(args) == 0
        outputs[method] = out
    from chore_eval.behave import BehaveRoot

    root = BehaveRoot(synth_root)
    seq = next(s for s in root.sequences() if s.split == "test")
    frame = seq.frames()[0]
    preds = {m: read_prediction(out, seq.name, frame.name, 1) for m, out in outputs.items()}
    for pred in preds.values():
        R = pred.obj.rotation
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0
        assert pred.obj.vertices.shape == root.template(seq.object).vertices.shape
        assert 0.5 < pred.person.vertices[:, 2].mean() < 6.0  # placed in front of the camera
    assert np.allclose(preds["naive"].obj.rotation, np.eye(3))
    # Resume: a second run reads the written views back instead of fitting them again.
    import baselines.methods

    def no_fit(*args, **kwargs):
        raise AssertionError("a finished view was fitted again")

    monkeypatch.setattr(baselines.methods, "initialise_object", no_fit)
    path = prediction_paths(outputs["phosa"], seq.name, frame.name, 1)["object_pkl"]
    before = path.read_bytes()
    capsys.readouterr()
    assert main(["run", "--method", "phosa", str(synth_root), "-o", str(outputs["phosa"]), "--workers", "1",
                 *fast]) == 0
    assert "0 failed" in capsys.readouterr().out
    assert path.read_bytes() == before
    # --phosa-overwrite fits again (and so reaches the patched initialisation, which fails the views: a
    # run that predicted nothing exits 1).
    assert main(["run", "--method", "phosa", str(synth_root), "-o", str(outputs["phosa"]), "--workers", "1",
                 "--phosa-overwrite", *fast]) == 1
    assert "2 failed" in capsys.readouterr().out
