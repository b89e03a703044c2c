"""The release's test-time input (``--chore-test-input release``): its crop slicing, border rule,
centre, soft masks and plain bilinear resize, against crops whose pixels are written out by hand;
the ``auto`` rule and the forced float32."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

from chore_eval.fitting.fit_frame import camera_from_view
from chore_eval.fitting.method import ChoreOptions, _network, add_chore_arguments, network_precision
from chore_eval.geometry.camera import kinect_color_intrinsics
from chore_eval.model.checkpoint import load_checkpoint, save_checkpoint
from chore_eval.model.crop import training_crop
from chore_eval.model.inputs import prepare_test_view
from chore_eval.model.precision import choose_precision
from chore_eval.model.release_input import (
    release_crop_center,
    release_mask_union,
    release_network_input,
    resolve_test_input,
    slice_crop,
)
from chore_eval.model.variants import DIRECT_PERSPECTIVE

# A 16 × 20 image whose pixel (x, y) holds 10·y + x: a crop's values name the pixels it took.
IMAGE = (10 * np.arange(16)[:, None] + np.arange(20)[None, :]).astype(np.uint8)


def test_interior_crop_is_the_slice_round_c_minus_half_side_to_round_c_plus_half_side() -> None:
    # centre (10, 8), side 6: columns 7..12, rows 5..10.
    assert np.array_equal(slice_crop(IMAGE, np.array([10.0, 8.0]), 6.0), IMAGE[5:11, 7:13])
    # side 5: 7.5 and 12.5 round to even (8, 12), 5.5 and 10.5 to (6, 10): a 4-pixel crop.
    assert np.array_equal(slice_crop(IMAGE, np.array([10.0, 8.0]), 5.0), IMAGE[6:10, 8:12])


def test_border_crops_pad_with_zeros_and_drop_the_last_row_and_column() -> None:
    # centre (17, 8), side 6: columns 14..19 fit the image exactly, yet column 19 is not taken.
    crop = slice_crop(IMAGE, np.array([17.0, 8.0]), 6.0)
    assert crop.shape == (6, 6)
    assert np.array_equal(crop[:, :5], IMAGE[5:11, 14:19]) and not crop[:, 5].any()
    # centre (17, 13): the last row (15) is dropped too, and the crop runs past the corner.
    crop = slice_crop(IMAGE, np.array([17.0, 13.0]), 6.0)
    expected = np.zeros((6, 6), np.uint8)
    expected[:5, :5] = IMAGE[10:15, 14:19]
    assert np.array_equal(crop, expected)
    # centre (2, 2): one padded row and column before the image's first.
    crop = slice_crop(IMAGE, np.array([2.0, 2.0]), 6.0)
    assert np.array_equal(crop[1:, 1:], IMAGE[0:5, 0:5]) and not crop[0].any() and not crop[:, 0].any()


def test_centre_is_the_floor_of_the_exclusive_box_and_the_union_wraps_as_uint8() -> None:
    person = np.zeros((16, 20), np.uint8)
    person[3:7, 4:10] = 255  # x 4..9, y 3..6
    obj = np.zeros_like(person)
    assert release_crop_center(person, obj) == (7, 5)  # (4 + 10) // 2, (3 + 7) // 2
    assert tuple(training_crop(person > 127, obj > 127)[:2]) == (6.5, 4.5)  # the toolkit's centre
    # Two grey values whose uint8 sum wraps (200 + 100 = 44) are outside the release's union.
    person[12, 18], obj[12, 18] = 200, 100
    assert not release_mask_union(person, obj)[12, 18]
    assert release_crop_center(person, obj) == (7, 5)
    obj[12, 18] = 20  # 220: inside
    assert release_crop_center(person, obj) == ((4 + 19) // 2, (3 + 13) // 2)


def _behave_view() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 2048 × 1536 colour image (a pattern) and grey masks: the person box x 1000..1099, y 700..899
    at 255 with a grey (100) band x 1100..1149, the object at 255 in x 1050..1199, y 850..949."""
    yy, xx = np.mgrid[0:1536, 0:2048]
    color = np.stack([(xx * 7 + yy * 3) % 251, (xx * 5) % 241, (yy * 11) % 239], axis=-1).astype(np.uint8)
    person = np.zeros((1536, 2048), np.uint8)
    person[700:900, 1000:1100] = 255
    person[700:900, 1100:1150] = 100
    obj = np.zeros_like(person)
    obj[850:950, 1050:1200] = 255
    return color, person, obj


