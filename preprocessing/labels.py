"""Per-point and per-item training targets: exact UDFs, part labels, object pose targets.

All inputs are in one frame (a view's colour camera frame after a variant's transform), metres.
"""

from __future__ import annotations

import numpy as np

from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.nearest import nearest_vertex
from chore_eval.geometry.ordering import spatial_order


def unsigned_distances(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) float32 exact point-to-triangle distances (metres) from (N, 3) points to a (V, 3)/(F, 3) mesh.

    Exact BVH query (Open3D ``RaycastingScene``), no clamping, no sampling of the surface.
    """
    return MeshQuery(vertices, faces).unsigned_distance(points)


def nearest_vertex_labels(points: np.ndarray, vertices: np.ndarray, vertex_labels: np.ndarray) -> np.ndarray:
    """(N,) uint8 label of the body vertex nearest (Euclidean) to each of the (N, 3) points.

    ``vertex_labels`` is (V,) integers in 0..255 (CHORE's 14 parts). The true nearest vertex (exact in
    float64), which can differ from the nearest corner of the nearest triangle.
    """
    vertex_labels = np.asarray(vertex_labels)
    if vertex_labels.shape != (len(vertices),):
        raise ValueError(f"{vertex_labels.shape} vertex labels for {len(vertices)} vertices")
    return vertex_labels[nearest_vertex(points, vertices)].astype(np.uint8)


def point_targets(
    points: np.ndarray,
    human_vertices: np.ndarray,
    human_faces: np.ndarray,
    part_labels: np.ndarray,
    object_vertices: np.ndarray,
    object_faces: np.ndarray,
) -> dict[str, np.ndarray]:
    """``udf_human``, ``udf_object`` (N,) float32 and ``parts`` (N,) uint8 for (N, 3) points.

    The three queries run on the points in Z-order (one sort shared by all three) and the results are
    put back in the input order: same values, about 1.5x less time than querying in random order.
    """
    order = spatial_order(points)
    ordered = np.ascontiguousarray(np.asarray(points)[order])
    results = {
        "udf_human": unsigned_distances(ordered, human_vertices, human_faces),
        "udf_object": unsigned_distances(ordered, object_vertices, object_faces),
        "parts": nearest_vertex_labels(ordered, human_vertices, part_labels),
    }
    for name, values in results.items():
        unordered = np.empty_like(values)
        unordered[order] = values
        results[name] = unordered
    return results


def pca_axes(vertices: np.ndarray) -> np.ndarray:
    """(3, 3) principal axes of (V, 3) vertices, one unit axis per row, by decreasing variance.

    CHORE's rotation target: scikit-learn ``PCA(3).fit(vertices).components_`` as scikit-learn <= 1.4
    computed it (the release's environment), with that version's data-based sign rule
    (:func:`pca_sign_rule`). Written out here so that the installed scikit-learn (>= 1.5 changed the
    rule) never decides the targets. The axes turn with the object: for a rotation R,
    ``pca_axes(V @ R.T) == pca_axes(V) @ R.T`` (up to the ties in :func:`pca_sign_rule`), so
    ``chore_eval.geometry.rotations.rotation_from_pca_axes`` recovers R from them. Axes are invariant
    under the variants' positive scaling and translation.
    """
    centred = np.asarray(vertices, dtype=np.float64)
    centred = centred - centred.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return pca_sign_rule(vt, centred)


#: Projections within this fraction of an axis's largest |projection| count as tied (float32 storage
#: of vertices metres from the camera rounds projections by ~1e-6 of an object's size).
PCA_TIE_TOLERANCE = 1e-5


def pca_sign_rule(axes: np.ndarray, centred_vertices: np.ndarray) -> np.ndarray:
    """(3, 3) axes (one per row) signed so that, on each axis, the vertex of largest |projection|
    projects positively; ``centred_vertices`` (V, 3) are the vertices minus their mean.

    This is scikit-learn <= 1.4's ``svd_flip(U, Vt, u_based_decision=True)`` (``U·S`` holds the
    projections): a rule on the data, so it turns with the object. (scikit-learn >= 1.5 makes the
    largest *entry* of each axis positive, a rule tied to the camera's coordinate axes.)

    Ties: an object with a mirror plane across an axis, or a half-turn about a perpendicular axis (a
    box, a ball, a stool, most furniture left to right), has two vertices of equal and opposite
    largest projection on that axis. scikit-learn's choice between them is decided by rounding, so
    its target flips between poses. Here projections within :data:`PCA_TIE_TOLERANCE` of the largest
    are tied and the lowest vertex index among them decides: the same vertex in every pose, so for a
    mesh whose posed copies keep the template's vertex order the rule still turns with the object
    (the same as scikit-learn wherever scikit-learn's choice was not rounding noise). The image
    cannot tell such symmetric poses apart, so a *predicted* axis can still come out as either
    symmetric equivalent, and a rotation recovered from it is right only modulo that symmetry. A zero
    projection keeps the axis as given. Axes of equal variance (a ball, a cylinder's two cross axes)
    are themselves not unique: any rotation within their plane is as good, whatever the sign rule.
    """
    axes = np.asarray(axes, dtype=np.float64)
    projections = np.asarray(centred_vertices, dtype=np.float64) @ axes.T  # (V, 3)
    magnitude = np.abs(projections)
    tied = magnitude >= (1.0 - PCA_TIE_TOLERANCE) * magnitude.max(axis=0)
    extreme = projections[tied.argmax(axis=0), np.arange(len(axes))]  # lowest index among the tied
    signs = np.sign(extreme)
    signs[signs == 0] = 1.0
    return axes * signs[:, None]


def object_rotation_in_view(
    object_rotation_world: np.ndarray, world_to_view_rotation: np.ndarray
) -> np.ndarray:
    """(3, 3) rotation of the object template in the view frame: R_view = R_world→view · R_object.

    BEHAVE poses the template as v_world = R_object·(v − c) + t; moving to the view frame left-multiplies
    by the world→view rotation. Scaling and translation variants leave this rotation unchanged.
    """
    return np.asarray(world_to_view_rotation, dtype=np.float64) @ np.asarray(
        object_rotation_world, dtype=np.float64
    )


def object_offset(object_vertices: np.ndarray, body_center: np.ndarray) -> np.ndarray:
    """(3,) object-centre offset: mean of the posed object vertices − body centre (metres)."""
    return np.asarray(object_vertices, dtype=np.float64).mean(axis=0) - np.asarray(
        body_center, dtype=np.float64
    )
