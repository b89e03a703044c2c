"""Shared geometry: projection, rotations, sampling, exact distances."""

import numpy as np
import pytest
import torch
import trimesh

from chore_eval.geometry.camera import (
    backproject,
    invert_rigid,
    kinect_color_intrinsics,
    project,
    scale_intrinsics,
    transform_points,
)
from chore_eval.geometry.distances import HAVE_FCPW, MeshQuery, nearest_vertex_on_face
from chore_eval.geometry.rotations import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    project_to_so3,
    random_rotations,
    rotation_angle_deg,
)
from chore_eval.geometry.sampling import face_areas, sample_surface


def test_projection_matches_the_pinhole_formula_for_numpy_and_torch():
    K = kinect_color_intrinsics()
    p = np.array([[0.3, -0.2, 2.0], [0.0, 0.0, 1.0]])
    uv = project(p, K)
    assert np.allclose(uv[0], [979.784 * 0.15 + 1018.952, 979.840 * -0.1 + 779.486])
    assert np.allclose(uv[1], [1018.952, 779.486])
    uv_t = project(torch.tensor(p), torch.tensor(K))
    assert np.allclose(uv_t.numpy(), uv)


def test_backproject_inverts_project():
    K = kinect_color_intrinsics(0.25)
    rng = np.random.default_rng(0)
    p = rng.uniform([-1, -1, 1], [1, 1, 4], size=(50, 3))
    assert np.allclose(backproject(project(p, K), p[:, 2], K), p)


def test_scaled_intrinsics_follow_image_resize():
    K = kinect_color_intrinsics()
    half = scale_intrinsics(K, 0.5)
    p = np.array([[0.1, 0.2, 2.0]])
    assert np.allclose(project(p, half), (project(p, K) + 0.5) * 0.5 - 0.5)


def test_rigid_inverse_round_trip():
    rng = np.random.default_rng(1)
    R = random_rotations(1, rng)[0]
    t = rng.normal(size=3)
    Ri, ti = invert_rigid(R, t)
    p = rng.normal(size=(10, 3))
    assert np.allclose(transform_points(transform_points(p, R, t), Ri, ti), p)


def test_axis_angle_round_trip_and_angle():
    rng = np.random.default_rng(2)
    aa = rng.normal(size=(20, 3)) * 0.5
    R = axis_angle_to_matrix(aa)
    assert R.shape == (20, 3, 3)
    assert np.allclose(matrix_to_axis_angle(R), aa, atol=1e-9)
    assert np.allclose(rotation_angle_deg(np.eye(3), R), np.degrees(np.linalg.norm(aa, axis=1)))


def test_project_to_so3_fixes_reflections_and_keeps_rotations():
    rng = np.random.default_rng(3)
    R = random_rotations(5, rng)
    assert np.allclose(project_to_so3(R), R)
    reflected = R * np.array([1, 1, -1])
    fixed = project_to_so3(reflected + 0.01 * rng.normal(size=R.shape))
    assert np.allclose(np.linalg.det(fixed), 1.0)


def test_sampling_is_seeded_and_area_weighted():
    mesh = trimesh.creation.box(extents=[2.0, 1.0, 0.1])
    a, fa = sample_surface(mesh.vertices, mesh.faces, 20000, np.random.default_rng(5))
    b, _ = sample_surface(mesh.vertices, mesh.faces, 20000, np.random.default_rng(5))
    assert np.array_equal(a, b)
    assert np.allclose(face_areas(mesh.vertices, mesh.faces).sum(), mesh.area)
    # the two 2×1 faces hold 2/2.62 of the area; check the share of points on them
    on_big = np.isclose(np.abs(a[:, 2]), 0.05)
    assert abs(on_big.mean() - 4.0 / mesh.area) < 0.02
    assert MeshQuery(mesh.vertices, mesh.faces).unsigned_distance(a).max() < 1e-4  # float32 BVH: ~1e-5 m


def test_sampling_rejects_a_degenerate_mesh():
    with pytest.raises(ValueError, match="zero"):
        sample_surface(np.zeros((3, 3)), np.array([[0, 1, 2]]), 10, np.random.default_rng(0))


