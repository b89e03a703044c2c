"""PHOSA's joint optimisation of the object pose and intrinsic scale and the person's scale.

Object: v_o = s_o·R·(v − c) + t (BEHAVE's convention, scale about the template centre). Person: the placed
regressor body scaled about the camera centre, v_h = s_h·v_h0, which leaves its projection (and so its fit
to the keypoints and mask) unchanged and moves it only in depth. Terms: occlusion-aware silhouette and edge
term; coarse interaction (centroids) and part interaction (hand-made pairs), both only when the 2D boxes
overlap and the depth ranges are close; ordinal depth; collision (object vertices inside the body); scale
priors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import roma
import torch

from baselines.phosa.heuristics import CategoryHeuristics
from baselines.phosa.init import SilhouetteTarget
from baselines.phosa.interaction import (
    coarse_interaction_loss,
    ordinal_depth_loss,
    part_interaction_loss,
)
from chore_eval.fitting.energy import collision_loss
from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.masks import mask_bbox
from chore_eval.render.silhouette import (
    RenderBox,
    mask_anchor_loss,
    mask_centroid_and_side,
    render_depth,
    render_silhouette,
)

MAX_PART_POINTS = 400
#: The mask-anchor weight of the overlap rescue (:mod:`chore_eval.fitting.rescue`): a joint stage whose
#: object ends off its mask runs again from the same start with this anchor. On the release's example
#: photo W = 10 keeps the ball on its mask (IoU 0.82 instead of 0.00; reports/object_overlap/README.md).
RESCUE_MASK_ANCHOR = 10.0


@dataclass
class JointConfig:
    """Iterations, learning rates and loss weights of the joint stage (losses in metres and box fractions)."""

    steps: int = 120
    lr_rotation: float = 0.01
    lr_translation: float = 0.005
    lr_scale: float = 0.005
    resolution: int = 128
    depth_resolution: int = 64
    sigma: float = 1.0
    edge_weight: float = 0.02
    w_silhouette: float = 1.0
    w_coarse: float = 0.05
    w_part: float = 5.0
    w_depth: float = 1.0
    w_collision: float = 100.0
    w_person_scale: float = 100.0
    #: Weight of :func:`~chore_eval.render.silhouette.mask_anchor_loss` (0: off, the default): keeps a held
    #: object on its mask when the contact term pulls it towards a body part the mask is far from.
    w_mask_anchor: float = 0.0


@dataclass
class Scene:
    """Inputs of one view, camera frame, metres. ``centered`` (V, 3) template minus its vertex mean;
    ``obj_parts`` {part: vertex ids}; ``body_vertices`` (Vb, 3) the placed body, ``body_parts`` (Vb,) CHORE
    part labels; masks (H, W) bool at the resolution of ``K``."""

    centered: np.ndarray
    faces: np.ndarray
    obj_parts: dict[str, np.ndarray]
    body_vertices: np.ndarray
    body_faces: np.ndarray
    body_parts: np.ndarray
    K: np.ndarray
    obj_mask: np.ndarray
    person_mask: np.ndarray
    heuristics: CategoryHeuristics


@dataclass
class JointResult:
    rotation: np.ndarray
    translation: np.ndarray
    obj_scale: float
    person_scale: float
    interacting: bool
    contact_set: str | None
    losses: dict[str, float] = field(default_factory=dict)


def _expanded(box: tuple[float, float, float, float], frac: float) -> tuple[float, float, float, float]:
    u0, v0, u1, v1 = box
    du, dv = frac * (u1 - u0) / 2, frac * (v1 - v0) / 2
    return u0 - du, v0 - dv, u1 + du, v1 + dv


def boxes_overlap(a, b) -> bool:
    """Whether two (u0, v0, u1, v1) boxes intersect."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def interacting(obj_vertices: np.ndarray, body_vertices: np.ndarray, obj_box, person_box,
                heuristics: CategoryHeuristics) -> bool:
    """PHOSA's coarse test: expanded 2D boxes overlap and the depth ranges come within the threshold."""
    if obj_box is None or person_box is None:
        return False
    if not boxes_overlap(_expanded(obj_box, heuristics.box_expansion),
                         _expanded(person_box, heuristics.box_expansion)):
        return False
    oz, hz = obj_vertices[:, 2], body_vertices[:, 2]
    gap = max(oz.min() - hz.max(), hz.min() - oz.max(), 0.0)
    return gap <= heuristics.depth_threshold


def _strided(ids: np.ndarray, limit: int = MAX_PART_POINTS) -> np.ndarray:
    return ids[:: max(1, int(np.ceil(len(ids) / limit)))]


