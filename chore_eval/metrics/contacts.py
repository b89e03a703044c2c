"""Body–object contacts from reconstructions (BEHAVE's 2 cm rule) and their precision / recall / F1.

Contacts are labelled on points of the object surface: sample points on the GT object (seeded), carry
them to the predicted object through the same faces and barycentric coordinates (same template topology),
and call a point in contact when its signed distance to the body mesh is below 0.02 m (inside counts).

"Inside" comes from the parity of ray crossings, a majority vote over several rays, which is exact only
for a closed body mesh. The free body model is not perfectly watertight (small openings, e.g. at the
eyes and mouth): a ray through an opening misses one crossing, so a point whose rays mostly pass through
openings gets the wrong side. Openings subtend a small angle from almost every point, so this is rare; when
it happens, a point more than 2 cm outside the body is counted as a contact (or one more than 2 cm inside is
not). The same rule runs on the predicted and the GT side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.kdtree import PointTree
from chore_eval.geometry.ordering import z_ordered
from chore_eval.geometry.sampling import MeshSampler, SurfaceSamples

CONTACT_THRESHOLD = 0.02  # metres
CONTACT_SAMPLES = 10_000
INSIDE_RAYS = 5
#: Metres kept around the vertex-distance bounds of :func:`contact_mask` (float32 distances at metre
#: coordinates are off by about 1e-7 m).
BOUND_MARGIN = 1e-5


def within_box(points: np.ndarray, vertices: np.ndarray, margin: float) -> np.ndarray:
    """(N,) bool: which of the (N, 3) ``points`` lie in the bounding box of the (V, 3) ``vertices`` grown
    by ``margin`` (metres) on every side (nothing outside it is within ``margin`` of the mesh)."""
    low, high = vertices.min(axis=0) - margin, vertices.max(axis=0) + margin
    return np.all((points >= low) & (points <= high), axis=1)


def longest_edge(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Length of the longest edge of a (V, 3) / (F, 3) triangle mesh, in the units of the vertices."""
    x, y, z = np.asarray(vertices, dtype=np.float64).T.copy()  # contiguous coordinate columns: 2x cheaper
    corners = np.asarray(faces).T.copy()
    longest = 0.0
    for start, end in ((0, 1), (1, 2), (2, 0)):
        i, j = corners[start], corners[end]
        dx, dy, dz = x[j] - x[i], y[j] - y[i], z[j] - z[i]
        longest = max(longest, float((dx * dx + dy * dy + dz * dz).max()))
    return float(np.sqrt(longest))


def contact_mask(body_vertices: np.ndarray, body_faces: np.ndarray, points: np.ndarray,
                 threshold: float = CONTACT_THRESHOLD, rays: int = INSIDE_RAYS) -> np.ndarray:
    """(N,) bool: which of the (N, 3) points have signed distance to the body mesh below ``threshold``.

    Same answer as ``signed_distance < threshold``, cheaper: points outside the body's bounding box grown
    by ``threshold`` are not in contact; of the rest, the distance to the nearest body *vertex* d_v
    (a KD-tree query, float64) decides most: d_v < threshold means the surface is closer still, and the
    surface is no closer than d_v − L/√3 (L the longest edge: every point of a triangle lies within
    L/√3 of one of its corners, the circumradius bound of a non-obtuse triangle; an obtuse one keeps
    every point within L/2 of a corner), so d_v ≥ threshold + L/√3 means it is not within the threshold.
    Only the points in between need the exact point-to-triangle distance, and the points not within the
    threshold only the ray-cast inside test (the sign, not the distance). A margin of ``BOUND_MARGIN``
    around both bounds leaves the cases where float32 rounding of the exact distance could matter to the
    exact query. All queries run in Z-order (each answer is per point, so the order changes no value).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    body_vertices = np.asarray(body_vertices, dtype=np.float64)
    near = within_box(points, body_vertices, threshold)
    mask = np.zeros(len(points), dtype=bool)
    if near.any():
        faces = np.asarray(body_faces, dtype=np.int64)
        reach = longest_edge(body_vertices, faces) / np.sqrt(3.0)
        candidates, order = z_ordered(points[near])
        # (a tree over the vertices as stored queries as fast as one over Z-ordered vertices and builds
        # in half the time: the body's 13 718 vertices fit in cache). A point farther than ``cutoff``
        # from every vertex is neither a contact nor in the band, whatever its exact vertex distance:
        # the search stops there (inf), 3x cheaper on points spread over the box.
        cutoff = threshold + reach + 2 * BOUND_MARGIN
        vertex_distance = PointTree(body_vertices).query(candidates, upper_bound=cutoff)[0]
        contact = vertex_distance < threshold - BOUND_MARGIN
        band = ~contact & (vertex_distance - reach < threshold + BOUND_MARGIN)
        query = MeshQuery(body_vertices, faces)
        if band.any():
            contact[band] = query.unsigned_distance(candidates[band]) < threshold
        undecided = ~contact
        if undecided.any():
            contact[undecided] = query.inside(candidates[undecided], nsamples=rays)
        in_order = np.empty_like(contact)
        in_order[order] = contact
        mask[near] = in_order
    return mask


def corresponding_samples(vertices_a: np.ndarray, vertices_b: np.ndarray, faces: np.ndarray, count: int,
                          rng: np.random.Generator,
                          sampler: MeshSampler | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``count`` area-weighted samples on mesh A and the points with the same faces and barycentric
    coordinates on mesh B (same topology): two (count, 3) arrays. ``sampler``: mesh A's
    :class:`~chore_eval.geometry.sampling.MeshSampler`, when the caller has one."""
    samples = (MeshSampler(vertices_a, faces) if sampler is None else sampler).sample(count, rng)
    return samples.points, samples.on(vertices_b, faces)