def test_mesh_query_distances_are_exact():
    mesh = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    query = MeshQuery(mesh.vertices, mesh.faces)
    points = np.array([[2.0, 0, 0], [0.0, 0, 0], [0.5, 0.5, 1.5]])
    assert np.allclose(query.unsigned_distance(points), [1.5, 0.5, 1.0], atol=1e-6)
    assert np.allclose(query.signed_distance(points), [1.5, -0.5, 1.0], atol=1e-6)
    closest, ids = query.closest_points(points[:1])
    assert np.allclose(closest, [[0.5, 0, 0]], atol=1e-6)
    assert 0 <= ids[0] < len(mesh.faces)
    t, hit = query.cast_rays(np.array([[0, 0, -3.0], [5, 5, 5]]), np.array([[0, 0, 1.0], [1, 0, 0]]))
    assert np.isclose(t[0], 2.5) and hit[0] >= 0
    assert np.isinf(t[1]) and hit[1] == -1


def test_nearest_vertex_on_face():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    faces = np.array([[0, 1, 2]])
    points = np.array([[0.9, 0.05, 0.1], [0.1, 0.8, 0.0]])
    assert nearest_vertex_on_face(points, vertices, faces, np.array([0, 0])).tolist() == [1, 2]


def test_mesh_query_threads_follow_omp_num_threads(monkeypatch):
    from chore_eval.geometry import distances

    mesh = trimesh.creation.icosphere(subdivisions=3)
    points = np.random.default_rng(0).normal(size=(500, 3))
    query = MeshQuery(mesh.vertices, mesh.faces)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert distances._threads() == 0
    everywhere = query.unsigned_distance(points)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert distances._threads() == 1
    assert np.array_equal(query.unsigned_distance(points), everywhere)
    monkeypatch.setenv("OMP_NUM_THREADS", "many")
    assert distances._threads() == 0


@pytest.mark.skipif(not HAVE_FCPW, reason="no fcpw wheel on this platform")
def test_fcpw_distances_equal_open3d_to_float32_rounding():
    """chore-prep's engine against the previous one (Open3D), near and far from a body-like mesh and a
    small object, including points on the surface and on vertices."""
    from chore_eval.body import load_body_model

    body = load_body_model("free", "male")
    rng = np.random.default_rng(5)
    box = trimesh.creation.icosphere(subdivisions=3)
    meshes = [(body.template + [0, 0, 2.2], body.faces),
              (np.asarray(box.vertices) * 0.2 + [0.4, 0, 2.2], box.faces)]
    for vertices, faces in meshes:
        on = vertices[rng.integers(0, len(vertices), 500)]
        far = rng.uniform(-3, 3, (3000, 3)) + [0, 0, 2]
        points = np.concatenate([on, on + rng.normal(0, 0.003, on.shape), far])
        fast = MeshQuery(vertices, faces, engine="fcpw").unsigned_distance(points)
        plain = MeshQuery(vertices, faces, engine="open3d").unsigned_distance(points)
        assert fast.dtype == np.float32
        np.testing.assert_allclose(fast, plain, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="unknown engine"):
        MeshQuery(box.vertices, box.faces, engine="embree")


def test_sampling_with_given_areas_draws_the_same_points():
    from chore_eval.geometry.sampling import face_areas

    mesh = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(mesh.vertices) * [1.0, 2.0, 0.5], np.asarray(mesh.faces)
    a = sample_surface(v, f, 500, np.random.default_rng(3))
    b = sample_surface(v, f, 500, np.random.default_rng(3), areas=face_areas(v, f))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_mask_boxes_share_one_rule():
    from chore_eval.geometry.masks import mask_bbox, mask_box

    mask = np.zeros((6, 8))
    mask[2:4, 1:6] = 1.0
    mask[5, 7] = 0.4  # not in the mask (≤ 0.5)
    assert mask_box(mask) == (1, 2, 5, 3) == mask_box(mask > 0.5)
    assert mask_box((mask > 0.5).astype(np.uint8) * 255) == (1, 2, 5, 3)
    assert mask_bbox(mask) == (0.5, 1.5, 5.5, 3.5)
    assert mask_box(np.zeros((3, 3), bool)) is None and mask_bbox(np.zeros((3, 3))) is None
