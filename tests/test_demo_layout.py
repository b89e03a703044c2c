"""Photos in CHORE's demo layout: the reader and its one-line errors, CHORE's camera rule, the exporter."""

from __future__ import annotations

import json

import numpy as np
import pytest

from chore_eval.behave import BehaveFormatError, BehaveRoot
from chore_eval.behave.demo_export import crop_and_scale, export_demo_layout
from chore_eval.behave.demo_layout import (
    DemoImage,
    NotDemoLayoutError,
    find_demo_images,
    image_camera,
    mask_union_center,
    parse_intrinsics,
    read_demo_view,
)
from chore_eval.behave.templates import TemplateLibrary
from chore_eval.behave.writer import write_view
from chore_eval.geometry.camera import (
    BEHAVE_MEAN_CROP_CENTER,
    chore_image_intrinsics,
    kinect_color_intrinsics,
    project,
)
from chore_eval.synth.procedural import PROCEDURAL_TEMPLATES

W, H = 160, 120


def _write_image(folder, size=(W, H), joints=75):
    w, h = size
    person = np.zeros((h, w), bool)
    person[20:100, 40:70] = True
    obj = np.zeros((h, w), bool)
    obj[50:80, 65:110] = True
    openpose = np.zeros((25, 3))
    openpose[:, :2] = [55, 60]
    openpose[:, 2] = 0.9
    write_view(folder, 1, color=np.full((h, w, 3), 90, np.uint8), person_mask=person, obj_mask=obj,
               openpose=openpose, mocap={"pose": np.zeros(72), "betas": np.zeros(10)})
    # the demo layout's name for the visible object mask
    (folder / "k1.obj_rend_mask.jpg").rename(folder / "k1.obj_mask.jpg")
    if joints != 75:
        (folder / "k1.color.json").write_text(json.dumps({"body_joints": [1.0] * joints}))
    return folder


def test_reader_finds_folders_and_reads_every_file(tmp_path):
    _write_image(tmp_path / "b")
    _write_image(tmp_path / "a")
    (tmp_path / "notes").mkdir()  # not an image folder: ignored
    images = find_demo_images(tmp_path)
    assert [i.name for i in images] == ["a", "b"]
    view = read_demo_view(images[0])
    assert view.size == (W, H) and view.person_mask.sum() == 80 * 30 and view.obj_mask.sum() == 30 * 45
    assert view.openpose.shape == (25, 3) and view.pose.shape == (72,) and view.mocap_mesh is None
    assert images[0].file("obj_mask").name == "k1.obj_mask.jpg"
    assert [i.name for i in find_demo_images(tmp_path / "a")] == ["a"]  # one image folder itself
    with pytest.raises(NotDemoLayoutError, match="no image folders"):
        find_demo_images(tmp_path / "notes")


@pytest.mark.parametrize("damage, expected", [
    (lambda f: (f / "k1.color.json").unlink(), "missing .*k1.color.json$"),
    (lambda f: (f / "k1.color.jpg").write_bytes(b"\xff\xd8\xffnot really"),
     "unreadable .*k1.color.jpg: not a decodable"),
    (lambda f: (f / "k1.mocap.json").write_text("{"), "unreadable .*k1.mocap.json: invalid JSON"),
    (lambda f: (f / "k1.mocap.json").write_text('{"pose": [0], "betas": []}'),
     r"wrong shape .*k1.mocap.json: 'pose'"),
])
def test_bad_files_give_one_line_errors_naming_the_file(tmp_path, damage, expected):
    folder = _write_image(tmp_path / "img")
    damage(folder)
    with pytest.raises(BehaveFormatError, match=expected) as info:
        read_demo_view(DemoImage("img", folder))
    assert "\n" not in str(info.value)


def test_mask_of_another_size_and_short_keypoints_are_errors(tmp_path):
    big = _write_image(tmp_path / "big", size=(2 * W, 2 * H))
    small = _write_image(tmp_path / "small")
    (big / "k1.person_mask.jpg").replace(small / "k1.person_mask.jpg")
    with pytest.raises(BehaveFormatError, match=r"wrong shape .*k1.person_mask.jpg: mask is 320×240, the "
                                                r"colour image 160×120"):
        read_demo_view(DemoImage("small", small))
    short = _write_image(tmp_path / "short", joints=74)
    with pytest.raises(BehaveFormatError, match=r"wrong shape .*k1.color.json: 'body_joints' has shape "
                                                r"\(74,\), expected \(75,\)"):
        read_demo_view(DemoImage("short", short))


def test_unknown_category_names_the_choices(tmp_path):
    with pytest.raises(ValueError, match="unknown object category 'sofa'.*boxlarge"):
        TemplateLibrary(builtin=PROCEDURAL_TEMPLATES).template("sofa")
    folder = tmp_path / "objects" / "sofa"
    folder.mkdir(parents=True)
    with pytest.raises(ValueError, match="unknown object category 'chair'.*sofa"):
        TemplateLibrary(tmp_path).template("chair")
    assert len(TemplateLibrary(builtin=PROCEDURAL_TEMPLATES).template("boxmedium").vertices) > 8


