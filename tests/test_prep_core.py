"""Pure parts of chore-prep: variants, query points, labels, crop, the item file."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from trimesh.triangles import closest_point

from chore_eval.common.rng import keyed_rng
from chore_eval.geometry.camera import kinect_color_intrinsics, project
from chore_eval.geometry.pca import pca_axes
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.model.crop import network_input, to_crop_pixels, training_crop
from chore_eval.model.items import (
    ITEM_FORMAT_VERSION,
    ITEM_KEYS,
    ItemFormatError,
    ItemVersionError,
    item_path,
    iter_items,
    list_items,
    load_item,
    write_item,
)
from chore_eval.model.variants import (
    DEPTH_AWARE,
    DIRECT_PERSPECTIVE,
    VARIANTS,
    WEAK_PERSPECTIVE,
    parse_variants,
    scale_skip_reason,
    variant_transform,
)
from preprocessing.labels import nearest_vertex_labels, unsigned_distances
from preprocessing.queries import sample_query_points, uniform_count
from preprocessing.targets import QuerySettings, ViewGeometry, parse_counts, variant_targets


def _scene(seed: int = 0, depth: float = 3.1) -> ViewGeometry:
    rng = np.random.default_rng(seed)
    human = trimesh.creation.capsule(height=1.2, radius=0.25, count=[12, 12])
    human.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    hv = np.asarray(human.vertices) + [0.3, -0.1, depth]
    box = trimesh.creation.box(extents=[0.5, 0.3, 0.2])
    R = axis_angle_to_matrix(rng.normal(size=3))
    ov = np.asarray(box.vertices) @ R.T + [0.8, 0.2, depth - 0.2]
    labels = (np.arange(len(hv)) * 7) % 14
    return ViewGeometry(
        human_vertices=hv,
        human_faces=np.asarray(human.faces),
        part_labels=labels,
        object_vertices=ov,
        object_faces=np.asarray(box.faces),
        body_center=np.array([0.3, 0.05, depth]),
        object_rotation=R,
    )


# --- variants ------------------------------------------------------------------------------------


def test_depth_aware_puts_centre_at_z0_and_keeps_every_pixel():
    geometry = _scene(depth=3.4)
    K = kinect_color_intrinsics()
    scale, shift = variant_transform(DEPTH_AWARE, geometry.body_center, z0=2.2)
    assert scale == pytest.approx(2.2 / 3.4) and np.all(shift == 0)
    for vertices in (geometry.human_vertices, geometry.object_vertices):
        moved = scale * vertices + shift
        before, after = project(vertices, K), project(moved, K)
        np.testing.assert_allclose(after, before, rtol=1e-6)
    centre = scale * geometry.body_center + shift
    assert centre[2] == pytest.approx(2.2, abs=1e-12)


def test_perspective_variants_differ_as_stated():
    geometry = _scene(depth=3.4)
    K = kinect_color_intrinsics()
    scale, shift = variant_transform(DIRECT_PERSPECTIVE, geometry.body_center)
    assert scale == 1.0 and np.all(shift == 0)
    scale, shift = variant_transform(WEAK_PERSPECTIVE, geometry.body_center, z0=2.2)
    assert scale == 1.0
    np.testing.assert_allclose(shift, [0.0, 0.0, 2.2 - 3.4])
    moved = geometry.human_vertices + shift
    np.testing.assert_allclose(moved[:, :2], geometry.human_vertices[:, :2])  # x, y kept
    assert (geometry.body_center + shift)[2] == pytest.approx(2.2)
    # A translation along z changes the pixels (the ablation's broken alignment).
    assert np.abs(project(moved, K) - project(geometry.human_vertices, K)).max() > 10


def test_skip_rule_and_bad_centre():
    assert scale_skip_reason(0.6) is None and scale_skip_reason(1.5) is None
    assert "0.590" in scale_skip_reason(0.59) and "outside [0.6, 1.5]" in scale_skip_reason(1.51)
    with pytest.raises(ValueError, match="not in front"):
        variant_transform(DEPTH_AWARE, np.array([0.0, 0.0, -1.0]))
    with pytest.raises(ValueError, match="unknown variant"):
        variant_transform("orthographic", np.array([0.0, 0.0, 2.0]))
    assert parse_variants("all") == list(VARIANTS)
    assert parse_variants("weak-perspective,depth-aware") == [DEPTH_AWARE, WEAK_PERSPECTIVE]
    with pytest.raises(ValueError):
        parse_variants("depth")
    assert parse_counts("10,20,30") == (10, 20, 30)
    with pytest.raises(ValueError):
        parse_counts("10,x")


# --- query points --------------------------------------------------------------------------------


def test_query_noise_has_the_stated_sigmas_and_box_points():
    # A large plane at z = 2: the distance of a noisy point to it is |noise_z| whose mean is σ·√(2/π).
    plane_v = np.array([[-5, -5, 2], [5, -5, 2], [5, 5, 2], [-5, 5, 2]], dtype=float)
    plane_f = np.array([[0, 1, 2], [0, 2, 3]])
    counts, sigmas = (4000, 5000, 6000), (0.08, 0.02, 0.003)
    points, sets = sample_query_points(plane_v, plane_f, np.random.default_rng(3), counts, sigmas)
    assert points.shape == (sum(counts) + sum(uniform_count(c) for c in counts), 3)
    start = 0
    for index, (count, sigma) in enumerate(zip(counts, sigmas, strict=True)):
        block = slice(start, start + count + uniform_count(count))
        assert np.all(sets[block] == index)
        noisy = points[start : start + count]
        assert np.abs(noisy[:, 2] - 2).mean() == pytest.approx(sigma * np.sqrt(2 / np.pi), rel=0.05)
        uniform = points[start + count : block.stop]
        assert len(uniform) == round(0.01 * count)
        assert np.all(uniform >= [-3, -0.9, 0.2]) and np.all(uniform <= [3, 1.8, 4.0])
        start = block.stop


def test_query_points_are_seeded_per_item_and_follow_the_transform():
    g = _scene()
    v, f = g.human_vertices, g.human_faces
    a, _ = sample_query_points(v, f, keyed_rng(7, "seq", "t0001.000", 1), (300, 300, 300))
    b, _ = sample_query_points(v, f, keyed_rng(7, "seq", "t0001.000", 1), (300, 300, 300))
    c, _ = sample_query_points(v, f, keyed_rng(7, "seq", "t0001.000", 2), (300, 300, 300))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    shift = np.array([0.0, 0.0, -0.9])
    d, sets = sample_query_points(v, f, keyed_rng(7, "seq", "t0001.000", 1), (300, 300, 300), shift=shift)
    uniform = np.zeros(len(a), bool)
    for k in range(3):
        uniform[np.flatnonzero(sets == k)[300:]] = True
    np.testing.assert_allclose(d[~uniform], a[~uniform] + shift, atol=1e-12)
    np.testing.assert_array_equal(d[uniform], a[uniform])  # the box lives in the variant's frame


# --- labels ----------------------------------------------------------------------------------------


def _reference_udf(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Brute force: trimesh's closest point on every triangle, minimum over triangles."""
    tri = vertices[faces]
    best = np.full(len(points), np.inf)
    for start in range(0, len(points), 200):
        p = points[start : start + 200]
        pp = np.repeat(p, len(tri), axis=0)
        tt = np.tile(tri, (len(p), 1, 1))
        d = np.linalg.norm(closest_point(tt, pp) - pp, axis=1).reshape(len(p), len(tri))
        best[start : start + 200] = d.min(axis=1)
    return best


