"""Every mask is checked against its colour image and calibration on every path: chore-eval run on a
BEHAVE tree, the scorer's visibility, chore-prep's items (one check, in chore_eval.behave.views)."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pandas as pd
import pytest

from chore_eval.behave import BehaveFormatError, BehaveRoot
from chore_eval.behave.readers import read_image_size
from chore_eval.behave.views import read_view_masks
from chore_eval.cli.eval import main
from tests.fixtures.behave_tree import BOX, frame_names, write_small_behave_tree


@pytest.fixture(scope="module")
def master(tmp_path_factory):
    return write_small_behave_tree(tmp_path_factory.mktemp("gt") / "behave")


@pytest.fixture
def tree(master, tmp_path):
    return shutil.copytree(master, tmp_path / "behave")


def _resize(path, size):
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(path), cv2.resize(image, size, interpolation=cv2.INTER_NEAREST))


def _view(tree, kind, frame_index=0):
    frame = BehaveRoot(tree).sequence(BOX).frame(frame_names(tree, BOX)[frame_index])
    return frame, frame.view_file(kind, 1)


def test_image_size_from_the_header_matches_the_decoded_image(master, tmp_path):
    _, color = _view(master, "color")
    assert read_image_size(color) == cv2.imread(str(color)).shape[1::-1]
    png = tmp_path / "a.png"
    cv2.imwrite(str(png), np.zeros((7, 11), np.uint8))
    assert read_image_size(png) == (11, 7)


@pytest.mark.parametrize("kind", ["person_mask", "obj_mask"])
def test_a_mask_of_another_size_is_an_error_named_after_that_mask(tree, kind):
    frame, path = _view(tree, kind)
    w, h = read_image_size(path)
    _resize(path, (w // 2, h // 2))
    with pytest.raises(BehaveFormatError, match=rf"wrong shape .*{path.name}: mask is {w // 2}×{h // 2}, the "
                                                rf"colour image {w}×{h}"):
        read_view_masks(frame, 1)


def test_run_on_a_tree_with_resized_masks_fails_those_views(tree, tmp_path, capsys):
    frame, person = _view(tree, "person_mask")
    _, obj = _view(tree, "obj_mask")
    w, h = read_image_size(person)
    for path in (person, obj):  # both masks resized alike: they agree with each other, not with the image
        _resize(path, (w // 2, h // 2))
    out = tmp_path / "pred"
    assert main(["run", "--method", "naive", str(tree), "-o", str(out), "--split", "all",
                 "--workers", "1"]) == 0
    failures = json.loads((out / "run.json").read_text())["failures"]
    assert [f["frame"] for f in failures] == [frame.name]
    assert f"{person.name}: mask is {w // 2}×{h // 2}, the colour image {w}×{h}" in failures[0]["reason"]


def test_an_image_of_another_aspect_ratio_than_the_calibration_is_an_error(tree):
    frame, color = _view(tree, "color")
    w, h = read_image_size(color)
    for kind in ("color", "person_mask", "obj_mask"):
        _resize(frame.view_file(kind, 1), (w, h // 2))
    with pytest.raises(BehaveFormatError, match=rf"{color.name}: image is {w}×{h // 2}, the calibrated "
                                                r"colour camera .* \(another aspect ratio\)"):
        read_view_masks(frame, 1, BehaveRoot(tree).calibration(BehaveRoot(tree).sequence(BOX), 1))


def test_the_scorer_reports_a_visible_mask_of_another_size_than_the_full_mask(tree, tmp_path):
    pred = tmp_path / "pred"
    assert main(["run", "--method", "mocap", str(tree), "-o", str(pred), "--split", "all",
                 "--workers", "1"]) == 0
    frame, visible = _view(tree, "obj_mask")
    w, h = read_image_size(visible)
    _resize(visible, (w // 2, h // 2))
    out = tmp_path / "score"
    assert main(["score", str(pred), "--gt", str(tree), "--split", "all", "--no-joints", "--workers", "1",
                 "-o", str(out)]) == 0
    rows = pd.read_csv(out / "frames.csv").set_index(["sequence", "frame"])
    row = rows.loc[(BOX, frame.name)]
    assert row["status"] == "gt_error"
    assert f"{visible.name}: mask is {w // 2}×{h // 2}, the full mask k1.obj_rend_full" in row["message"]