def test_release_input_on_a_behave_view_keeps_soft_masks_and_has_stated_pixels() -> None:
    color, person, obj = _behave_view()
    # Union box x 1000..1199, y 700..949: centre ((1000 + 1200) // 2, (700 + 950) // 2) = (1100, 825).
    # Zoom 0.5: side 600, columns 800..1399, rows 525..1124; at 600² the resize keeps every pixel.
    planes, crop = release_network_input(color, person, obj, 0.5, 600)
    assert planes.dtype == np.float32 and planes.shape == (5, 600, 600)
    assert np.array_equal(crop, [1100.0, 825.0, 600.0])
    rows, cols = slice(525, 1125), slice(800, 1400)
    assert np.array_equal(planes[3], (person[rows, cols] / 255.0).astype(np.float32))
    assert np.array_equal(planes[4], (obj[rows, cols] / 255.0).astype(np.float32))
    assert np.isclose(planes[3, 700 - 525, 1120 - 800], 100 / 255)  # the grey band stays grey
    inside = (person[rows, cols] > 127) | (obj[rows, cols] > 127)  # > 0.5 after / 255
    expected_rgb = (color[rows, cols] / 255.0) * inside[..., None]
    assert np.array_equal(planes[:3], expected_rgb.transpose(2, 0, 1).astype(np.float32))
    assert not planes[:3, 700 - 525, 1120 - 800].any()  # grey band (< 0.5): RGB zeroed
    # Zoom 1.5 (side 1800, columns 200..1999, rows -75..1724) at 600²: cv2's bilinear at a factor of 3
    # reads source pixel 3p + 1 exactly, no anti-aliasing.
    planes, crop = release_network_input(color, person, obj, 1.5, 600)
    assert np.array_equal(crop, [1100.0, 825.0, 1800.0])
    full = np.zeros((1800, 1800), np.uint8)
    full[75:75 + 1535, :] = person[0:1535, 200:2000]  # rows -75..-1 and the last image row are zeros
    assert np.array_equal(planes[3], (full[1::3, 1::3] / 255.0).astype(np.float32))


def test_mean_centre_moves_the_crop_onto_the_kinect_canvas_and_cuts_what_leaves_it() -> None:
    """A 2048 × 1536 photo (s = 1) whose person runs from row 100 to 1499: box centre (1100, 800),
    shifted by (1008, 995) − (1100, 800) = (−92, 195), so image rows from 1536 − 195 = 1341 on leave the
    canvas and come out zero."""
    color, person, obj = _behave_view()
    person[100:1500, 1000:1100] = 255
    behave, behave_crop = release_network_input(color, person, obj, 1.0, 1200)
    photo, photo_crop = release_network_input(color, person, obj, 1.0, 1200, mean_center=True)
    assert np.array_equal(behave_crop, [1100.0, 800.0, 1200.0])
    assert np.array_equal(photo_crop, behave_crop)  # the same square of the photo's pixels
    # Crop rows are image rows 200..1399: from crop row 1341 − 200 = 1141 on, nothing is left.
    assert np.array_equal(photo[:, :1141], behave[:, :1141])
    assert not photo[:, 1141:].any() and behave[3, 1141:].any() and behave[:3, 1141:].any()


def _view_inputs():
    from chore_eval.body import load_body_model

    model = load_body_model("free", "neutral")
    pose = np.zeros(model.pose_size)
    pose[0] = np.pi
    posed = model.pose_arrays(pose)
    verts = posed.vertices - posed.vertices.mean(axis=0) + np.array([0.05, 0.0, 2.2])
    b25 = np.asarray(model.body25(verts, posed.joints - posed.vertices.mean(axis=0) + [0.05, 0.0, 2.2]))
    K = kinect_color_intrinsics()
    uv = b25[:, :2] / b25[:, 2:] * np.diag(K)[:2] + K[:2, 2]
    return verts, b25, K, np.concatenate([uv * 1.0, np.full((25, 1), 0.9)], axis=1)


def test_prepare_test_view_release_gives_a_consistent_fit_camera() -> None:
    color, person, obj = _behave_view()
    verts, b25, K, openpose = _view_inputs()
    view = prepare_test_view(color, person, obj, K, openpose, verts, b25, 64, test_input="release")
    assert view.test_input == "release" and view.image.dtype == np.float32 and view.image.shape == (5, 64, 64)
    assert view.ratio == pytest.approx(1.0, rel=0.05)  # exact keypoints of a body with its mean at z0
    assert np.array_equal(view.crop[:2], [1100.0, 825.0])
    camera = camera_from_view(view)
    assert camera.ratio == pytest.approx(view.crop[2] / view.base_side)
    toolkit = prepare_test_view(color, person > 127, obj > 127, K, openpose, verts, b25, 64)
    assert toolkit.test_input == "toolkit" and toolkit.image.dtype == np.uint8
    assert set(np.unique(toolkit.image[3])) <= {0, 255}
    with pytest.raises(ValueError, match="depth-aware"):
        prepare_test_view(color, person, obj, K, openpose, verts, b25, 64, variant=DIRECT_PERSPECTIVE,
                          test_input="release")


