"""Exact nearest-vertex search and the Z-order used to speed up point queries."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from chore_eval.geometry.distances import HAVE_FCPW, MeshQuery
from chore_eval.geometry.nearest import nearest_vertex, nearest_vertex_and_distance
from chore_eval.geometry.ordering import morton_codes, spatial_order
from preprocessing.labels import point_targets, unsigned_distances


def _float64_nearest(points, vertices):
    return cKDTree(np.asarray(vertices, np.float64)).query(np.asarray(points, np.float64), k=1)[1]


@pytest.mark.parametrize("offset", [0.0, 100.0])
def test_nearest_vertex_equals_a_float64_search_even_at_near_ties(offset):
    rng = np.random.default_rng(0)
    vertices = rng.random((800, 3)) + offset
    far = rng.uniform(-2, 3, (3000, 3)) + offset
    # midpoints of vertex pairs nudged by 1e-9 m: two candidates closer than float32 can tell apart
    i, j = rng.integers(0, 800, (2, 3000))
    ties = (vertices[i] + vertices[j]) / 2 + rng.normal(0, 1e-9, (3000, 3))
    points = np.concatenate([far, ties])
    ours = nearest_vertex(points, vertices)
    reference = _float64_nearest(points, vertices)
    d_ours = np.linalg.norm(vertices[ours] - points, axis=1)
    d_ref = np.linalg.norm(vertices[reference] - points, axis=1)
    np.testing.assert_array_equal(d_ours, d_ref)  # equal float64 distances (index may differ on exact ties)
    assert np.mean(ours == reference) > 0.999


def test_nearest_vertex_edge_cases():
    assert nearest_vertex(np.zeros((0, 3)), np.ones((4, 3))).shape == (0,)
    np.testing.assert_array_equal(nearest_vertex(np.random.rand(5, 3), np.ones((1, 3))), np.zeros(5))
    with pytest.raises(ValueError, match="at least one vertex"):
        nearest_vertex(np.zeros((2, 3)), np.zeros((0, 3)))


def test_spatial_order_is_a_deterministic_permutation_that_groups_neighbours():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(20000, 3))
    order = spatial_order(points)
    np.testing.assert_array_equal(np.sort(order), np.arange(len(points)))
    np.testing.assert_array_equal(order, spatial_order(points.copy()))
    step = lambda p: np.linalg.norm(np.diff(p, axis=0), axis=1).mean()  # noqa: E731
    assert step(points[order]) < 0.2 * step(points)
    # codes follow the grid: a point's code never exceeds that of a point larger on every axis
    codes = morton_codes(np.array([[0.0, 0, 0], [0.5, 0.5, 0.5], [1, 1, 1]]))
    assert codes[0] < codes[1] < codes[2]
    assert morton_codes(np.zeros((3, 3))).tolist() == [0, 0, 0]


def test_point_targets_match_separate_queries_in_input_order():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    human_v, human_f = np.asarray(sphere.vertices) * 0.5, np.asarray(sphere.faces)
    obj_v = np.asarray(sphere.vertices) * 0.2 + [0.8, 0, 0]
    labels = (np.arange(len(human_v)) % 14).astype(np.uint8)
    points = np.random.default_rng(2).uniform(-1, 1.2, (5000, 3)).astype(np.float32)
    targets = point_targets(points, human_v, human_f, labels, obj_v, human_f)
    np.testing.assert_array_equal(targets["udf_human"], unsigned_distances(points, human_v, human_f))
    np.testing.assert_array_equal(targets["udf_object"], unsigned_distances(points, obj_v, human_f))
    np.testing.assert_array_equal(targets["parts"], labels[_float64_nearest(points, human_v)])


@pytest.mark.skipif(not HAVE_FCPW, reason="no fcpw wheel on this platform")
def test_distance_bounds_change_no_value_and_wrong_bounds_are_searched_again():
    """A per-point upper bound (the nearest-vertex distance, as chore-prep passes) gives the unbounded
    values bit for bit; bounds that are too small (here zero on every other point) are detected and
    those points searched again without one."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=4)
    vertices, faces = np.asarray(sphere.vertices) * 0.4 + [0.1, 0.0, 2.5], np.asarray(sphere.faces)
    rng = np.random.default_rng(3)
    near = vertices[rng.integers(0, len(vertices), 2000)] + rng.normal(0, 0.01, (2000, 3))
    points = np.concatenate([near, rng.uniform(-2, 3, (2000, 3))]).astype(np.float32)
    query = MeshQuery(vertices, faces, engine="fcpw")
    plain = query.unsigned_distance(points)
    _, squared = nearest_vertex_and_distance(points, vertices)
    np.testing.assert_array_equal(query.unsigned_distance(points, upper_bound=np.sqrt(squared)), plain)
    wrong = np.sqrt(squared)
    wrong[::2] = 0.0
    np.testing.assert_array_equal(query.unsigned_distance(points, upper_bound=wrong), plain)
    assert np.all(np.sqrt(squared) >= plain - 1e-6)  # a vertex is never nearer than the surface
