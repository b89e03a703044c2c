"""The CPU soft silhouette renderer: agreement with ray casting, gradients, pose recovery, losses."""

from __future__ import annotations

import numpy as np
import pytest
import roma
import torch
import trimesh

from chore_eval.geometry.camera import kinect_color_intrinsics, project
from chore_eval.geometry.rotations import axis_angle_to_matrix, rotation_angle_deg
from chore_eval.render.silhouette import (
    RenderBox,
    edge_loss,
    exact_mask,
    mask_distance_transform,
    occlusion_aware_loss,
    render_depth,
    render_silhouette,
    render_silhouette_dense,
)

K = kinect_color_intrinsics()


def _box_for(vertices: np.ndarray, resolution: int, expand: float = 1.3) -> RenderBox:
    uv = project(vertices, K)
    return RenderBox.around((*uv.min(0), *uv.max(0)), expand, resolution)


def _sphere(offset=(0.1, 0.05, 2.0), subdivisions=3):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.25)
    return np.asarray(mesh.vertices) + np.asarray(offset), np.asarray(mesh.faces)


def _posed_box(extents=(0.5, 0.35, 0.25), rotvec=(0.3, 0.4, 0.1), trans=(0.1, -0.05, 2.5)):
    mesh = trimesh.creation.box(extents=extents)
    return np.asarray(mesh.vertices) @ axis_angle_to_matrix(np.asarray(rotvec)).T + trans, np.asarray(
        mesh.faces)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.mark.parametrize("cull", [False, True])
@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_sharp_silhouette_matches_ray_cast_mask(shape, cull):
    vertices, faces = _sphere() if shape == "sphere" else _posed_box()
    box = _box_for(vertices, 128)
    soft = render_silhouette(torch.tensor(vertices, dtype=torch.float32), faces, K, box, sigma=0.3,
                             cull_backfaces=cull).numpy()
    exact = exact_mask(vertices, faces, K, box)
    assert exact.sum() > 2000  # the object fills a good part of the box
    assert soft.min() >= 0.0 and soft.max() <= 1.0
    assert _iou(soft > 0.5, exact) >= 0.97