def test_udfs_equal_an_independent_brute_force_distance():
    g = _scene()
    rng = np.random.default_rng(0)
    points = rng.uniform([-0.5, -1, 2.3], [1.5, 1, 4.0], size=(600, 3))
    for vertices, faces in ((g.human_vertices, g.human_faces), (g.object_vertices, g.object_faces)):
        ours = unsigned_distances(points, vertices, faces)
        assert ours.dtype == np.float32
        np.testing.assert_allclose(ours, _reference_udf(points, vertices, faces), atol=2e-6)


def test_part_labels_are_those_of_the_nearest_body_vertex():
    g = _scene()
    rng = np.random.default_rng(1)
    points = g.human_vertices[rng.integers(0, len(g.human_vertices), 500)] + rng.normal(0, 0.05, (500, 3))
    labels, distance = nearest_vertex_labels(points, g.human_vertices, g.part_labels)
    gaps = np.linalg.norm(points[:, None] - g.human_vertices[None], axis=2)
    brute = gaps.argmin(axis=1)
    np.testing.assert_array_equal(labels, g.part_labels[brute])
    np.testing.assert_allclose(distance, gaps.min(axis=1), rtol=1e-12)
    with pytest.raises(ValueError):
        nearest_vertex_labels(points, g.human_vertices, g.part_labels[:-1])


