"""Chamfer, F-score, v2v and the shared Procrustes: hand-computed cases and property tests."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from chore_eval.geometry.rotations import random_rotations
from chore_eval.metrics import (
    chamfer_distance,
    fscore,
    fscore_details,
    nearest_distances,
    similarity_transform,
    v2v_error,
)
from chore_eval.metrics.surfaces import principal_frame


def _grid(n: int = 6) -> np.ndarray:
    g = np.arange(n, dtype=np.float64)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


def test_chamfer_hand_computed_asymmetric():
    x = np.array([[0.0, 0.0, 0.0]])
    y = np.array([[1.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    # x→y: 1; y→x: (1 + 3) / 2 = 2; a sum of the two means, not squared.
    assert chamfer_distance(x, y) == pytest.approx(3.0)
    assert chamfer_distance(y, x) == pytest.approx(3.0)


def test_chamfer_known_offset_is_twice_the_offset():
    x = _grid()  # unit spacing: a 0.1 offset keeps every nearest neighbour the shifted twin
    offset = np.array([0.06, -0.08, 0.0])  # length 0.1
    assert chamfer_distance(x, x + offset) == pytest.approx(0.2, abs=1e-12)
    assert chamfer_distance(x, x) == 0.0


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 60), st.integers(1, 60), st.integers(0, 2**32 - 1))
def test_chamfer_matches_brute_force(n, m, seed):
    rng = np.random.default_rng(seed)
    x, y = rng.normal(size=(n, 3)), rng.normal(size=(m, 3))
    d = cdist(x, y)
    assert chamfer_distance(x, y) == pytest.approx(d.min(axis=1).mean() + d.min(axis=0).mean(), abs=1e-12)


def test_chamfer_rejects_bad_input():
    with pytest.raises(ValueError, match="non-empty"):
        chamfer_distance(np.zeros((0, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        chamfer_distance(np.full((2, 3), np.nan), np.zeros((3, 3)))


def test_fscore_cases():
    x = _grid(4)
    assert fscore(x, x, 0.01) == 1.0
    assert fscore(x, x + [0.2, 0, 0], 0.1) == 0.0
    # half of pred far away: precision 1/2, recall 1 → F = 2/3
    pred = np.concatenate([x, x + 100.0])
    details = fscore_details(pred, x, 0.01)
    assert details["precision"] == pytest.approx(0.5)
    assert details["recall"] == pytest.approx(1.0)
    assert details["fscore"] == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="positive"):
        fscore(x, x, 0.0)


def test_v2v_known_offset_and_shape_check():
    x = _grid(3)
    assert v2v_error(x + [0.0, 0.3, 0.4], x) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="corresponding"):
        v2v_error(x, x[:-1])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.2, 5.0))
def test_procrustes_recovers_a_similarity_exactly(seed, scale):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(50, 3))
    R = random_rotations(1, rng)[0]
    t = rng.normal(size=3) * 3
    dst = scale * src @ R.T + t
    fit = similarity_transform(src, dst)
    assert fit.scale == pytest.approx(scale, rel=1e-9)
    np.testing.assert_allclose(fit.rotation, R, atol=1e-9)
    np.testing.assert_allclose(fit(src), dst, atol=1e-9)
    assert v2v_error(fit(src), dst) < 1e-9


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_procrustes_never_returns_a_reflection(seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(30, 3))
    mirror = np.diag([1.0, 1.0, -1.0])
    dst = src @ mirror.T @ random_rotations(1, rng)[0].T  # the best orthogonal fit has det −1
    fit = similarity_transform(src, dst)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(fit.rotation @ fit.rotation.T, np.eye(3), atol=1e-9)
    assert fit.scale > 0


def _clouds(kind: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if kind == "surfaces":  # the benchmark's sets: two offset spheres
        x, y = rng.normal(size=(10_000, 3)), rng.normal(size=(8_000, 3))
        return 0.5 * x / np.linalg.norm(x, axis=1, keepdims=True), 0.52 * y / np.linalg.norm(
            y, axis=1, keepdims=True) + [0.01, 0, 0]
    if kind == "outliers":  # a few points far from the rest
        x, y = rng.normal(size=(3_000, 3)) * 0.1, rng.normal(size=(2_000, 3)) * 0.1
        x[::97] += 50.0
        return x, y
    if kind == "duplicates":  # ties and zero distances
        x = np.round(rng.normal(size=(2_000, 3)), 1)
        return x, np.concatenate([x[:500], np.round(rng.normal(size=(1_000, 3)), 1)])
    if kind == "tilted plates":  # flat sets off the axes, 0.5 m apart: trees in the principal frames
        plate = np.c_[rng.random((6_000, 2)) * [1.8, 0.6], 0.003 * rng.random(6_000)]
        tilt = random_rotations(2, rng)
        return plate @ tilt[0].T, (plate[::-1] + [0.1, 0.0, 0.0]) @ tilt[1].T + [0.3, 0.4, 0.2]
    return rng.normal(size=(1, 3)), rng.normal(size=(5, 3))  # "tiny"


@pytest.mark.parametrize("kind", ["surfaces", "outliers", "duplicates", "tiny", "tilted plates"])
def test_nearest_distances_equal_a_plain_kdtree_query(kind):
    """The ordered queries, in principal frames for tilted plates, return exactly what the previous plain
    ``cKDTree`` query did, in the input order, so Chamfer values are bit-identical to before whatever
    the thread count."""
    x, y = _clouds(kind, np.random.default_rng(3))
    rotated = principal_frame(x) is not None and principal_frame(y) is not None
    assert rotated == (kind == "tilted plates")
    plain_xy = cKDTree(y).query(x, k=1)[0]
    plain_yx = cKDTree(x).query(y, k=1)[0]
    assert np.array_equal(nearest_distances(x, y), plain_xy)
    assert np.array_equal(nearest_distances(x, y, workers=1), plain_xy)
    previous = float(plain_xy.mean() + plain_yx.mean())
    assert chamfer_distance(x, y) == previous
    assert chamfer_distance(x, y, workers=1) == previous
    assert chamfer_distance(x, y, workers=3) == previous
