"""Exact nearest-vertex queries in float64 (:class:`chore_eval.geometry.kdtree.PointTree`).

On chore-prep's query points (110 090 points, a 13 718-vertex body, Z-ordered) pykdtree's search takes
54 ms CPU against 60-65 ms for Open3D's float64 ``NearestNeighborSearch`` (nanoflann), which this module
used before and which gives the same vertex and squared distance (up to exact float64 ties).
"""

from __future__ import annotations

import numpy as np

from chore_eval.geometry.kdtree import PointTree


def nearest_vertex_and_distance(points: np.ndarray, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) int64 index of the (V, 3) vertex nearest (Euclidean, float64) to each of the (N, 3) points,
    and (N,) float64 squared distances to it (units of the inputs, squared)."""
    vertices64 = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(vertices64) == 0:
        raise ValueError("nearest_vertex needs at least one vertex")
    squared, index = PointTree(vertices64).query(points, squared=True)
    return index, squared


def nearest_vertex(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(N,) int64 index of the (V, 3) vertex nearest (Euclidean, float64) to each of the (N, 3) points."""
    return nearest_vertex_and_distance(points, vertices)[0]
