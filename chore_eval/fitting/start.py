"""Initialisation of a view's fit: field estimates, the body's start, the object's start
(``docs/fitter.md#initialisation``).

- :func:`field_estimates`: the body centre, object offset and rotation-field means, taken over points
  on the predicted surfaces. ``rays`` (the ``fast`` profiles): mask pixels lifted along the camera rays
  to the depth of lowest UDF near z0, then projected onto the zero level; ``neural`` (the release): the
  neural reconstruction's points (:func:`chore_eval.model.generator.surface_points`). The
  estimators are CHORE's (means of the fields), over different points.
- :func:`human_init`: the FrankMocap pose and shape, hands flat, placed at the predicted body centre.
- :func:`rotation_init`: R0 = SO3(B̄ᵀ·A) from the mean predicted PCA axes B̄ and the template's axes A
  (rows), exact for an exact prediction under the data-based PCA sign rule; SO3(B̄) for a ``matrix``
  target; the identity for ablation row d.
- :func:`object_init`: rotation, translation t0 = ĥ + ō (or the fitted body centre, row e) and scale
  s0 = the body's height ratio, plus the seeded surface samples the object terms are evaluated at.

Everything here is in the fit frame (:mod:`chore_eval.fitting.fit_frame`), metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from chore_eval.behave.templates import ObjectTemplate
from chore_eval.body.skeleton import body_center as joints_body_center
from chore_eval.fitting.fields import FieldQuery
from chore_eval.fitting.fit_config import EstimateSchedule, FitConfig
from chore_eval.fitting.fit_frame import FitCamera
from chore_eval.geometry.camera import backproject
from chore_eval.geometry.pca import pca_axes
from chore_eval.geometry.sampling import sample_surface
from chore_eval.model.generator import (
    DEFAULT_BOX,
    GeneratedSurface,
    project_to_zero_level,
    release_surface_points,
    surface_points,
)
from chore_eval.model.rotation_field import rotation_from_field
from chore_eval.model.variants import DEFAULT_Z0, DIRECT_PERSPECTIVE


class FitInputError(ValueError):
    """A view the fitter cannot start from (e.g. both masks empty); the message says why."""


@dataclass
class FieldEstimates:
    """Means of the predicted fields over points on the predicted surfaces (fit frame).

    ``body_center`` (3,) mean body-centre field over ``human_points`` (M, 3); ``object_offset`` (3,) and
    ``rotation_mean`` (3, 3) (raw mean of the rotation field) over ``object_points`` (K, 3);
    ``human_parts`` (M,) argmax part labels; ``counts`` rays cast, kept and projected per target;
    ``mode`` ``rays`` or ``neural``.
    """

    body_center: np.ndarray
    object_offset: np.ndarray
    rotation_mean: np.ndarray
    human_points: np.ndarray
    object_points: np.ndarray
    human_parts: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)
    mode: str = "rays"


@dataclass(frozen=True)
class FitTemplate:
    """The object template as the fitter uses it: ``vertices`` (V, 3) centred on their mean (the frame of
    BEHAVE's and the prediction layout's object pose), ``faces`` (F, 3), ``axes`` (3, 3) its PCA axes
    (rows, the rotation target's sign rule), ``closed`` whether back faces can be culled."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    axes: np.ndarray
    closed: bool = False


@dataclass
class HumanInit:
    """The body's start: ``pose`` (P,) in the model's layout (hands flat), ``betas`` (L,), ``trans``
    (3,), and ``pose0`` (63,) the body pose the ``pinit`` term stays near."""

    pose: np.ndarray
    betas: np.ndarray
    trans: np.ndarray
    pose0: np.ndarray


@dataclass
class ObjectInit:
    """The object's start in CHORE's parametrisation, posed as s·(R·v + t) on the centred template.

    ``R`` (3, 3), ``t`` (3,), ``s``; ``candidates`` (C, 3, 3) the rotations to choose from at init
    (R alone, or the four 180° turns of ``field-best4``: the object stage keeps the one with the lowest
    ``object + mask`` loss); ``samples`` (N, 3) area-weighted surface samples of the centred template
    (seeded); ``source`` how each part was obtained (for ``chore.json``).
    """

    R: np.ndarray
    t: np.ndarray
    s: float
    candidates: np.ndarray
    samples: np.ndarray
    source: dict[str, Any] = field(default_factory=dict)


# ---- field estimates ---------------------------------------------------------------------------------

def _pixels(mask: np.ndarray, fallback: np.ndarray, count: int, min_pixels: int,
            rng: np.random.Generator) -> np.ndarray:
    """(count, 2) pixel positions drawn uniformly from ``mask`` (``fallback`` when it is too small),
    jittered within each pixel."""
    rows, cols = np.nonzero(np.asarray(mask) > 0.5)
    if len(rows) < min_pixels:
        rows, cols = np.nonzero(np.asarray(fallback) > 0.5)
    if not len(rows):
        raise FitInputError("person and object masks are both empty: no pixels to cast rays from")
    pick = rng.choice(len(rows), size=count, replace=count > len(rows))
    uv = np.stack([cols[pick], rows[pick]], axis=1).astype(np.float64)
    return uv + rng.uniform(-0.5, 0.5, size=uv.shape)


def _ray_points(camera: FitCamera, uv: np.ndarray, depths: np.ndarray) -> np.ndarray:
    """(N, D, 3) points on the rays of (N, 2) pixels at the (D,) depths."""
    z = np.broadcast_to(depths[None, :], (len(uv), len(depths)))
    uvs = np.broadcast_to(uv[:, None, :], (len(uv), len(depths), 2))
    if camera.orthographic:
        K = camera.K_eff
        xy = (uvs - K[:2, 2]) / np.array([K[0, 0], K[1, 1]]) * camera.z0
        return np.concatenate([xy, z[..., None]], axis=-1)
    return backproject(uvs, z, camera.K_eff)


def _ray_surface_points(fields: FieldQuery, channel: str, camera: FitCamera, uv: np.ndarray,
                        schedule: EstimateSchedule) -> tuple[np.ndarray, dict[str, int]]:
    """Points on the zero level of one UDF from rays through ``uv`` (see the module docstring)."""
    if camera.variant == DIRECT_PERSPECTIVE:
        depths = np.linspace(*schedule.direct_range, schedule.direct_depths)
    else:
        depths = camera.z0 + np.linspace(-schedule.depth_half_range, schedule.depth_half_range,
                                         schedule.depths)
    points = _ray_points(camera, uv, depths)
    with torch.no_grad():
        flat = torch.as_tensor(points.reshape(-1, 3), dtype=torch.float32)
        f = getattr(fields(flat, ("udf",)), channel)
    f = f.reshape(len(uv), len(depths)).cpu().numpy()
    best = f.argmin(axis=1)
    best_f = f[np.arange(len(uv)), best]
    candidates = points[np.arange(len(uv)), best]
    keep = best_f < schedule.ray_keep
    if keep.sum() < schedule.min_points:
        keep = np.zeros(len(uv), dtype=bool)
        keep[np.argsort(best_f, kind="stable")[:schedule.min_points]] = True

    def udf(p: torch.Tensor) -> torch.Tensor:
        return getattr(fields(p, ("udf",)), channel)

    projected, final = project_to_zero_level(udf, torch.as_tensor(candidates[keep], dtype=torch.float32),
                                             steps=schedule.steps)
    projected, final = projected.cpu().numpy().astype(np.float64), final.cpu().numpy()
    on = final < schedule.threshold
    if on.sum() < schedule.min_points:
        on = np.zeros(len(final), dtype=bool)
        on[np.argsort(final, kind="stable")[:schedule.min_points]] = True
    return projected[on], {"rays": len(uv), "kept": int(keep.sum()), "surface": int(on.sum())}


def _neural_surface_points(fields: FieldQuery, channel: str, camera: FitCamera, schedule: EstimateSchedule,
                           rng: np.random.Generator) -> tuple[np.ndarray, GeneratedSurface | None]:
    """The ``schedule.generator``'s surface points of one UDF; the release's also returns the fields it
    read (before its last step), the toolkit's None (the fields are read at its points)."""
    lo, hi = (np.array(b, dtype=np.float64) for b in DEFAULT_BOX)
    if camera.variant == DIRECT_PERSPECTIVE:
        lo[2], hi[2] = schedule.direct_range
    else:  # the release's box is around the default z0; follow the fit's z0
        lo[2], hi[2] = lo[2] - DEFAULT_Z0 + camera.z0, hi[2] - DEFAULT_Z0 + camera.z0

    box = (tuple(lo), tuple(hi))
    if schedule.generator == "release":
        surface = release_surface_points(fields, channel, rng, count=schedule.neural_points,
                                         initial=schedule.neural_initial, box=box,
                                         threshold=schedule.threshold, steps=schedule.neural_steps)
        return surface.points, surface

    def udf(p: torch.Tensor) -> torch.Tensor:
        return getattr(fields(p, ("udf",)), channel)

    return surface_points(udf, rng, count=schedule.neural_points, initial=schedule.neural_initial,
                          box=box, threshold=schedule.threshold, steps=schedule.neural_steps), None


def field_estimates(fields: FieldQuery, camera: FitCamera, person_mask: np.ndarray, obj_mask: np.ndarray,
                    rng: np.random.Generator, config: FitConfig) -> FieldEstimates:
    """The :class:`FieldEstimates` of one view by ``config.init`` (``rays`` or ``neural``).

    Masks are (H, W) in the pixels ``camera.K`` describes. A ``neural`` target that finds no surface
    point falls back to ``rays`` (``counts`` says so). With the release's generator the means run over
    the fields it read before its last step (:func:`release_surface_points`), otherwise over the fields
    at the points.
    """
    schedule = config.estimates
    union = (np.asarray(person_mask) > 0.5) | (np.asarray(obj_mask) > 0.5)
    counts: dict[str, int] = {}
    clouds, read = {}, {}
    for target, channel, mask in (("human", "udf_human", person_mask), ("object", "udf_object", obj_mask)):
        points, surface = np.zeros((0, 3)), None
        if config.init == "neural":
            points, surface = _neural_surface_points(fields, channel, camera, schedule, rng)
            counts[f"{target}_neural"] = len(points)
            if surface is not None:
                counts[f"{target}_rounds"] = surface.rounds
        if not len(points):
            surface = None
            uv = _pixels(mask, union, schedule.pixels, schedule.min_mask_pixels, rng)
            points, stats = _ray_surface_points(fields, channel, camera, uv, schedule)
            counts.update({f"{target}_{k}": v for k, v in stats.items()})
        clouds[target] = points
        read[target] = None if surface is None else {k: torch.as_tensor(v) for k, v in surface.fields.items()}
    human = read["human"] or _fields_at(fields, clouds["human"], ("parts", "centers"))
    obj = read["object"] or _fields_at(fields, clouds["object"], ("rotation", "centers"))
    return FieldEstimates(
        body_center=human["body_center"].mean(dim=0).cpu().numpy().astype(np.float64),
        object_offset=obj["object_offset"].mean(dim=0).cpu().numpy().astype(np.float64),
        rotation_mean=obj["rotation"].mean(dim=0).cpu().numpy().astype(np.float64),
        human_points=clouds["human"],
        object_points=clouds["object"],
        human_parts=human["part_logits"].argmax(dim=-1).cpu().numpy(),
        counts=counts,
        mode=config.init,
    )


def _fields_at(fields: FieldQuery, points: np.ndarray, heads: tuple[str, ...]) -> dict[str, torch.Tensor]:
    """The fields of ``heads`` at (N, 3) points, by :class:`PointFields` name."""
    with torch.no_grad():
        out = fields(torch.as_tensor(points, dtype=torch.float32), heads)
    names = ("part_logits", "rotation", "body_center", "object_offset")
    return {name: getattr(out, name) for name in names if getattr(out, name) is not None}


def body_center_target(estimates: FieldEstimates, camera: FitCamera) -> np.ndarray:
    """ĥ (3,): the predicted body centre with its depth replaced by z0 (CHORE's rule; the depth-aware
    and weak variants train every body at z0). The direct variant keeps the predicted depth."""
    target = np.array(estimates.body_center, dtype=np.float64)
    if camera.variant != DIRECT_PERSPECTIVE:
        target[2] = camera.z0
    return target


# ---- the body ----------------------------------------------------------------------------------------

def human_init(model, mocap_pose: np.ndarray, mocap_betas: np.ndarray, center: np.ndarray,
               origin_at_center: bool = False) -> HumanInit:
    """The body's start: FrankMocap's pose (72 values are mapped to the model's layout, fingers flat;
    CHORE uses GRAB's mean hand pose, which is non-commercial) and betas, translated so the mid-hip
    (``origin_at_center``: the model's origin, as the release) sits at ``center`` (3,)."""
    pose = torch.as_tensor(np.asarray(mocap_pose, dtype=np.float64)[None])
    betas = np.zeros(model.num_betas)
    given = np.asarray(mocap_betas, dtype=np.float64).reshape(-1)[: model.num_betas]
    betas[: len(given)] = given
    joints = model.pose_arrays(mocap_pose, betas, vertices=False).joints
    full_pose = _model_pose(model, pose)
    center = np.asarray(center, dtype=np.float64).reshape(3)
    trans = center.copy() if origin_at_center else center - joints_body_center(joints)
    return HumanInit(pose=full_pose, betas=betas, trans=trans, pose0=full_pose[3:66].copy())


def _model_pose(model, pose: torch.Tensor) -> np.ndarray:
    """(P,) the pose in the model's own layout (a 72-value SMPL pose given to SMPL-H, fingers zero)."""
    if pose.shape[1] == 72 and model.pose_size != 72:
        from chore_eval.body.skeleton import smpl_to_smplh_pose

        pose = smpl_to_smplh_pose(pose)
    if pose.shape[1] != model.pose_size:
        raise FitInputError(f"a {pose.shape[1]}-value pose does not fit the {model.pose_size}-value model")
    return pose[0].numpy().astype(np.float64)


# ---- the object --------------------------------------------------------------------------------------

#: The 180° turns about the three principal axes (and none): the PCA target's sign ambiguity.
_TURNS = np.array([np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                   np.diag([-1.0, -1.0, 1.0])])


def rotation_init(rotation_mean: np.ndarray, template_axes: np.ndarray, target: str = "pca",
                  mode: str = "field", noise: float = 0.0, rng: np.random.Generator | None = None
                  ) -> np.ndarray:
    """(3, 3) initial object rotation (column convention, v_view = R·v_template): the rotation the
    field's mean gives (:func:`chore_eval.model.rotation_field.rotation_from_field`: SO3(B̄ᵀ·A) for the
    ``pca`` target, SO3(B̄) for ``matrix``, ``noise`` as the release), or I for ``mode="identity"``
    (row d). FitInputError when the mean is not finite.
    """
    if mode == "identity":
        return np.eye(3)
    B = np.asarray(rotation_mean, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(B)):
        raise FitInputError("the rotation field's mean is not finite (no object points?)")
    return rotation_from_field(B, template_axes, target, noise, rng)


def rotation_candidates(R0: np.ndarray, template_axes: np.ndarray) -> np.ndarray:
    """(4, 3, 3): R0 followed by the 180° turns about the template's PCA axes, R0·Aᵀ·D·A."""
    A = np.asarray(template_axes, dtype=np.float64).reshape(3, 3)
    return np.stack([R0 @ A.T @ D @ A for D in _TURNS])


def object_init(estimates: FieldEstimates, human_center: np.ndarray, fitted_body_center: np.ndarray,
                scale0: float, template: FitTemplate, config: FitConfig, rng: np.random.Generator,
                rotation_target: str = "pca") -> ObjectInit:
    """The object's start (see :class:`ObjectInit`).

    ``human_center`` ĥ (3,) the pre-fit body-centre target (:func:`body_center_target`);
    ``fitted_body_center`` (3,) the fitted body's mid-hip (row e); ``scale0`` the body's height ratio.
    The posed centre s0·t0 is the target (ĥ + ō, or the fitted body centre) unless the release quirk
    ``scale_multiplies_init_t`` makes t0 the target itself (centre s0·(ĥ + ō)).
    """
    ablation, quirks = config.ablation, config.quirks
    mode = "identity" if ablation.rotation_init == "identity" else "field"
    R0 = rotation_init(estimates.rotation_mean, template.axes, rotation_target, mode, quirks.svd_noise, rng)
    best4 = ablation.rotation_init == "field-best4"
    candidates = rotation_candidates(R0, template.axes) if best4 else R0[None]
    if ablation.translation_init == "field":
        centre = np.asarray(human_center, dtype=np.float64) + estimates.object_offset
    else:  # "body": ablation row e
        centre = np.asarray(fitted_body_center, dtype=np.float64).copy()
    t0 = centre if quirks.scale_multiplies_init_t else centre / scale0
    samples = sample_surface(template.vertices, template.faces, config.obj.object_points, rng)[0]
    return ObjectInit(R=R0, t=t0, s=float(scale0), candidates=candidates, samples=samples,
                      source={"rotation": ablation.rotation_init, "rotation_target": rotation_target,
                              "translation": ablation.translation_init, "centre": centre.tolist()})


def fit_template(template: ObjectTemplate) -> FitTemplate:
    """The :class:`FitTemplate` of a BEHAVE template: vertices centred on their mean, PCA axes with the
    training target's sign rule, and whether back faces can be culled (``ObjectTemplate.closed``)."""
    centred = template.centred
    return FitTemplate(name=template.name, vertices=centred, faces=np.asarray(template.faces, dtype=np.int64),
                       axes=pca_axes(centred), closed=template.closed)
