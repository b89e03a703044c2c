"""The CHORE fitter's loss terms as pure torch functions (camera frame, metres;
``docs/fitter.md#energy-terms``).

Each function returns the *unweighted* term; the caller multiplies by the release weight
(``FitWeights``) and the phase's decay. Points are (N, 3) tensors; gradients flow to every tensor
argument that requires them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.kdtree import PointTree


def clamped_udf(udf: torch.Tensor, clamp: float) -> torch.Tensor:
    """mean_i min(udf_i, clamp) over (N,) predicted distances (metres): CHORE's data term; ()."""
    return udf.clamp(max=clamp).mean()


# ---- human stage (docs/fitter.md#the-human-stage) -------------------------------------------------

def part_term(logits: torch.Tensor, labels: torch.Tensor, reference_count: int = 6890) -> torch.Tensor:
    """``reference_count``·mean cross-entropy of (N, 14) part logits against the (N,) vertex labels.

    CHORE sums the cross-entropy over SMPL's 6 890 vertices; scaling the mean keeps its weight whatever
    the number of vertices queried (a subset, or the free model's 13 718).
    """
    return reference_count * F.cross_entropy(logits, labels, reduction="mean")


def keypoint_term(uv: torch.Tensor, keypoints: torch.Tensor, crop_side: float, min_conf: float = 0.3,
                  reference: int = 512) -> torch.Tensor:
    """CHORE's ``j2d``: mean over the 25 joints of c_j·‖(u_j − k_j)·reference/crop_side‖².

    ``uv`` (25, 2) projected BODY_25 joints and ``keypoints`` (25, 3) OpenPose [u, v, confidence], both
    real image pixels; confidences below ``min_conf`` count as 0. Residuals are measured in pixels of
    the crop of side ``crop_side`` (the one cut from the image) resized to ``reference``, as CHORE's
    512² network input.
    """
    conf = keypoints[:, 2] * (keypoints[:, 2] >= min_conf)
    residual = (uv - keypoints[:, :2]) * (reference / crop_side)
    return (conf * (residual * residual).sum(dim=-1)).mean()


def depth_term(center_z: torch.Tensor, z_target: float) -> torch.Tensor:
    """CHORE's ``smplz``: (z − z_target)² of the body's MidHip depth."""
    return ((center_z - z_target) ** 2).reshape(())


def pose_init_term(body_pose: torch.Tensor, body_pose0: torch.Tensor) -> torch.Tensor:
    """CHORE's ``pinit``: Σ (θ − θ⁰)² over the 63 body-pose values (the hands are not optimised)."""
    return ((body_pose - body_pose0) ** 2).sum()