def test_culled_renderer_matches_dense_reference_values_and_gradients():
    vertices, faces = _sphere(subdivisions=1)
    box = _box_for(vertices, 32)
    weights = torch.rand(32, 32, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    grads, sils = [], []
    for fn in (render_silhouette, render_silhouette_dense):
        v = torch.tensor(vertices, requires_grad=True)
        sil = fn(v, faces, K, box, sigma=1.0)
        (sil * weights).sum().backward()
        grads.append(v.grad)
        sils.append(sil.detach())
    # The culled renderer skips contributions below exp(-9.2) ≈ 1e-4 per triangle.
    assert torch.allclose(sils[0], sils[1], atol=2e-3)
    scale = grads[1].abs().max()
    assert scale > 0
    assert (grads[0] - grads[1]).abs().max() <= 5e-3 * scale


def test_gradients_match_finite_differences():
    vertices, faces = _sphere(subdivisions=1)
    box = _box_for(vertices, 40)
    rng = np.random.default_rng(1)
    weights = torch.tensor(rng.random((40, 40)))

    def loss(v: torch.Tensor) -> torch.Tensor:
        return (render_silhouette(v, faces, K, box, sigma=1.5) * weights).sum()

    v0 = torch.tensor(vertices, requires_grad=True)
    loss(v0).backward()
    for _ in range(3):
        direction = torch.tensor(rng.normal(size=vertices.shape))
        eps = 1e-6
        fd = (loss(v0.detach() + eps * direction) - loss(v0.detach() - eps * direction)) / (2 * eps)
        analytic = (v0.grad * direction).sum()
        assert abs(fd.item()) > 1.0  # a real signal, not two zeros agreeing
        assert abs(fd.item() - analytic.item()) <= 1e-3 * abs(fd.item())


@pytest.mark.slow
def test_box_pose_recovered_from_its_own_silhouette():
    mesh = trimesh.creation.box(extents=(0.5, 0.35, 0.25))
    template = torch.tensor(mesh.vertices)
    axis = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    R_gt = axis_angle_to_matrix(np.radians(30.0) * axis)
    t_gt = np.array([0.1, -0.05, 2.5])
    posed = mesh.vertices @ R_gt.T + t_gt
    box = _box_for(posed, 128, expand=1.4)
    target = torch.tensor(exact_mask(posed, mesh.faces, K, box), dtype=torch.float64)

    rotvec = torch.zeros(3, dtype=torch.float64, requires_grad=True)  # start at the identity
    trans = torch.tensor([0.0, 0.05, 2.55], dtype=torch.float64, requires_grad=True)  # 10, 10, 5 cm off
    opt = torch.optim.Adam([{"params": [rotvec], "lr": 0.01}, {"params": [trans], "lr": 0.005}])
    for step in range(250):
        sigma = 1.0 if step < 150 else 0.3  # wide gradients first, then sharp to remove the blur bias
        v = template @ roma.rotvec_to_rotmat(rotvec).T + trans
        sil = render_silhouette(v, mesh.faces, K, box, sigma=sigma, cull_backfaces=True)
        loss = occlusion_aware_loss(sil, target)
        opt.zero_grad()
        loss.backward()
        if step < 30:
            rotvec.grad.zero_()  # centre the silhouette first
        opt.step()
    R = roma.rotvec_to_rotmat(rotvec).detach().numpy()
    assert rotation_angle_deg(R, R_gt) < 2.0
    assert np.abs(trans.detach().numpy() - t_gt).max() < 0.01


def test_batch_renders_each_mesh_like_a_single_render():
    v1, faces = _sphere()
    v2 = v1 + [0.05, -0.02, 0.3]
    box = _box_for(v1, 48)
    batch = render_silhouette(torch.tensor(np.stack([v1, v2])), faces, K, box, sigma=0.8)
    assert batch.shape == (2, 48, 48)
    for i, v in enumerate((v1, v2)):
        assert torch.allclose(batch[i], render_silhouette(torch.tensor(v), faces, K, box, sigma=0.8))
    assert not torch.allclose(batch[0], batch[1])


def test_render_box_maps_image_pixels_to_the_grid_and_crops_like_it():
    box = RenderBox(x=100, y=50, width=200, height=100, out_width=100, out_height=50)
    Kg = box.grid_intrinsics(K)
    point = np.array([-0.3, -0.25, 2.0])
    u, v = project(point, K)
    gu, gv = project(point, Kg)
    assert gu == pytest.approx((u - 100 + 0.5) * 0.5 - 0.5)
    assert gv == pytest.approx((v - 50 + 0.5) * 0.5 - 0.5)
    image = np.zeros((600, 800), dtype=bool)
    image[60:70, 120:140] = True  # image pixels → grid pixels 5..9 (rows), 10..19 (cols)
    crop = box.crop(image)
    assert crop.shape == (50, 100) and crop.dtype == np.float32
    assert crop[5:10, 10:20].min() == pytest.approx(1.0)
    assert crop.sum() == pytest.approx(50.0)
    outside = RenderBox(x=-50, y=-20, width=100, height=40, out_width=100, out_height=40).crop(
        np.ones((30, 30), dtype=bool))
    assert outside[:20].sum() == 0 and outside[:, :50].sum() == 0  # zero-padded outside the image
    assert outside[20:, 50:80].min() == 1.0
    square = RenderBox.around((10, 20, 110, 70), expand=1.2, resolution=64)
    assert square.width == square.height == 120 and (square.out_width, square.out_height) == (64, 64)
    assert square.x <= 10 and square.x + square.width >= 110


def test_occlusion_aware_loss_ignores_pixels_of_other_instances():
    target = torch.zeros(8, 8)
    target[2:5, 2:5] = 1.0
    other = torch.zeros(8, 8)
    other[:, 5:] = 1.0
    rendered = target.clone()
    assert occlusion_aware_loss(rendered, target, other).item() == 0.0
    occluded = rendered.clone()
    occluded[:, 6] = 1.0  # object drawn behind the person: not penalised
    assert occlusion_aware_loss(occluded, target, other).item() == 0.0
    assert occlusion_aware_loss(occluded, target).item() == pytest.approx(8 / 64)
    wrong = rendered.clone()
    wrong[6, 1] = 1.0
    assert occlusion_aware_loss(wrong, target, other, reduction="sum").item() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="reduction"):
        occlusion_aware_loss(rendered, target, reduction="max")