@pytest.mark.parametrize("size", [(640, 480), (1920, 1080), (480, 640), (500, 500)])
def test_chore_camera_rule_is_the_release_mapping(size):
    """A pixel u of the photo is s·u − c + m in the Kinect image (data/test_data.py, use_mean_center)."""
    rng = np.random.default_rng(0)
    center = (int(size[0] * 0.45), int(size[1] * 0.55))
    K = chore_image_intrinsics(size, center)
    s = 2048 / size[0] if size[0] > size[1] else 1536 / size[1]
    c = np.round(s * np.asarray(center, float))
    points = rng.uniform([-0.5, -0.8, 1.8], [0.5, 0.8, 3.5], (50, 3))
    in_kinect = project(points, kinect_color_intrinsics())
    assert np.allclose(s * project(points, K) - c + np.asarray(BEHAVE_MEAN_CROP_CENTER), in_kinect, atol=1e-9)


def test_mask_union_center_is_the_release_integer_centre():
    person = np.zeros((10, 20), bool)
    person[2:5, 3:8] = True  # columns 3..7, rows 2..4
    obj = np.zeros((10, 20), bool)
    obj[6:9, 10:12] = True  # columns 10..11, rows 6..8
    assert mask_union_center(person, obj) == ((3 + 12) // 2, (2 + 9) // 2)
    assert mask_union_center(np.zeros((4, 4), bool), np.zeros((4, 4), bool)) is None


def test_image_camera_rule_and_override(tmp_path):
    view = read_demo_view(DemoImage("img", _write_image(tmp_path / "img")))
    camera = image_camera(view)
    assert camera.rule == "chore" and camera.box_center == mask_union_center(view.person_mask, view.obj_mask)
    assert np.allclose(camera.K, chore_image_intrinsics((W, H), camera.box_center))
    assert camera.to_json()["resize_scale"] == pytest.approx(2048 / W)
    given = image_camera(view, parse_intrinsics("200,201,80.5,60"))
    assert given.rule == "intrinsics" and given.K[1, 1] == 201 and given.K[0, 2] == 80.5
    for bad in ("1,2,3", "a,b,c,d", "0,1,2,3"):
        with pytest.raises(ValueError, match="--intrinsics"):
            parse_intrinsics(bad)


def test_crop_and_scale_keeps_projections_consistent(tmp_path):
    view = read_demo_view(DemoImage("img", _write_image(tmp_path / "img")))
    K = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
    out, K_new = crop_and_scale(view, K, (30, 10, 120, 110), 1.5)
    assert out.size == (135, 150)
    points = np.array([[0.1, 0.2, 2.0], [-0.3, 0.0, 3.0]])
    uv, uv_new = project(points, K), project(points, K_new)
    assert np.allclose(uv_new, 1.5 * (uv - [30, 10] + 0.5) - 0.5)
    seen = view.openpose[:, 2] > 0
    assert np.allclose(out.openpose[seen, :2], 1.5 * (view.openpose[seen, :2] - [30, 10] + 0.5) - 0.5)
    assert out.person_mask.sum() == pytest.approx(view.person_mask.sum() * 1.5**2, rel=0.1)


@pytest.mark.slow
def test_export_demo_layout_round_trips_the_views(synth_root, tmp_path):
    out = tmp_path / "demo"
    result = export_demo_layout(synth_root, out, split="all", kinect=1)
    root = BehaveRoot(synth_root)
    frames = [(s, f) for s in root.sequences() for f in s.frames()]
    assert len(result.written) == len(frames) and not result.failures
    images = find_demo_images(out)
    assert [i.name for i in images] == sorted(f"{s.name}_{f.name}" for s, f in frames)
    manifest = {v["folder"]: v for v in json.loads((out / "export.json").read_text())["views"]}
    for image in images:
        entry = manifest[image.name]
        seq = root.sequence(entry["sequence"])
        source = read_demo_view(DemoImage("src", seq.frame(entry["frame"]).path, 1))
        exported = read_demo_view(image)
        assert np.array_equal(exported.color, source.color)  # copied byte for byte
        assert np.array_equal(exported.obj_mask, source.obj_mask)
        assert np.array_equal(exported.openpose, source.openpose)
        assert (image.path / "k1.mocap.ply").is_file()
        K = root.calibration(seq, 1).color_K_for(source.size)
        assert np.allclose(entry["intrinsics"], [K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
    cropped = export_demo_layout(synth_root, tmp_path / "cropped", split="all", person_margin=0.2, scale=1.5)
    sizes = {tuple(v["image_size"]) for v in cropped.written}
    assert len(sizes) > 1 and any(w < h for w, h in sizes)  # photos of other sizes and shapes
