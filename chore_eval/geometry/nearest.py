"""Exact nearest-vertex queries: Open3D's float32 KD-tree, certified in float64.

Open3D's ``NearestNeighborSearch`` (nanoflann) is about 2.5x faster than SciPy's ``cKDTree`` here but
computes in float32, which can swap two vertices whose distances differ by less than the rounding
error. We ask it for the two nearest vertices, recompute both distances in float64, and keep its answer
wherever the two differ by more than twice the worst float32 error; the few remaining points (near
ties) go to ``cKDTree`` in float64. The result is the float64 nearest vertex, as ``cKDTree`` gives.

Why two neighbours suffice: with float32 distances off by at most e, if the true nearest vertex t is
not Open3D's first answer a, Open3D ranked t no better than its second answer b, so both a and b lie
within 2e of t's distance and therefore within 2e of each other.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

# Bound on |float32 distance − float64 distance| per unit of (max |point coord| + max |vertex coord|):
# coordinate rounding (√3·2⁻²⁴ each side) plus the float32 arithmetic (≤ 3·2⁻²⁴), with margin.
FLOAT32_DISTANCE_ERROR = 8 * 2.0**-24


def nearest_vertex(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(N,) int64 index of the (V, 3) vertex nearest (Euclidean, float64) to each of the (N, 3) points."""
    points64 = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    vertices64 = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(vertices64) == 0:
        raise ValueError("nearest_vertex needs at least one vertex")
    if len(points64) == 0:
        return np.zeros(0, dtype=np.int64)
    if len(vertices64) < 2:
        return np.zeros(len(points64), dtype=np.int64)
    search = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(vertices64.astype(np.float32)))
    search.knn_index()
    pairs, _ = search.knn_search(o3d.core.Tensor(points64.astype(np.float32)), 2)
    pairs = pairs.numpy().astype(np.int64)  # (N, 2)
    distances = np.linalg.norm(vertices64[pairs] - points64[:, None, :], axis=2)
    nearest = pairs[np.arange(len(pairs)), distances.argmin(axis=1)]
    scale = np.abs(points64).max() + np.abs(vertices64).max()
    uncertain = np.abs(distances[:, 0] - distances[:, 1]) <= 2 * FLOAT32_DISTANCE_ERROR * scale
    if uncertain.any():
        nearest[uncertain] = cKDTree(vertices64).query(points64[uncertain], k=1)[1]
    return nearest
