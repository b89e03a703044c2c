"""Per-point and per-item training targets: exact UDFs, part labels, object pose targets.

All inputs are in one frame (a view's colour camera frame after a variant's transform), metres.
"""

from __future__ import annotations

import numpy as np

from chore_eval.geometry.distances import FASTEST_ENGINE, MeshQuery
from chore_eval.geometry.nearest import nearest_vertex_and_distance
from chore_eval.geometry.ordering import spatial_order


def unsigned_distances(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) float32 exact point-to-triangle distances (metres) from (N, 3) points to a (V, 3)/(F, 3) mesh.

    Exact BVH query (FCPW where installed, else Open3D's ``RaycastingScene``; the same values to float32
    rounding), no clamping, no sampling of the surface.
    """
    return MeshQuery(vertices, faces, engine=FASTEST_ENGINE).unsigned_distance(points)


def nearest_vertex_labels(
    points: np.ndarray, vertices: np.ndarray, vertex_labels: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) uint8 label of the body vertex nearest (Euclidean) to each of the (N, 3) points, and (N,)
    float64 distance to that vertex (metres).

    ``vertex_labels`` is (V,) integers in 0..255 (CHORE's 14 parts). The true nearest vertex (exact in
    float64), which can differ from the nearest corner of the nearest triangle. The distance bounds the
    point's distance to the body surface (a vertex lies on it).
    """
    vertex_labels = np.asarray(vertex_labels)
    if vertex_labels.shape != (len(vertices),):
        raise ValueError(f"{vertex_labels.shape} vertex labels for {len(vertices)} vertices")
    nearest, squared = nearest_vertex_and_distance(points, vertices)
    return vertex_labels[nearest].astype(np.uint8), np.sqrt(squared)


def point_targets(
    points: np.ndarray,
    human_vertices: np.ndarray,
    human_faces: np.ndarray,
    part_labels: np.ndarray,
    object_vertices: np.ndarray,
    object_faces: np.ndarray,
) -> dict[str, np.ndarray]:
    """``udf_human``, ``udf_object`` (N,) float32 and ``parts`` (N,) uint8 for (N, 3) points.

    The queries run on the points in Z-order (one sort shared by all three; about 1.5x less time than
    random order) and the results are put back in the input order. The nearest body vertex comes
    first: its distance bounds the human UDF (a vertex lies on the surface), which lets the exact
    search prune (the same values).
    """
    order = spatial_order(points)
    ordered = np.ascontiguousarray(np.asarray(points)[order])
    parts, vertex_distance = nearest_vertex_labels(ordered, human_vertices, part_labels)
    human = MeshQuery(human_vertices, human_faces, engine=FASTEST_ENGINE)
    results = {
        "udf_human": human.unsigned_distance(ordered, upper_bound=vertex_distance),
        "udf_object": unsigned_distances(ordered, object_vertices, object_faces),
        "parts": parts,
    }
    for name, values in results.items():
        unordered = np.empty_like(values)
        unordered[order] = values
        results[name] = unordered
    return results


def object_offset(object_vertices: np.ndarray, body_center: np.ndarray) -> np.ndarray:
    """(3,) object-centre offset: mean of the posed object vertices − body centre (metres)."""
    return np.asarray(object_vertices, dtype=np.float64).mean(axis=0) - np.asarray(
        body_center, dtype=np.float64
    )
