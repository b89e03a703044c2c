"""The test-time virtual camera (docs/fitter.md#the-virtual-camera): K_eff, the crop grid, map back."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chore_eval.behave.templates import ObjectTemplate
from chore_eval.body import body_center, load_body_model
from chore_eval.fitting.fit_frame import (
    camera_from_view,
    fit_camera,
    map_back,
    map_points_back,
    map_to_fit,
    project_uv,
)
from chore_eval.fitting.start import fit_template
from chore_eval.fitting.view import object_prediction
from chore_eval.geometry.camera import backproject, kinect_color_intrinsics, project
from chore_eval.geometry.procrustes import similarity_transform
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.model.inputs import base_crop_side, prepare_test_view
from chore_eval.model.network import ChoreNet
from chore_eval.model.pixel_features import crop_grid, virtual_intrinsics
from chore_eval.model.predictor import ChorePredictor
from tests.fixtures.model_items import micro_config


def _points(rng: np.random.Generator, n: int = 200) -> np.ndarray:
    return rng.uniform([-0.8, -0.9, 1.6], [0.8, 0.9, 2.8], size=(n, 3))


@pytest.mark.parametrize("ratio", [0.6, 1.0, 1.37])
def test_k_eff_projects_to_chores_virtual_pixel(ratio: float) -> None:
    rng = np.random.default_rng(0)
    K = kinect_color_intrinsics()
    cc = np.array([1100.0, 700.0])
    p = _points(rng)
    expected = cc + ratio * (project(p, K) - cc)  # CHORE: u = cc + r·(u_v − cc)
    assert np.allclose(project(p, virtual_intrinsics(K, cc, ratio)), expected, atol=1e-9)
    if ratio == 1.0:
        assert np.allclose(virtual_intrinsics(K, cc, ratio), K)


@pytest.mark.parametrize("ratio", [0.6, 1.37])
def test_crop_grid_with_k_eff_and_zoomed_side_equals_base_crop(ratio: float) -> None:
    rng = np.random.default_rng(1)
    K = kinect_color_intrinsics()
    S = base_crop_side(2048)
    cc = np.array([990.0, 810.0])
    pts = torch.as_tensor(_points(rng))[None]
    K_eff = torch.as_tensor(virtual_intrinsics(K, cc, ratio))[None]
    zoomed = torch.tensor([[cc[0], cc[1], ratio * S]], dtype=torch.float64)
    base = torch.tensor([[cc[0], cc[1], S]], dtype=torch.float64)
    grid_v, inside_v = crop_grid(pts, K_eff, zoomed)
    grid_b, inside_b = crop_grid(pts, torch.as_tensor(K)[None], base)
    assert torch.allclose(grid_v, grid_b, atol=1e-9) and torch.equal(inside_v, inside_b)
    # The old call (K with the zoomed side) differs by the factor r: the bug this fixes.
    grid_old, _ = crop_grid(pts, torch.as_tensor(K)[None], zoomed)
    assert not torch.allclose(grid_old, grid_b, atol=1e-3)


def test_ratio_one_at_the_principal_point_maps_back_by_zero() -> None:
    K = kinect_color_intrinsics(0.25)
    S = base_crop_side(512)
    camera = fit_camera(K, np.array([K[0, 2], K[1, 2], S]), S)
    assert camera.ratio == 1.0 and np.allclose(camera.K_eff, K)
    assert np.allclose(map_back(camera, np.array([0.1, -0.2, 2.2])), 0.0)


def test_map_back_keeps_the_projection_of_the_body() -> None:
    """A body seen at 3.1 m, moved into the virtual frame (body centre at z0 for the exact ratio), keeps
    its centre's pixel exactly and every vertex's within 1.5 % of the body's image height (the
    second-order depth error: 5 px of 540 at 2048 wide, the feet 0.1 m off the centre's depth); map_back
    undoes map_to_fit."""
    model = load_body_model("free", "neutral")
    with torch.no_grad():
        out = model(pose=torch.zeros(1, model.pose_size), trans=torch.tensor([[0.25, 0.1, 3.1]]))
    verts = out.vertices[0].double().numpy()
    center = body_center(out.joints[0].double().numpy())
    K = kinect_color_intrinsics()
    S = base_crop_side(2048)
    ratio = 2.2 / center[2]
    camera = fit_camera(K, np.array([1150.0, 760.0, ratio * S]), S)
    shift = map_to_fit(camera, center)
    virtual = verts + shift
    assert (center + shift)[2] == pytest.approx(2.2 * 1.0, abs=1e-9)
    assert np.allclose(project_uv(camera, center + shift), project(center, K), atol=1e-9)
    real_uv = project(verts, K)
    height = np.ptp(real_uv[:, 1])
    assert np.abs(project_uv(camera, virtual) - real_uv).max() < 0.015 * height
    assert np.allclose(map_back(camera, center + shift), -shift, atol=1e-12)
    # Torch and numpy projections agree (the fitter projects tensors).
    uv_t = project_uv(camera, torch.as_tensor(virtual))
    assert np.allclose(uv_t.numpy(), project_uv(camera, virtual))


def _pixel_aligned_scene():
    """A zoomed depth-aware camera for a body centre at 2.8 m, its t_fix, and real object vertices 0.5 m
    nearer than the body and 0.5 m to its side (a box carried in front)."""
    import trimesh

    K = kinect_color_intrinsics()
    S = base_crop_side(2048)
    center = np.array([0.1, 0.05, 2.8])
    camera = fit_camera(K, np.array([1100.0, 760.0, 2.2 / center[2] * S]), S)
    t_fix = -map_to_fit(camera, center)
    box = trimesh.creation.box((0.45, 0.35, 0.3))
    R = axis_angle_to_matrix(np.array([0.3, -0.5, 0.2]))
    real = box.vertices @ R.T + center + np.array([0.5, 0.1, -0.5])
    return camera, t_fix, center, box, real


def _to_pixel_aligned_frame(camera, points: np.ndarray, t_fix: np.ndarray) -> np.ndarray:
    """What a pixel-aligned network shows in the fit frame: each point on its real pixel's ray through
    K_eff, its depth moved by −t_fix.z (written out here, independently of the module)."""
    uv = project(points, camera.K)
    return backproject(uv, points[:, 2] - t_fix[2], camera.K_eff)


def test_map_points_back_inverts_the_pixel_aligned_frame() -> None:
    camera, t_fix, center, _, real = _pixel_aligned_scene()
    fit = _to_pixel_aligned_frame(camera, real, t_fix)
    assert np.allclose(map_points_back(camera, fit, t_fix), real, atol=1e-12)
    c_fit = center - t_fix
    assert np.allclose(map_points_back(camera, c_fit[None], t_fix)[0], center, atol=1e-12)
    # The rigid map misplaces the object: shrunk and off by centimetres.
    rigid = fit + t_fix
    assert np.linalg.norm(rigid.mean(axis=0) - real.mean(axis=0)) > 0.02
    assert similarity_transform(real, fit).scale < 0.975
    weak = fit_camera(camera.K, np.array([1100.0, 760.0, camera.base_side]), camera.base_side,
                      "weak-perspective", ratio=0.8)
    assert np.allclose(map_points_back(weak, fit, t_fix), fit + t_fix)


def test_object_prediction_recovers_the_real_pose_from_a_pixel_aligned_fit() -> None:
    """A perfect fit in the fit frame (the template's best similarity onto the pixel-aligned object) comes
    back to the real pose within 2 mm per vertex and scale 1 ± 0.5 % with the per-point map; the
    release's rigid map keeps the fit frame's scale and leaves centimetres."""
    camera, t_fix, _, box, real = _pixel_aligned_scene()
    template = fit_template(ObjectTemplate("box", np.asarray(box.vertices), np.asarray(box.faces)))
    centred = template.vertices
    fit_points = _to_pixel_aligned_frame(camera, real, t_fix)
    pose = similarity_transform(centred, fit_points)  # s·R·v + s·t with t = translation / s
    R, s = pose.rotation, pose.scale
    t = pose.translation / s
    exact = object_prediction(camera, t_fix, R, t, s, template, pixel_map_back=True)
    assert np.abs(exact.vertices - real).max() < 2e-3 and abs(exact.scale - 1) < 5e-3
    rigid = object_prediction(camera, t_fix, R, t, s, template, pixel_map_back=False)
    assert np.allclose(rigid.translation, s * t + t_fix) and rigid.scale == pytest.approx(s)
    assert np.allclose(rigid.vertices, s * (centred @ R.T + t) + t_fix)
    assert np.linalg.norm(rigid.vertices - real, axis=1).mean() > 0.02


def test_weak_and_direct_cameras() -> None:
    K = kinect_color_intrinsics(0.25)
    S = base_crop_side(512)
    crop = np.array([250.0, 190.0, S])
    weak = fit_camera(K, crop, S, "weak-perspective", ratio=0.8)
    p = np.array([[0.1, -0.3, 2.9]])
    assert np.allclose(project_uv(weak, p), p[:, :2] * K[[0, 1], [0, 1]] / 2.2 + K[:2, 2])
    assert np.allclose(map_back(weak, p[0]), [0.0, 0.0, 2.2 / 0.8 - 2.2])
    direct = fit_camera(K, crop, S, "direct-perspective")
    assert np.allclose(map_back(direct, p[0]), 0.0) and np.allclose(project_uv(direct, p), project(p, K))
    with pytest.raises(ValueError, match="never zoomed"):
        fit_camera(K, np.array([250.0, 190.0, 0.7 * S]), S, "direct-perspective")


def test_prepared_view_and_predictor_use_the_virtual_camera() -> None:
    """prepare_test_view zooms the depth-aware crop and gives K_eff; encoding with it equals encoding the
    zoomed image with K and the *base* side (CHORE's test camera)."""
    K = kinect_color_intrinsics(0.25)
    color = np.full((384, 512, 3), 90, np.uint8)
    person = np.zeros((384, 512), bool)
    person[100:300, 200:260] = True
    obj = np.zeros_like(person)
    obj[250:300, 260:330] = True
    joints = np.random.default_rng(2).uniform([-0.3, -0.8, 2.9], [0.3, 0.8, 3.1], size=(25, 3))
    openpose = np.concatenate([project(joints, K), np.ones((25, 1))], axis=1)
    view = prepare_test_view(color, person, obj, K, openpose, joints, joints, resolution=64)
    S = base_crop_side(512)
    assert view.ratio == pytest.approx(view.crop[2] / S) and view.ratio < 0.85
    assert np.allclose(view.K_eff, virtual_intrinsics(K, view.crop[:2], view.ratio))
    camera = camera_from_view(view)
    assert camera.ratio == pytest.approx(view.ratio)
    direct = prepare_test_view(color, person, obj, K, openpose, joints, joints, resolution=64,
                               variant="direct-perspective")
    assert direct.crop[2] == pytest.approx(S) and np.allclose(direct.K_eff, K)
    assert direct.ratio == pytest.approx(view.ratio)

    torch.manual_seed(0)
    cfg = micro_config()
    predictor = ChorePredictor(ChoreNet(cfg.model), cfg)
    pts = torch.as_tensor(np.random.default_rng(3).uniform([-0.5, -0.5, 2.0], [0.5, 0.5, 2.4], (64, 3)))
    a = predictor.query(predictor.encode_prepared(view), pts)
    base_crop = np.array([view.crop[0], view.crop[1], S])
    b = predictor.query(predictor.encode(view.image, K, base_crop), pts)
    assert torch.allclose(a.udf_human, b.udf_human, atol=1e-5) and torch.equal(a.inside, b.inside)
    c = predictor.query(predictor.encode(view.image, K, view.crop), pts)  # the old, stretched call
    assert not torch.allclose(a.udf_human, c.udf_human, atol=1e-5)
