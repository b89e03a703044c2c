"""Pictures of reconstructions: overlays against exact ray-cast masks, contact marks, side views, glTF files,
one colour per method in the report plots."""

from __future__ import annotations

import numpy as np
import pytest

from chore_eval.geometry.distances import MeshQuery
from chore_eval.metrics import PROTOCOLS, Reconstruction
from chore_eval.render.colors import KNOWN_METHODS, TAB10, Palette, method_colors
from chore_eval.render.gltf import read_scene_glb, reconstruction_meshes, spheres, write_scene_glb
from chore_eval.render.pictures import (
    OVERLAY_OPACITY,
    overlay_picture,
    render_reconstruction,
    side_camera,
    side_picture,
)
from chore_eval.synth.procedural import build_template

K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])
SIZE = (320, 240)
RED, BLUE = (0.9, 0.1, 0.1), (0.1, 0.2, 0.9)


def _mesh(name: str, offset) -> tuple[np.ndarray, np.ndarray]:
    t = build_template(name)
    return t.vertices - t.vertices.mean(axis=0) + np.asarray(offset, dtype=float), t.faces


@pytest.fixture(scope="module")
def scene() -> Reconstruction:
    """A 'human' (the tall trash bin) partly in front of a box, both well inside the picture."""
    human_v, human_f = _mesh("trashbin", (-0.12, 0.0, 2.2))
    obj_v, obj_f = _mesh("boxlarge", (0.15, 0.05, 2.8))
    return Reconstruction(body_vertices=human_v, body_faces=human_f, object_vertices=obj_v,
                          object_faces=obj_f)