def test_distance_transform_edge_term():
    mask = np.zeros((20, 20), dtype=bool)
    mask[5:10, 5:10] = True
    dt = mask_distance_transform(mask)
    assert dt[mask].max() == 0.0
    assert dt[5, 15] == pytest.approx(6.0, abs=0.05)
    inside = torch.tensor(mask, dtype=torch.float32)
    assert edge_loss(inside, dt).item() == 0.0
    spill = inside.clone()
    spill[5, 15] = 1.0
    assert edge_loss(spill, dt).item() == pytest.approx(6.0 / 400, rel=0.02)
    ignore = np.zeros((20, 20), dtype=bool)
    ignore[:, 12:] = True
    assert edge_loss(spill, dt, ignore).item() == 0.0


def test_depth_render_matches_a_tilted_plane_and_has_gradients():
    # A square in the plane z = 2 + 0.5·x, seen from the front.
    corners = np.array([[-0.3, -0.3, 0.0], [0.3, -0.3, 0.0], [0.3, 0.3, 0.0], [-0.3, 0.3, 0.0]])
    corners[:, 2] = 2.0 + 0.5 * corners[:, 0]
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    box = _box_for(corners, 32, expand=1.2)
    v = torch.tensor(corners, requires_grad=True)
    depth = render_depth(v, faces, K, box)
    hit = torch.isfinite(depth)
    assert 300 < hit.sum() < 32 * 32
    rows, cols = np.nonzero(hit.numpy())
    Kg = box.grid_intrinsics(K)
    # Ray through pixel (c, r): x = z·(c − cx)/fx, and on the plane z = 2 + 0.5·x.
    a = (cols - Kg[0, 2]) / Kg[0, 0]
    expected = 2.0 / (1.0 - 0.5 * a)
    assert np.allclose(depth.detach().numpy()[rows, cols], expected, atol=1e-9)
    depth[hit].sum().backward()
    assert torch.isfinite(v.grad).all() and v.grad[:, 2].abs().sum() > 0


def test_triangles_behind_the_near_plane_are_dropped():
    vertices, faces = _sphere(offset=(0.0, 0.0, 0.1))  # the sphere surrounds the camera centre
    box = RenderBox(900, 650, 256, 256, 64, 64)
    v = torch.tensor(vertices, requires_grad=True)
    sil = render_silhouette(v, faces, K, box, sigma=1.0, near=0.05)
    assert torch.isfinite(sil).all()
    sil.sum().backward()
    assert torch.isfinite(v.grad).all()
    far = render_silhouette(torch.tensor(vertices + [0, 0, -0.5]), faces, K, box)  # all behind
    assert far.abs().max() == 0.0


def test_bad_inputs_raise_clear_errors():
    vertices, faces = _sphere(subdivisions=1)
    box = _box_for(vertices, 16)
    with pytest.raises(ValueError, match="vertices"):
        render_silhouette(torch.zeros(5, 2), faces, K, box)
    with pytest.raises(ValueError, match="faces"):
        render_silhouette(torch.tensor(vertices), faces[:, :2], K, box)
    with pytest.raises(ValueError, match="outside"):
        render_silhouette(torch.tensor(vertices), faces + 1000, K, box)
    with pytest.raises(ValueError, match="positive"):
        RenderBox(0, 0, 0, 10, 10, 10)
