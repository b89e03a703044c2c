"""Per-frame scoring of one human–object reconstruction against its ground truth (pure arrays).

Everything is in one view's colour camera frame, in metres. The reconstruction Chamfers
(``chamfer_human``, ``chamfer_object``) are computed after a similarity Procrustes from prediction to GT
estimated on the body vertices, plus the object vertices when the protocol says so and the prediction
has an object; the same transform moves both predicted meshes. The human-only metrics (``v2v_human``,
``chamfer_human_body``) are always after a Procrustes on the body vertices alone, for every method, as
the paper's human table (Table 2) does. Pose metrics (joints, object 6DoF) and contacts use the
unaligned prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chore_eval.geometry.procrustes import SimilarityTransform, similarity_transform
from chore_eval.geometry.sampling import MeshSampler, sample_surface
from chore_eval.metrics.contacts import CONTACT_SAMPLES, CONTACT_THRESHOLD, contacts_against
from chore_eval.metrics.joints import auc, mpjpe, pa_mpjpe, pck
from chore_eval.metrics.object_pose import (
    Symmetries,
    mspd_points,
    mssd_points,
    object_diameter,
    rotation_error_deg,
)
from chore_eval.metrics.protocols import Protocol
from chore_eval.metrics.sharing import Part, SharedGroundTruth
from chore_eval.metrics.surfaces import chamfer_distance, v2v_error

NAN = float("nan")

#: The per-frame metrics :func:`score_reconstruction` returns (distances in metres).
FRAME_METRICS = (
    "chamfer_human", "chamfer_object", "v2v_human", "chamfer_human_body", "procrustes_scale",
    "mpjpe", "pa_mpjpe", "pck", "auc",
    "mssd", "mspd", "rotation_error", "object_diameter",
    "contact_precision", "contact_recall", "contact_f1",
)


@dataclass
class Reconstruction:
    """One frame's human (and optionally object) meshes in a camera frame, metres.

    ``joints`` are the 24 evaluation joints when known. ``object_rotation`` / ``object_translation`` map the
    centred template to the object (used by the 6DoF metrics); ``object_faces`` is the template's topology.
    """

    body_vertices: np.ndarray  # (V, 3)
    body_faces: np.ndarray  # (F, 3)
    joints: np.ndarray | None = None  # (24, 3)
    object_vertices: np.ndarray | None = None  # (W, 3)
    object_faces: np.ndarray | None = None  # (G, 3)
    object_rotation: np.ndarray | None = None  # (3, 3)
    object_translation: np.ndarray | None = None  # (3,)

    @property
    def has_object(self) -> bool:
        return self.object_vertices is not None


def _surface_chamfer(pred: MeshSampler, gt: SharedGroundTruth, part: Part, count: int,
                     rng: np.random.Generator) -> float:
    """Chamfer of ``count`` samples on ``pred`` and, drawn after them, ``count`` on the GT ``part``."""
    pred_pts = pred.sample(count, rng).points
    return chamfer_distance(pred_pts, gt.surface(part, count, rng))


def protocol_alignment(pred: Reconstruction, gt: Reconstruction,
                       protocol: Protocol) -> tuple[SimilarityTransform, str]:
    """The protocol's similarity transform from ``pred`` to ``gt`` and what it was estimated on
    ("body+object", or "body" for the body-only protocol and human-only predictions). ValueError when
    the meshes do not correspond (different vertex counts) or only the prediction has an object."""
    if gt.object_vertices is None and pred.has_object:
        raise ValueError("the prediction has an object but the ground truth has none")
    if len(pred.body_vertices) != len(gt.body_vertices):
        raise ValueError(f"predicted body has {len(pred.body_vertices)} vertices, GT body "
                         f"{len(gt.body_vertices)}: Procrustes needs the same topology")
    use_object = pred.has_object and protocol.alignment == "body+object"
    if pred.has_object and len(pred.object_vertices) != len(gt.object_vertices):
        raise ValueError(f"predicted object has {len(pred.object_vertices)} vertices, GT object "
                         f"{len(gt.object_vertices)}: expected the template's topology")
    src, dst = [pred.body_vertices], [gt.body_vertices]
    if use_object:
        src.append(pred.object_vertices)
        dst.append(gt.object_vertices)
    return similarity_transform(np.concatenate(src), np.concatenate(dst)), ("body+object" if use_object
                                                                            else "body")


def score_point_clouds(human_points: np.ndarray, object_points: np.ndarray | None,
                       align: SimilarityTransform, gt: Reconstruction, protocol: Protocol,
                       rng: np.random.Generator) -> dict[str, float]:
    """Chamfer of reconstructed point clouds (N, 3) / (M, 3), moved by ``align``, to ``protocol.samples``
    points on each GT surface (ablation row a: the neural reconstruction, aligned by the transform of
    the fitted meshes). The points are used as they are, without resampling. Metres; NaN for an absent or
    empty cloud."""
    out = {"chamfer_human": NAN, "chamfer_object": NAN}
    for key, points, vertices, faces in (("chamfer_human", human_points, gt.body_vertices, gt.body_faces),
                                         ("chamfer_object", object_points, gt.object_vertices,
                                          gt.object_faces)):
        if points is None or len(points) == 0 or vertices is None:
            continue
        gt_points, _ = sample_surface(vertices, faces, protocol.samples, rng)
        out[key] = chamfer_distance(align(np.asarray(points, dtype=np.float64)), gt_points)
    return out


def score_reconstruction(pred: Reconstruction, gt: Reconstruction, protocol: Protocol,
                         rng: np.random.Generator, K: np.ndarray | None = None,
                         template_points: np.ndarray | None = None,
                         symmetries: Symmetries = None, contacts: bool = True,
                         shared: SharedGroundTruth | None = None) -> dict[str, float | str]:
    """All per-frame metrics of :data:`FRAME_METRICS` (NaN where not applicable) plus ``alignment``.

    ``K`` (3, 3) enables MSPD; ``template_points`` (W, 3), the centred template the GT pose acts on,
    enables MSSD / MSPD / rotation error (with ``symmetries`` as in :mod:`.object_pose`). ``shared``: the
    :class:`~chore_eval.metrics.sharing.SharedGroundTruth` of ``gt``, when several reconstructions of the
    frame are scored against it, each with its own generator in the frame's initial state (the values are
    those of a call without it). Raises ValueError when the predicted and GT meshes do not correspond
    (different vertex counts) where alignment needs it, or ``shared`` holds another GT.
    """
    if shared is None:
        shared = SharedGroundTruth(gt)
    elif shared.gt is not gt:
        raise ValueError("shared holds the draws of another ground truth")
    out: dict[str, float | str] = dict.fromkeys(FRAME_METRICS, NAN)
    align, out["alignment"] = protocol_alignment(pred, gt, protocol)
    out["procrustes_scale"] = align.scale
    use_object = out["alignment"] == "body+object"

    # The GT draws come from ``shared``, in this order (see chore_eval.metrics.sharing).
    out["chamfer_human"] = _surface_chamfer(MeshSampler(align(pred.body_vertices), pred.body_faces), shared,
                                            "body", protocol.samples, rng)
    body_only = similarity_transform(pred.body_vertices, gt.body_vertices) if use_object else align
    body_only_vertices = body_only(pred.body_vertices)
    out["v2v_human"] = v2v_error(body_only_vertices, gt.body_vertices)
    if pred.has_object:
        obj_faces = pred.object_faces if pred.object_faces is not None else gt.object_faces
        out["chamfer_object"] = _surface_chamfer(MeshSampler(align(pred.object_vertices), obj_faces),
                                                 shared, "object", protocol.samples, rng)

    if pred.joints is not None and gt.joints is not None:
        out.update(_joint_metrics(pred.joints, gt.joints))

    if pred.has_object and template_points is not None and gt.object_rotation is not None:
        out.update(_object_pose_metrics(pred, gt, K, template_points, symmetries))

    if contacts and pred.has_object:
        gt_contacts = shared.contacts(CONTACT_SAMPLES, CONTACT_THRESHOLD, rng)
        scores = contacts_against(gt_contacts, (pred.body_vertices, pred.body_faces), pred.object_vertices,
                                  gt.object_faces)
        out["contact_precision"] = scores["precision"]
        out["contact_recall"] = scores["recall"]
        out["contact_f1"] = scores["f1"]
    if use_object:  # drawn last, so the samples of every other metric do not depend on it
        out["chamfer_human_body"] = _surface_chamfer(MeshSampler(body_only_vertices, pred.body_faces),
                                                     shared, "body", protocol.samples, rng)
    else:
        out["chamfer_human_body"] = out["chamfer_human"]
    return out


def _joint_metrics(pred_joints: np.ndarray, gt_joints: np.ndarray) -> dict[str, float]:
    return {"mpjpe": mpjpe(pred_joints, gt_joints), "pa_mpjpe": pa_mpjpe(pred_joints, gt_joints),
            "pck": pck(pred_joints, gt_joints), "auc": auc(pred_joints, gt_joints)}


def _object_pose_metrics(pred: Reconstruction, gt: Reconstruction, K: np.ndarray | None,
                         template_points: np.ndarray, symmetries: Symmetries) -> dict[str, float]:
    pts = np.asarray(template_points, dtype=np.float64)
    out = {
        "mssd": mssd_points(pred.object_vertices, gt.object_rotation, gt.object_translation, pts, symmetries),
        "object_diameter": object_diameter(pts),
    }
    if K is not None:
        out["mspd"] = mspd_points(pred.object_vertices, gt.object_rotation, gt.object_translation, K, pts,
                                  symmetries)
    if pred.object_rotation is not None:
        out["rotation_error"] = rotation_error_deg(pred.object_rotation, gt.object_rotation, symmetries)
    return out