def test_pca_axes_are_orthonormal_and_transform_invariant():
    g = _scene()
    ours = pca_axes(g.object_vertices)
    np.testing.assert_allclose(ours @ ours.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(pca_axes(0.7 * g.object_vertices + [0, 0, 1.2]), ours, atol=1e-10)


def test_variant_targets_shapes_and_consistency():
    g = _scene()
    settings = QuerySettings(counts=(200, 300, 400))
    out = {v: variant_targets(g, v, keyed_rng(0, "s", "f", 1), queries=settings) for v in VARIANTS}
    for v, t in out.items():
        n = 900 + 2 + 3 + 4
        assert t["points"].shape == (n, 3) and t["points"].dtype == np.float32
        assert t["udf_human"].shape == t["udf_object"].shape == t["parts"].shape == (n,)
        np.testing.assert_allclose(t["body_center"], t["scale"] * g.body_center + t["shift"])
        obj = t["scale"] * g.object_vertices + t["shift"]
        np.testing.assert_allclose(t["object_offset"], obj.mean(0) - t["body_center"], atol=1e-12)
        np.testing.assert_allclose(t["object_rotation"], g.object_rotation)
        if v != DIRECT_PERSPECTIVE:
            assert t["body_center"][2] == pytest.approx(2.2)
    # Depth-aware distances scale with the frame: a surface point's UDF ≈ 0 in every variant.
    da = out[DEPTH_AWARE]
    near = da["point_set"] == 2
    assert np.median(np.minimum(da["udf_human"], da["udf_object"])[near]) < 0.003


# --- crop ------------------------------------------------------------------------------------------


def test_training_crop_side_scales_with_width():
    person = np.zeros((1536, 2048), bool)
    obj = np.zeros_like(person)
    person[400:900, 700:901] = True
    obj[800:1001, 1000:1101] = True
    np.testing.assert_allclose(training_crop(person, obj), [900.0, 700.0, 1200.0])
    small = person[::4, ::4], obj[::4, ::4]
    assert training_crop(*small)[2] == pytest.approx(300.0)
    assert training_crop(person, np.zeros_like(obj))[0] == pytest.approx(800.0)
    with pytest.raises(ValueError, match="both empty"):
        training_crop(np.zeros_like(obj), np.zeros_like(obj))


def test_network_input_channels_and_alignment():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    person = np.zeros((480, 640), bool)
    obj = np.zeros_like(person)
    person[100:300, 200:300] = True
    obj[250:350, 280:420] = True
    crop = training_crop(person, obj)
    out = network_input(rgb, person, obj, crop, resolution=128)
    assert out.shape == (5, 128, 128) and out.dtype == np.uint8
    assert set(np.unique(out[3:])) <= {0, 255}
    background = (out[3] == 0) & (out[4] == 0)
    assert background.any() and np.all(out[:3][:, background] == 0)
    # The person box's centre lands where to_crop_pixels puts it.
    ys, xs = np.nonzero(out[3])
    expected = to_crop_pixels(np.array([249.5, 199.5]), crop, 128)
    np.testing.assert_allclose([xs.mean(), ys.mean()], expected, atol=1.0)
    # Identity crop at full resolution reproduces the masked image exactly.
    square = rgb[:480, :480]
    full = network_input(square, person[:, :480], obj[:, :480], np.array([239.5, 239.5, 480.0]), 480)
    union = person[:, :480] | obj[:, :480]
    np.testing.assert_array_equal(full[:3].transpose(1, 2, 0), np.where(union[..., None], square, 0))
    np.testing.assert_array_equal(full[3] > 0, person[:, :480])


# --- item file -------------------------------------------------------------------------------------


def _item(n: int = 50, r: int = 16) -> dict:
    rng = np.random.default_rng(0)
    return {
        "points": rng.normal(size=(n, 3)).astype(np.float32),
        "udf_human": rng.random(n).astype(np.float32),
        "udf_object": rng.random(n).astype(np.float32),
        "parts": rng.integers(0, 14, n).astype(np.uint8),
        "point_set": rng.integers(0, 3, n).astype(np.uint8),
        "sigmas": np.array([0.08, 0.02, 0.003]),
        "scale": np.float64(0.9),
        "shift": np.zeros(3),
        "body_center": np.array([0.0, 0.1, 2.2]),
        "object_offset": np.array([0.3, 0.0, 0.1]),
        "object_rotation": np.eye(3),
        "pca_axes": np.eye(3),
        "crop": np.array([100.0, 120.0, 300.0]),
        "image": rng.integers(0, 256, (5, r, r), dtype=np.uint8),
        "K": kinect_color_intrinsics(),
    }


def test_item_roundtrip_listing_and_split(tmp_path):
    item = _item()
    for seq, frame, k in (("s2", "t0002.000", 1), ("s1", "t0001.000", 3), ("s1", "t0001.000", 0)):
        write_item(item_path(tmp_path, DEPTH_AWARE, seq, frame, k), item)
    (tmp_path / DEPTH_AWARE / "s1" / "t0001.000" / ".tmp-k2.npz.abc.npz").write_bytes(b"partial")
    back = load_item(item_path(tmp_path, DEPTH_AWARE, "s1", "t0001.000", 0))
    assert set(back) == set(ITEM_KEYS)
    for key in ITEM_KEYS:
        np.testing.assert_array_equal(back[key], item[key])
    refs = list_items(tmp_path, DEPTH_AWARE)
    assert [(r.sequence, r.kinect) for r in refs] == [("s1", 0), ("s1", 3), ("s2", 1)]
    (tmp_path / "split.json").write_text('{"train": ["s2"], "test": ["s1"]}')
    loaded = list(iter_items(tmp_path, DEPTH_AWARE, split="train"))
    assert [(x["sequence"], x["frame"], x["kinect"]) for x in loaded] == [("s2", "t0002.000", 1)]
    with pytest.raises(ItemFormatError, match="no split"):
        list_items(tmp_path, DEPTH_AWARE, split="val")


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.pop("pca_axes"), "missing key"),
        (lambda d: d.update(udf_human=d["udf_human"][:-1]), "udf_human has shape"),
        (lambda d: d.update(parts=np.full(50, 14)), "parts has labels"),
        (lambda d: d.update(points=np.full((50, 3), np.nan, np.float32)), "non-finite"),
        (lambda d: d.update(image=np.zeros((5, 16, 8), np.uint8)), "image has shape"),
    ],
)
def test_item_validation_names_file_and_problem(tmp_path, change, message):
    item = _item()
    change(item)
    with pytest.raises(ItemFormatError, match=message):
        write_item(tmp_path / "k0.npz", item)
    assert not (tmp_path / "k0.npz").exists()


def test_items_carry_their_format_version_and_older_ones_are_refused(tmp_path):
    path = tmp_path / "k1.npz"
    write_item(path, _item())
    with np.load(path) as data:
        assert int(data["format_version"]) == ITEM_FORMAT_VERSION == 2
        arrays = {key: data[key] for key in data.files if key != "format_version"}
    np.savez(path, **arrays)  # what chore-prep wrote before format 2: no format_version key
    with pytest.raises(ItemVersionError, match=r"k1\.npz: item format 1, this toolkit reads format 2 "
                       r"\(format 2: pca_axes now use the data-based PCA sign rule.*re-run chore-prep"):
        load_item(path)
    np.savez(path, **arrays, format_version=np.int64(3))
    with pytest.raises(ItemVersionError, match="item format 3") as error:
        load_item(path)
    assert error.value.version == 3


def test_truncated_item_is_reported(tmp_path):
    path = tmp_path / "k1.npz"
    write_item(path, _item())
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ItemFormatError, match=r"k1\.npz: unreadable"):
        load_item(path)
    with pytest.raises(ItemFormatError, match="missing"):
        load_item(tmp_path / "k9.npz")