def _exact_depth(vertices, faces, K, size) -> np.ndarray:
    """Hit depth of each pixel centre's ray (inf on a miss), through MeshQuery (not the renderer's scene)."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    dirs = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    t, _ = MeshQuery(vertices, faces).cast_rays(np.zeros_like(dirs), dirs)
    return t.reshape(h, w)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_overlay_object_pixels_match_the_exact_visible_silhouette(scene):
    background = np.full((SIZE[1], SIZE[0], 3), 128, dtype=np.uint8)
    picture = overlay_picture(background, K, scene, Palette(human=BLUE, object=RED)).astype(float) / 255
    r, g, b = picture[..., 0], picture[..., 1], picture[..., 2]
    object_pixels = r - np.maximum(g, b) > 0.08
    human_pixels = b - np.maximum(r, g) > 0.08
    human_t = _exact_depth(scene.body_vertices, scene.body_faces, K, SIZE)
    object_t = _exact_depth(scene.object_vertices, scene.object_faces, K, SIZE)
    visible_object = np.isfinite(object_t) & (object_t < human_t)
    assert visible_object.sum() > 2000 and np.isfinite(human_t).sum() > 2000
    assert (np.isfinite(object_t) & ~visible_object).sum() > 300  # the human hides part of the box
    assert _iou(object_pixels, visible_object) >= 0.95
    assert _iou(human_pixels, np.isfinite(human_t)) >= 0.95
    # semi-transparent: the background shows through in the expected proportion
    untouched = ~(np.isfinite(object_t) | np.isfinite(human_t))
    assert np.allclose(picture[untouched], 128 / 255, atol=1 / 255)
    lit = picture[visible_object][:, 0]
    assert lit.max() <= (1 - OVERLAY_OPACITY) * 128 / 255 + OVERLAY_OPACITY * RED[0] + 1 / 255


def test_render_labels_and_depth_are_exact(scene):
    rendering = render_reconstruction(scene, K, SIZE, Palette(human=BLUE, object=RED))
    human_t = _exact_depth(scene.body_vertices, scene.body_faces, K, SIZE)
    object_t = _exact_depth(scene.object_vertices, scene.object_faces, K, SIZE)
    expected = np.minimum(human_t, object_t)
    hit = np.isfinite(expected)
    assert np.array_equal(rendering.label != 0, hit)
    assert np.allclose(rendering.depth[hit], expected[hit], atol=1e-4)


def test_contact_marks_are_drawn_only_where_visible(scene):
    background = np.full((SIZE[1], SIZE[0], 3), 128, dtype=np.uint8)
    palette = Palette(human=BLUE, object=RED, contact=(0.0, 1.0, 0.0))
    # one point on the box's visible front face, one on its back face (hidden by the box itself)
    top = scene.object_vertices
    front = np.array([top[:, 0].max() - 0.05, top[:, 1].mean(), top[:, 2].min()])
    back = np.array([front[0], front[1], top[:, 2].max()])
    picture = overlay_picture(background, K, scene, palette, contacts=np.stack([front, back]))
    plain = overlay_picture(background, K, scene, palette)
    u, v = np.rint(K[:2, :2] @ (front[:2] / front[2]) + K[:2, 2]).astype(int)
    assert tuple(picture[v, u]) == (0, 255, 0)
    changed = np.any(picture != plain, axis=-1)
    assert 0 < changed.sum() < 100  # one dot and its rim: the hidden point drew nothing


def test_side_view_turns_about_the_vertical_axis_and_frames_the_scene(scene):
    camera = side_camera(scene, K, SIZE)
    every = np.concatenate([scene.body_vertices, scene.object_vertices])
    center = 0.5 * (every.min(axis=0) + every.max(axis=0))
    assert np.allclose(camera.center, center)
    moved = camera.apply(every)
    assert np.allclose(np.linalg.norm(moved - camera.apply(center[None]), axis=1),
                       np.linalg.norm(every - center, axis=1))  # rigid
    assert np.allclose(moved[:, 1] - camera.apply(center[None])[0, 1], every[:, 1] - center[1])  # y kept
    # nearer the real camera = further left in the side view (the camera stands on the left)
    uv = moved[:, :2] / moved[:, 2:3] * np.diag(camera.K)[:2] + camera.K[:2, 2]
    nearer = every[:, 2] < center[2] - 0.1
    assert uv[nearer, 0].mean() < SIZE[0] / 2 < uv[~nearer & (every[:, 2] > center[2] + 0.1), 0].mean()
    assert (uv >= 0).all() and (uv[:, 0] < SIZE[0]).all() and (uv[:, 1] < SIZE[1]).all()
    picture = side_picture(scene, camera, SIZE, Palette(human=BLUE, object=RED))
    assert picture.shape == (SIZE[1], SIZE[0], 3)
    assert (picture[..., 0].astype(int) - picture[..., 2] > 20).sum() > 200  # the box is seen


def test_side_view_frames_the_ground_truth_too(scene):
    far = Reconstruction(body_vertices=scene.body_vertices + [0, 0, 3.0], body_faces=scene.body_faces)
    alone, both = side_camera(scene, K, SIZE), side_camera(scene, K, SIZE, framed=[far])
    assert np.allclose(alone.center, both.center) and both.distance > alone.distance
    moved = both.apply(far.body_vertices)
    u = moved[:, 0] / moved[:, 2] * both.K[0, 0] + both.K[0, 2]
    assert (u >= 0).all() and (u < SIZE[0]).all()


def test_glb_loads_back_with_names_and_vertex_counts(scene, tmp_path):
    gt = Reconstruction(body_vertices=scene.body_vertices + 0.01, body_faces=scene.body_faces)
    contacts = scene.object_vertices[:5]
    meshes = (reconstruction_meshes("prediction", scene, Palette(human=BLUE, object=RED), contacts)
              + reconstruction_meshes("gt", gt, Palette(human=RED, object=BLUE)))
    path = write_scene_glb(tmp_path / "scene.glb", meshes)
    assert path.read_bytes()[:4] == b"glTF"
    nodes = read_scene_glb(path)
    assert sorted(nodes) == ["gt/human", "prediction/contacts", "prediction/human", "prediction/object"]
    assert len(nodes["prediction/human"][0]) == len(scene.body_vertices)
    assert len(nodes["prediction/object"][0]) == len(scene.object_vertices)
    assert len(nodes["prediction/contacts"][0]) == 5 * 42 and len(nodes["prediction/contacts"][1]) == 5 * 80
    assert len(nodes["gt/human"][0]) == len(gt.body_vertices)
    # stored in the camera frame, vertex order kept (float32 in the file)
    assert np.allclose(nodes["prediction/object"][0], scene.object_vertices, atol=1e-6)
    assert np.array_equal(nodes["prediction/object"][1], scene.object_faces)
    assert write_scene_glb(tmp_path / "again.glb", meshes).read_bytes() == path.read_bytes()


def test_spheres_surround_each_point():
    points = np.array([[0.0, 0.0, 1.0], [0.5, -0.2, 2.0]])
    vertices, faces = spheres(points, radius=0.01)
    assert vertices.shape == (84, 3) and faces.shape == (160, 3) and faces.max() == 83
    assert np.allclose(np.linalg.norm(vertices[42:] - points[1], axis=1), 0.01)


def test_one_colour_per_method():
    colors = method_colors(["phosa", "a_variant", "mocap", "b_variant", "phosa"])
    assert colors["phosa"] == TAB10[KNOWN_METHODS["phosa"]]
    assert colors["mocap"] == TAB10[KNOWN_METHODS["mocap"]]
    assert len(set(colors.values())) == 4
    assert method_colors(["phosa"])["phosa"] == colors["phosa"]  # the same in every report
    labels = method_colors(["CHORE (row g)", "PHOSA-style", "FrankMocap (simulated)", "naive"])
    assert list(labels.values()) == [TAB10[KNOWN_METHODS[m]] for m in ("chore", "phosa", "mocap", "naive")]


def test_cdf_draws_each_method_in_its_colour_in_both_panels(monkeypatch, tmp_path):
    import pandas as pd
    from matplotlib.colors import to_rgb

    from chore_eval.evaluation import plots

    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: figures.append(fig) or path)
    frame = pd.DataFrame({"status": ["scored"] * 3, "chamfer_human": [0.05, 0.06, 0.07],
                          "chamfer_object": [0.1, 0.2, 0.3], "category": ["box"] * 3})
    human_only = frame.assign(chamfer_object=np.nan)
    methods = {"mocap": human_only, "phosa": frame, "naive": frame}
    colors = method_colors(methods)
    plots.plot_error_cdf(methods, PROTOCOLS["chore-paper"], tmp_path / "cdf.png", colors)
    plots.plot_category_bars(methods, PROTOCOLS["chore-paper"], tmp_path / "bars.png", colors)
    cdf, bars = figures
    for ax in cdf.axes:
        for line in ax.get_lines():
            assert np.allclose(to_rgb(line.get_color()), colors[line.get_label()], atol=1e-3)
    object_panel = {line.get_label() for line in cdf.axes[1].get_lines()}
    assert object_panel == {"phosa", "naive"}
    for ax in bars.axes:
        for container in ax.containers:
            if hasattr(container, "patches") and container.get_label() in colors:
                assert np.allclose(container.patches[0].get_facecolor()[:3], colors[container.get_label()],
                                   atol=1e-3)


def test_ablation_differences_draw_each_row_in_its_methods_colour(monkeypatch, tmp_path):
    import pandas as pd
    from matplotlib.colors import to_rgb

    from chore_eval.evaluation import interval_plot
    from chore_eval.evaluation.comparison import Metric

    figures = []
    monkeypatch.setattr(interval_plot, "_save", lambda fig, path: figures.append(fig) or path)
    metric = Metric("chamfer_object", "object", "Object")
    frame = pd.DataFrame({"name": ["chore", "phosa", "b"], "label": ["CHORE (row g)", "PHOSA-style", "row b"],
                          "object_diff": [0.0, 2.0, 1.0], "object_diff_low": [0.0, 1.5, 0.5],
                          "object_diff_high": [0.0, 2.5, 1.5], "object_paper": [5.0, 8.0, 6.0]})
    colors = method_colors(frame["label"])
    interval_plot.plot_differences(frame, [metric], "chore", "CHORE", "cm", tmp_path / "d.png", colors)
    ax = figures[0].axes[0]
    bars = ax.collections[0].get_colors()
    dots = ax.collections[1].get_facecolors()
    for drawn in (bars, dots):  # rows top to bottom: PHOSA-style, row b
        assert np.allclose(drawn[:, :3], [colors["PHOSA-style"], colors["row b"]], atol=1e-3)
    assert not np.allclose(colors["PHOSA-style"], method_colors(["chore"])["chore"])
    paper = [line for line in ax.get_lines() if line.get_label() == "paper"][0]
    assert to_rgb(paper.get_color()) == (0.0, 0.0, 0.0)