def contact_pairs(scene: Scene) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Each alternative contact set as (object vertex ids, body vertex ids) pairs (subsampled)."""
    out = {}
    for name, pairs in scene.heuristics.interactions.items():
        out[name] = [(_strided(scene.obj_parts[part]),
                      _strided(np.flatnonzero(np.isin(scene.body_parts, body)))) for part, body in pairs]
    return out


def union_box(a, b) -> tuple[float, float, float, float]:
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


def optimise_scene(scene: Scene, rotation: np.ndarray, translation: np.ndarray,
                   config: JointConfig | None = None, cull_backfaces: bool = False) -> JointResult:
    """Refine the initial object pose (rotation (3, 3), translation (3,)) jointly with both scales."""
    config = config or JointConfig()
    h = scene.heuristics
    obj_box, person_box = mask_bbox(scene.obj_mask), mask_bbox(scene.person_mask)
    if obj_box is None:
        raise ValueError("the object mask is empty: nothing to fit the silhouette to")
    target = SilhouetteTarget.from_masks(scene.obj_mask, scene.person_mask,
                                         RenderBox.around(obj_box, 1.2, config.resolution))
    V = torch.as_tensor(scene.centered, dtype=torch.float32)
    body0 = torch.as_tensor(scene.body_vertices, dtype=torch.float32)
    init_obj = scene.centered @ rotation.T + translation
    inter = interacting(init_obj, scene.body_vertices, obj_box, person_box, h)
    pairs = contact_pairs(scene)
    chosen = None
    if inter:
        with torch.no_grad():
            v0 = torch.as_tensor(init_obj, dtype=torch.float32)
            chosen = min(pairs, key=lambda n: float(part_interaction_loss(v0, body0, pairs[n])))
    # Depth order: both meshes in one box around the two masks; the person's depth scales with s_h.
    depth_box = None
    if person_box is not None:
        depth_box = RenderBox.around(union_box(obj_box, person_box), 1.1, config.depth_resolution)
        person_depth = render_depth(body0, scene.body_faces, scene.K, depth_box)
        person_hit = torch.isfinite(person_depth)
        person_finite = torch.where(person_hit, person_depth, 0.0)
        obj_front = torch.from_numpy(depth_box.crop(scene.obj_mask) > 0.5)
        person_front = torch.from_numpy(depth_box.crop(scene.person_mask) > 0.5) & ~obj_front
    body_query = MeshQuery(scene.body_vertices, scene.body_faces)
    mask_centroid, mask_side = mask_centroid_and_side(scene.obj_mask)

    R0 = torch.as_tensor(rotation, dtype=torch.float32)
    delta = torch.zeros(3, requires_grad=True)
    t = torch.as_tensor(translation, dtype=torch.float32).clone().requires_grad_(True)
    log_so = torch.tensor(float(np.log(h.scale)), requires_grad=True)
    log_sh = torch.zeros((), requires_grad=True)
    opt = torch.optim.Adam([{"params": [delta], "lr": config.lr_rotation},
                            {"params": [t], "lr": config.lr_translation},
                            {"params": [log_so, log_sh], "lr": config.lr_scale}])
    terms: dict[str, torch.Tensor] = {}
    for _ in range(config.steps + 1):
        s_o, s_h = torch.exp(log_so), torch.exp(log_sh)
        R = R0 @ roma.rotvec_to_rotmat(delta)
        v_obj = s_o * V @ R.T + t
        v_body = s_h * body0
        sil = render_silhouette(v_obj, scene.faces, scene.K, target.box, config.sigma,
                                cull_backfaces=cull_backfaces)
        terms = {"silhouette": config.w_silhouette * target.loss(sil, config.edge_weight),
                 "obj_scale": h.scale_weight * (s_o - h.scale) ** 2,
                 "person_scale": config.w_person_scale * (s_h - 1.0) ** 2,
                 "collision": config.w_collision * collision_loss(v_obj, body_query, s_h)}
        if inter:
            terms["coarse"] = config.w_coarse * coarse_interaction_loss(v_obj, v_body)
            terms["part"] = config.w_part * part_interaction_loss(v_obj, v_body, pairs[chosen])
        if config.w_mask_anchor > 0:
            # t is the object's centre: the template is centred on its vertex mean
            terms["mask_anchor"] = config.w_mask_anchor * mask_anchor_loss(t, scene.K, mask_centroid,
                                                                           mask_side)
        if depth_box is not None:
            obj_depth = render_depth(v_obj, scene.faces, scene.K, depth_box)
            # Scale only the finite depths: inf × a zero gradient would give NaN.
            scaled = torch.where(person_hit, s_h * person_finite, torch.inf)
            terms["depth"] = config.w_depth * ordinal_depth_loss(obj_depth, scaled, obj_front, person_front)
        if _ == config.steps:
            break
        loss = sum(terms.values())
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        R = roma.special_procrustes((R0 @ roma.rotvec_to_rotmat(delta)).double())
    return JointResult(rotation=R.numpy(), translation=t.detach().double().numpy(),
                       obj_scale=float(torch.exp(log_so.detach())),
                       person_scale=float(torch.exp(log_sh.detach())),
                       interacting=inter, contact_set=chosen,
                       losses={k: float(v.detach()) for k, v in terms.items()})
