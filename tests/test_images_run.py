"""``chore-eval run --images``: photos in CHORE's demo layout through the methods, the camera rule, errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from chore_eval.behave import BehaveRoot, ViewCalibration, read_mask
from chore_eval.behave.demo_layout import PhotoSet, find_demo_images
from chore_eval.behave.predictions import read_prediction
from chore_eval.behave.templates import TemplateLibrary
from chore_eval.cli.eval import main
from chore_eval.fitting.method import ChoreOptions, run_chore
from chore_eval.geometry.camera import chore_image_intrinsics, project
from chore_eval.methods import RunContext
from chore_eval.render.gltf import read_scene_glb

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def exported(synth_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("photos") / "demo"
    assert main(["export-demo-layout", str(synth_root), "-o", str(out), "--split", "all"]) == 0
    return out, json.loads((out / "export.json").read_text())["views"]


@pytest.fixture(scope="module")
def behave_runs(synth_root, tmp_path_factory):
    runs = {}
    for method in ("naive", "mocap"):
        runs[method] = tmp_path_factory.mktemp("behave") / method
        assert main(["run", "--method", method, str(synth_root), "-o", str(runs[method]), "--split", "all",
                     "--workers", "1"]) == 0
    return runs


def _groups(exported, tmp_path):
    """One photo folder per (category, gender): a run is about one object category and one body model."""
    root, views = exported
    groups = {}
    for view in views:
        folder = tmp_path / f"{view['category']}-{view['gender']}"
        shutil.copytree(root / view["folder"], folder / view["folder"])
        groups[folder] = view
    return groups


def test_photos_with_the_true_camera_give_the_behave_trees_predictions(synth_root, exported, behave_runs,
                                                                       tmp_path):
    for folder, view in _groups(exported, tmp_path).items():
        fx, fy, cx, cy = view["intrinsics"]
        for method, behave in behave_runs.items():
            out = tmp_path / "out" / folder.name / method
            assert main(["run", "--method", method, "--images", str(folder), "--object", view["category"],
                         "--gender", view["gender"], "--templates", str(synth_root / "objects"),
                         "--intrinsics", f"{fx!r},{fy!r},{cx!r},{cy!r}", "-o", str(out), "--workers", "1",
                         "--no-render"]) == 0
            for image in find_demo_images(folder):
                entry = next(v for v in exported[1] if v["folder"] == image.name)
                photo = read_prediction(out, "", image.name, 1)
                tree = read_prediction(behave, entry["sequence"], entry["frame"], 1)
                assert np.allclose(photo.person.vertices, tree.person.vertices, atol=1e-6)
                assert (photo.obj is None) == (tree.obj is None)
                if tree.obj is not None:
                    assert np.allclose(photo.obj.vertices, tree.obj.vertices, atol=1e-6)
                camera = json.loads((out / image.name / "k1.camera.json").read_text())
                assert camera["rule"] == "intrinsics" and camera["K"][0][0] == fx


def test_chore_camera_rule_and_pictures_of_a_photo_run(synth_root, exported, behave_runs, tmp_path):
    folder, view = next(iter(_groups(exported, tmp_path).items()))
    out = tmp_path / "naive"
    assert main(["run", "--method", "naive", "--images", str(folder), "--object", view["category"],
                 "--gender", view["gender"], "-o", str(out), "--workers", "1"]) == 0
    record = json.loads((out / "run.json").read_text())
    assert record["images"] == str(folder.resolve()) and record["object"] == view["category"]
    for image in find_demo_images(folder):
        camera = json.loads((out / image.name / "k1.camera.json").read_text())
        assert camera["rule"] == "chore"
        assert np.allclose(camera["K"], chore_image_intrinsics(tuple(camera["image_size"]),
                                                               tuple(camera["box_center"])))
        # the naive object is placed so that, seen through the rule's camera, it fills the mask's box
        pred = read_prediction(out, "", image.name, 1)
        uv = project(pred.obj.vertices, np.asarray(camera["K"]))
        mask = read_mask(image.file("obj_mask"))
        if mask.sum() > 200:
            rows, cols = np.nonzero(mask)
            box = [cols.min() - 0.5, rows.min() - 0.5, cols.max() + 0.5, rows.max() + 0.5]
            drawn = [uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()]
            size = max(box[2] - box[0], box[3] - box[1])
            assert np.allclose(drawn, box, atol=0.15 * size)
        # drawn automatically beside the prediction
        for name in ("overlay.png", "side.png", "panel.png", "scene.glb"):
            assert (out / image.name / f"k1.{name}").is_file(), name
        nodes = read_scene_glb(out / image.name / "k1.scene.glb")
        assert len(nodes["prediction/object"][0]) == len(pred.obj.vertices)
    assert json.loads((out / "render.json").read_text())["failures"] == []
    assert "images" in json.loads((out / "provenance.json").read_text())["config"]["run"]["photos"]
    # FrankMocap's mesh does not use the camera: the same as from the BEHAVE tree
    mocap = tmp_path / "mocap"
    assert main(["run", "--method", "mocap", "--images", str(folder), "--object", view["category"], "-o",
                 str(mocap), "--workers", "1", "--no-render"]) == 0
    image = find_demo_images(folder)[0]
    entry = next(v for v in exported[1] if v["folder"] == image.name)
    tree = read_prediction(behave_runs["mocap"], entry["sequence"], entry["frame"], 1)
    assert np.array_equal(read_prediction(mocap, "", image.name, 1).person.vertices, tree.person.vertices)


def test_chore_on_photos_is_the_fit_of_the_behave_view_and_draws_its_pictures(synth_root, exported,
                                                                                tiny_checkpoint, tmp_path):
    """--method chore on photos: with the photo's true camera and the same generator, the fit of the
    photo is the fit of its BEHAVE view (same inputs, crop, camera, template); through the command line
    (CHORE's camera rule) it writes the prediction, the fit record and the pictures."""
    folder = next(iter(_groups(exported, tmp_path)))
    image = find_demo_images(folder)[0]
    view = next(v for v in exported[1] if v["folder"] == image.name)
    options = ChoreOptions(checkpoint=str(tiny_checkpoint), human_steps=(2, 2, 2), object_steps=(2, 2, 2))
    photos = PhotoSet(images=folder, category=view["category"], templates=synth_root / "objects",
                      intrinsics=tuple(view["intrinsics"]), gender=view["gender"])
    frame, camera = photos.open(image)
    photo = run_chore(frame, 1, RunContext(root=TemplateLibrary(synth_root / "objects"),
                                           calibration=ViewCalibration.color_only(camera.K, camera.size),
                                           options=options, rng=np.random.default_rng(5)))
    tree = BehaveRoot(synth_root)
    sequence = tree.sequence(view["sequence"])
    behave = run_chore(sequence.frame(view["frame"]), 1,
                       RunContext(root=tree, calibration=tree.calibration(sequence, 1), options=options,
                                  rng=np.random.default_rng(5)))
    assert np.allclose(photo.person.vertices, behave.person.vertices, atol=1e-5)
    assert np.allclose(photo.obj.vertices, behave.obj.vertices, atol=1e-5)

    out = tmp_path / "chore"
    assert main(["run", "--method", "chore", "--images", str(folder), "--object", view["category"],
                 "--gender", view["gender"], "-o", str(out), "--workers", "1", "--chore-checkpoint",
                 str(tiny_checkpoint), "--chore-human-steps", "2,2,2", "--chore-object-steps", "2,2,2"]) == 0
    record = json.loads((out / "run.json").read_text())
    assert record["failures"] == [] and record["written"] == len(find_demo_images(folder))
    fit = json.loads((out / image.name / "k1.chore.json").read_text())
    assert fit["view"] == {"sequence": "", "frame": image.name, "kinect": 1}
    camera = json.loads((out / image.name / "k1.camera.json").read_text())
    assert camera["rule"] == "chore"
    pred = read_prediction(out, "", image.name, 1)
    nodes = read_scene_glb(out / image.name / "k1.scene.glb")
    assert len(nodes["prediction/human"][0]) == len(pred.person.vertices)
    assert len(nodes["prediction/object"][0]) == len(pred.obj.vertices)
    for name in ("overlay.png", "side.png", "panel.png"):
        assert (out / image.name / f"k1.{name}").is_file(), name


def test_photos_of_other_sizes_through_phosa(synth_root, tmp_path):
    photos = tmp_path / "cropped"
    assert main(["export-demo-layout", str(synth_root), "-o", str(photos), "--split", "all",
                 "--person-margin", "0.3", "--scale", "0.9"]) == 0
    view = json.loads((photos / "export.json").read_text())["views"][0]
    single = tmp_path / "one"
    shutil.copytree(photos / view["folder"], single)  # DIR may be one image folder itself
    out = tmp_path / "phosa"
    fast = ["--phosa-hypotheses", "8", "--phosa-refine", "2", "--phosa-init-steps", "3", "--phosa-steps", "3"]
    assert main(["run", "--method", "phosa", "--images", str(single), "--object", view["category"], "-o",
                 str(out), "--workers", "1", *fast]) == 0
    assert json.loads((out / "run.json").read_text())["written"] == 1
    import cv2

    overlay = cv2.imread(str(out / "one" / "k1.overlay.png"))
    assert overlay.shape[1::-1] == tuple(view["image_size"])
    assert view["image_size"][0] != view["image_size"][1] * 4 / 3  # not BEHAVE's shape


def _photo(exported, tmp_path, name):
    root, views = exported
    target = tmp_path / "bad" / name
    shutil.copytree(root / views[0]["folder"], target)
    return target


def test_each_bad_photo_is_one_line_and_the_run_goes_on(exported, tmp_path, capsys):
    root, views = exported
    good = _photo(exported, tmp_path, "a_good")
    (_photo(exported, tmp_path, "b_missing") / "k1.color.json").unlink()
    small = _photo(exported, tmp_path, "c_small_mask")
    import cv2

    mask = cv2.imread(str(small / "k1.person_mask.jpg"))
    cv2.imwrite(str(small / "k1.person_mask.jpg"), mask[::2, ::2])
    short = _photo(exported, tmp_path, "d_short_keypoints")
    (short / "k1.color.json").write_text(json.dumps({"body_joints": [0.0] * 72}))
    (_photo(exported, tmp_path, "e_unreadable") / "k1.color.jpg").write_bytes(b"\xff\xd8\xff not a jpeg")
    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["run", "--method", "naive", "--images", str(good.parent), "--object", views[0]["category"],
                 "-o", str(out), "--workers", "1", "--no-render"]) == 0
    record = json.loads((out / "run.json").read_text())
    assert record["written"] == 1 and (out / "a_good" / "k1.object.ply").is_file()
    reasons = {f["frame"]: f["reason"] for f in record["failures"]}
    assert reasons["b_missing"] == "missing b_missing/k1.color.json"
    assert reasons["c_small_mask"].startswith("wrong shape c_small_mask/k1.person_mask.jpg: mask is")
    assert "'body_joints' has shape (72,), expected (75,)" in reasons["d_short_keypoints"]
    assert reasons["e_unreadable"] == "unreadable e_unreadable/k1.color.jpg: not a decodable image"
    assert all("\n" not in r for r in reasons.values())
    assert "warning: first failure b_missing: missing b_missing/k1.color.json" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--object", "sofa"], "unknown object category 'sofa'"),
    ([], "--images needs --object NAME"),
    (["--object", "boxmedium", "--intrinsics", "1,2"], "--intrinsics '1,2': expected four"),
    (["--object", "boxmedium", "--templates", "/nowhere"], "missing /nowhere"),
])
def test_bad_photo_run_options_are_one_line(exported, tmp_path, capsys, argv, message):
    capsys.readouterr()
    assert main(["run", "--method", "naive", "--images", str(exported[0]), "-o", str(tmp_path / "o"),
                 *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_a_folder_without_photos_is_one_line(tmp_path, capsys):
    capsys.readouterr()
    assert main(["run", "--method", "naive", "--images", str(tmp_path), "--object", "boxmedium",
                 "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "no image folders in CHORE's demo layout" in err and err.count("\n") == 1