def gaussian_pose_prior(body_pose: torch.Tensor, mean: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """‖(θ − μ)·L‖² of the 63 body-pose values under a Gaussian prior with mean μ (63,) and precision
    factor L (63, 63) (IP-Net/CHORE layout ``th_Mahalanobis``). Only with a user-supplied file."""
    d = (body_pose.reshape(-1) - mean) @ factor
    return (d * d).sum()


# ---- object stage (docs/fitter.md#the-object-stage) -----------------------------------------------

def scale_prior(scale: torch.Tensor, target: float = 1.0) -> torch.Tensor:
    """mean (s − target)²: CHORE pulls the object scale toward 1, not toward its initial value; ()."""
    return ((scale - target) ** 2).mean()


def object_center_term(object_center: torch.Tensor, offsets: torch.Tensor, human_center: torch.Tensor
                       ) -> torch.Tensor:
    """Σ_xyz (c − (ĉ_h + mean_i offsets_i))²: the posed object centre ``object_center`` (3,) against the
    centre the network predicts, the fixed body-centre estimate ``human_center`` (3,) plus the mean of the
    object-offset field ``offsets`` (N, 3) at the object points (its gradient is kept, as in the
    release); ()."""
    return ((object_center - (human_center + offsets.mean(dim=0))) ** 2).sum()


def translation_anchor(t: torch.Tensor, t_ref: torch.Tensor) -> torch.Tensor:
    """mean_xyz (t − t_ref)²: keeps the silhouette phase near the translation it started from; ()."""
    return ((t - t_ref) ** 2).mean()


@dataclass
class ContactInfo:
    """What :func:`contact_term` paired: contact counts on each side before any fallback, the parts
    present on both sides, and which side (if any) fell back to its whole point set."""

    body_contacts: int
    object_contacts: int
    parts: list[int]
    fallback: str | None  # None | "body" (no body contacts: all body points) | "object" | "none" (no term)

    def as_dict(self) -> dict:
        return {"body_contacts": self.body_contacts, "object_contacts": self.object_contacts,
                "parts": self.parts, "pairs": len(self.parts), "fallback": self.fallback}


def _nearest_sq(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """(len(src),) squared distance from each src point to its nearest dst point. The pairing comes from
    a KD-tree without gradient; the distance is recomputed in torch on the gathered pairs, which gives
    exactly the value and the gradient of a brute-force minimum (the argmin is locally constant)."""
    with torch.no_grad():
        idx = PointTree(dst.detach().double().numpy()).query(src.detach().double().numpy())[1]
    return ((src - dst[torch.as_tensor(idx, dtype=torch.long)]) ** 2).sum(dim=-1)


def _pull(squared: torch.Tensor, margin: float) -> torch.Tensor:
    """(N,) squared nearest distances d², or max(d − margin, 0)² for a positive margin."""
    if margin <= 0:
        return squared
    # the epsilon keeps sqrt's gradient finite at coincident points (they are inside the margin anyway)
    return torch.clamp(torch.sqrt(squared + 1e-12) - margin, min=0.0) ** 2


def contact_term(body_points: torch.Tensor, body_labels: np.ndarray | torch.Tensor,
                 body_contact: np.ndarray | torch.Tensor, object_points: torch.Tensor,
                 object_labels: np.ndarray | torch.Tensor, object_contact: np.ndarray | torch.Tensor,
                 margin: float = 0.0) -> tuple[torch.Tensor | None, ContactInfo]:
    """CHORE's part-grouped contact term (``docs/fitter.md#contacts-o3``).

    body_points (Nb, 3) with their own part labels (Nb,) and contact flags (Nb,) (predicted object UDF
    < 0.08 m); object_points (No, 3) with the argmax of the predicted part field (No,) and contact flags
    (No,) (predicted human UDF < 0.08 m).

    With no contacts on either side the term is absent (``None``). When only one side has contacts, the
    *whole* point set of the other side stands in for its contacts (the release's fallback). For each
    part j present on both sides, H_j and O_j are the points labelled j; the pair's value is the squared
    chamfer mean_{o∈O_j} min_h ‖o − h‖² + mean_{h∈H_j} min_o ‖h − o‖² (pytorch3d's ``chamfer_distance``
    with point-mean reduction), and the term is the mean over the pairs (not the paper's sum). With
    contacts but no shared part the term is absent too. ``margin`` > 0 (metres) replaces each squared
    nearest distance d² by max(d − margin, 0)²: pairs within the margin pull nothing (``FitQuirks.
    contact_hinge``; 0 is the release). Returns (() tensor or None, ContactInfo).
    """
    mh = np.asarray(torch.as_tensor(body_contact).cpu(), dtype=bool).reshape(-1)
    mo = np.asarray(torch.as_tensor(object_contact).cpu(), dtype=bool).reshape(-1)
    lh = np.asarray(torch.as_tensor(body_labels).cpu()).reshape(-1)
    lo = np.asarray(torch.as_tensor(object_labels).cpu()).reshape(-1)
    if len(mh) != len(body_points) or len(lh) != len(body_points):
        raise ValueError(f"{len(body_points)} body points but {len(lh)} labels and {len(mh)} contact flags")
    if len(mo) != len(object_points) or len(lo) != len(object_points):
        raise ValueError(f"{len(object_points)} object points but {len(lo)} labels and {len(mo)} contact "
                         "flags")
    ch, co = int(mh.sum()), int(mo.sum())
    if ch + co == 0:
        return None, ContactInfo(0, 0, [], "none")
    fallback = "body" if ch == 0 else "object" if co == 0 else None
    h_idx = np.flatnonzero(mh) if ch else np.arange(len(body_points))
    o_idx = np.flatnonzero(mo) if co else np.arange(len(object_points))
    parts = sorted(set(lh[h_idx].tolist()) & set(lo[o_idx].tolist()))
    if not parts:
        return None, ContactInfo(ch, co, [], fallback)
    total = object_points.new_zeros(())
    for j in parts:
        H = body_points[torch.as_tensor(h_idx[lh[h_idx] == j])]
        O = object_points[torch.as_tensor(o_idx[lo[o_idx] == j])]
        total = total + _pull(_nearest_sq(O, H), margin).mean() + _pull(_nearest_sq(H, O), margin).mean()
    return total / len(parts), ContactInfo(ch, co, [int(j) for j in parts], fallback)


def collision_loss(obj_vertices: torch.Tensor, body_query: MeshQuery,
                   person_scale: torch.Tensor | float = 1.0) -> torch.Tensor:
    """Mean squared depth of the object points inside the body (body = person_scale × the mesh in
    ``body_query``, scaled about the camera centre). Inside is the ray-parity test
    (:meth:`MeshQuery.inside`, the sign of the signed distance at a fifth of its cost); the nearest
    surface point of each inside point is exact (Open3D) and held fixed, so the gradient pushes it out; ().

    Used by the PHOSA-style baseline (weight 100 on its vertices) and by CHORE's contact phase, where it
    stands in for the release's BVH triangle-penetration term (weight 9;
    ``docs/fitter.md#collision-o3``)."""
    scale = torch.as_tensor(person_scale, dtype=obj_vertices.dtype)
    with torch.no_grad():
        pts = (obj_vertices / scale).numpy()
        inside = body_query.inside(pts)
    if not inside.any():
        return obj_vertices.new_zeros(())
    idx = np.flatnonzero(inside)
    closest, _ = body_query.closest_points(pts[idx])
    surface = torch.as_tensor(closest, dtype=obj_vertices.dtype) * scale
    return ((obj_vertices[idx] - surface) ** 2).sum() / len(obj_vertices)