def contact_scores(pred_contacts: np.ndarray, gt_contacts: np.ndarray) -> dict[str, float]:
    """Precision, recall and F1 of boolean (N,) predicted contacts against GT contacts at the same points.

    Precision is NaN when nothing is predicted in contact, recall NaN when nothing is in contact in the GT,
    F1 NaN when either is; ``n_pred`` and ``n_gt`` count the contact points.
    """
    pred = np.asarray(pred_contacts, dtype=bool)
    gt = np.asarray(gt_contacts, dtype=bool)
    if pred.shape != gt.shape:
        raise ValueError(f"contact labels must correspond, got shapes {pred.shape} and {gt.shape}")
    both = float(np.count_nonzero(pred & gt))
    n_pred, n_gt = int(pred.sum()), int(gt.sum())
    precision = both / n_pred if n_pred else float("nan")
    recall = both / n_gt if n_gt else float("nan")
    if n_pred and n_gt:
        f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    else:
        f1 = float("nan")
    return {"precision": precision, "recall": recall, "f1": f1, "n_pred": n_pred, "n_gt": n_gt}


@dataclass(frozen=True)
class GroundTruthContacts:
    """The GT side of :func:`reconstruction_contacts`: ``samples`` drawn on the GT object and (count,)
    bool ``contacts``, which of their points are in contact with the GT body."""

    samples: SurfaceSamples
    contacts: np.ndarray


def ground_truth_contacts(gt_body: tuple[np.ndarray, np.ndarray], gt_object_sampler: MeshSampler, count: int,
                          rng: np.random.Generator,
                          threshold: float = CONTACT_THRESHOLD) -> GroundTruthContacts:
    """``count`` samples of the GT object's sampler (its draws from ``rng``) and their contacts with the
    (vertices, faces) ``gt_body``."""
    samples = gt_object_sampler.sample(count, rng)
    return GroundTruthContacts(samples, contact_mask(*gt_body, samples.points, threshold))


def contacts_against(gt: GroundTruthContacts, pred_body: tuple[np.ndarray, np.ndarray],
                     pred_object_vertices: np.ndarray, object_faces: np.ndarray,
                     threshold: float = CONTACT_THRESHOLD) -> dict[str, float]:
    """:func:`contact_scores` of a predicted (body, object) pair at the GT samples' faces and barycentric
    coordinates on the predicted object (topology ``object_faces``, the GT object's)."""
    pred_points = gt.samples.on(pred_object_vertices, object_faces)
    return contact_scores(contact_mask(*pred_body, pred_points, threshold), gt.contacts)


def reconstruction_contacts(pred_body: tuple[np.ndarray, np.ndarray], pred_object_vertices: np.ndarray,
                            gt_body: tuple[np.ndarray, np.ndarray], gt_object_vertices: np.ndarray,
                            object_faces: np.ndarray, rng: np.random.Generator,
                            count: int = CONTACT_SAMPLES, threshold: float = CONTACT_THRESHOLD,
                            gt_object_sampler: MeshSampler | None = None) -> dict[str, float]:
    """Contact precision / recall / F1 of a predicted (body, object) pair against the GT pair.

    ``pred_body`` and ``gt_body`` are (vertices, faces) of each body mesh (topologies may differ); the two
    objects share ``object_faces``. Both in the same frame (metres); no alignment is needed because each
    side's contacts are computed within its own reconstruction. ``gt_object_sampler``: the GT object's
    :class:`~chore_eval.geometry.sampling.MeshSampler`, when the caller has one.
    """
    sampler = gt_object_sampler or MeshSampler(gt_object_vertices, object_faces)
    gt = ground_truth_contacts(gt_body, sampler, count, rng, threshold)
    return contacts_against(gt, pred_body, pred_object_vertices, object_faces, threshold)