def test_auto_rule_option_and_float32() -> None:
    assert resolve_test_input("auto", "chore-release") == "release"
    assert resolve_test_input("auto", "toolkit") == "toolkit"
    assert resolve_test_input("toolkit", "chore-release") == "toolkit"
    assert resolve_test_input("release", "toolkit") == "release"
    with pytest.raises(ValueError, match="test input"):
        resolve_test_input("paper", "toolkit")
    assert network_precision("release", "auto") == "float32"
    assert network_precision("release", "float32") == "float32"
    assert network_precision("toolkit", "auto") == "auto"
    assert network_precision("toolkit", "bfloat16") == "bfloat16"
    with pytest.raises(ValueError, match="float32"):
        network_precision("release", "bfloat16")
    parser = argparse.ArgumentParser()
    add_chore_arguments(parser)
    assert parser.parse_args([]).chore_test_input == "auto"
    assert parser.parse_args(["--chore-test-input", "release"]).chore_test_input == "release"
    with pytest.raises(SystemExit):
        parser.parse_args(["--chore-test-input", "paper"])
    assert ChoreOptions().test_input == "auto"
    with pytest.raises(ValueError, match="--chore-test-input"):
        ChoreOptions(test_input="paper")
    with pytest.raises(ValueError, match="runs in float32"):
        ChoreOptions(test_input="release", precision="bfloat16")


def test_auto_follows_the_checkpoint_and_release_weights_run_in_float32(tiny_checkpoint, tmp_path) -> None:
    state = load_checkpoint(tiny_checkpoint)
    assert state["config"]["weights_format"] == "toolkit"
    config = {**state["config"], "weights_format": "chore-release"}
    release_like = save_checkpoint(tmp_path / "release_like.pt", {**state, "config": config})
    auto = choose_precision("auto", torch.device("cpu")).precision
    toolkit = _network(str(tiny_checkpoint), "cpu", "auto", "auto")
    assert toolkit.test_input == "toolkit" and toolkit.predictor.precision.precision == auto
    release = _network(str(release_like), "cpu", "auto", "auto")
    assert release.test_input == "release" and release.predictor.precision.precision == "float32"
    forced = _network(str(tiny_checkpoint), "cpu", "auto", "release")
    assert forced.test_input == "release" and forced.predictor.precision.precision == "float32"
    assert _network(str(release_like), "cpu", "auto", "toolkit").test_input == "toolkit"


@pytest.mark.slow
def test_run_with_the_release_input_records_it(synth_root, tiny_checkpoint, tmp_path) -> None:
    """``chore-eval run --method chore --chore-test-input release`` on a BEHAVE-format tree: it fits,
    writes the predictions, and the record says which input and precision the network had."""
    import json

    from chore_eval.cli.eval import main as eval_main

    pred = tmp_path / "pred"
    assert eval_main(["run", "--method", "chore", str(synth_root), "-o", str(pred), "--chore-checkpoint",
                      str(tiny_checkpoint), "--chore-human-steps", "2,2,3", "--chore-object-steps", "2,2,2",
                      "--chore-test-input", "release", "--workers", "1"]) == 0
    records = sorted(pred.rglob("k1.chore.json"))
    assert records
    checkpoint = json.loads(records[0].read_text())["checkpoint"]
    assert checkpoint["test_input"] == "release" and checkpoint["precision"]["precision"] == "float32"
    assert (records[0].parent / "k1.object.pkl").is_file()


@pytest.mark.slow
def test_photos_with_the_release_input(synth_root, tiny_checkpoint, tmp_path) -> None:
    """``--images`` with ``--chore-test-input release``: photos (not at BEHAVE's size, CHORE's camera
    rule) are brought to BEHAVE's colour space and the mean crop centre, fitted and written."""
    import json

    from chore_eval.behave.demo_layout import find_demo_images
    from chore_eval.cli.eval import main as eval_main

    photos = tmp_path / "photos"
    assert eval_main(["export-demo-layout", str(synth_root), "-o", str(photos), "--split", "all",
                      "--person-margin", "0.3", "--scale", "0.9"]) == 0
    view = json.loads((photos / "export.json").read_text())["views"][0]
    assert tuple(view["image_size"]) not in {(2048, 1536), (1536, 2048)}
    out = tmp_path / "chore"
    assert eval_main(["run", "--method", "chore", "--images", str(photos / view["folder"]), "--object",
                      view["category"], "-o", str(out), "--workers", "1", "--no-render", "--chore-checkpoint",
                      str(tiny_checkpoint), "--chore-human-steps", "2,2,2", "--chore-object-steps", "2,2,2",
                      "--chore-test-input", "release"]) == 0
    image = find_demo_images(photos / view["folder"])[0]
    fit = json.loads((out / image.name / "k1.chore.json").read_text())
    assert fit["checkpoint"]["test_input"] == "release"
