"""Exact nearest-vertex queries: Open3D's KD-tree (nanoflann) in float64.

Open3D's ``NearestNeighborSearch`` on float64 tensors computes squared distances in float64, as SciPy's
``cKDTree`` does, and gives the same nearest vertex (up to exact float64 ties) at about 2.3x less CPU
on chore-prep's query points (65 against 152 ms for 110 090 points and a 13 718-vertex body, Z-ordered;
also 1.5x less than its float32 search for two neighbours followed by a float64 check of both, which
this module did before).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d


def nearest_vertex_and_distance(points: np.ndarray, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) int64 index of the (V, 3) vertex nearest (Euclidean, float64) to each of the (N, 3) points,
    and (N,) float64 squared distances to it (units of the inputs, squared)."""
    points64 = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    vertices64 = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(vertices64) == 0:
        raise ValueError("nearest_vertex needs at least one vertex")
    if len(points64) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float64)
    search = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(vertices64))
    search.knn_index()
    index, squared = search.knn_search(o3d.core.Tensor(points64), 1)
    return index.numpy().reshape(-1).astype(np.int64), squared.numpy().reshape(-1)


def nearest_vertex(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(N,) int64 index of the (V, 3) vertex nearest (Euclidean, float64) to each of the (N, 3) points."""
    return nearest_vertex_and_distance(points, vertices)[0]
