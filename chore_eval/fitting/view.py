"""One view's CHORE fit, end to end (``docs/fitter.md#one-view-end-to-end``): field estimates → body init →
human stage → object init → object stage → the rigid map back to the real camera; and the outputs it
writes.

:func:`fit_view` is pure computation on the arrays of a :class:`ViewProblem` (the fields, the camera,
the masks, OpenPose and the FrankMocap estimate); :func:`to_prediction` turns its :class:`ViewFit` into
the prediction record ``chore-eval score`` reads (real camera frame, metres); :func:`fit_record` into
the ``k<view>.chore.json`` record; :func:`neural_points` into the ``k<view>.neural.npz`` arrays.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chore_eval.behave.predictions import ObjectPrediction, PersonPrediction, Prediction
from chore_eval.body.model import BodyModel
from chore_eval.fitting.fields import CountingFields, FieldQuery
from chore_eval.fitting.fit_config import FitConfig
from chore_eval.fitting.fit_frame import FitCamera, map_back, map_points_back
from chore_eval.fitting.human import HumanFit, fit_human
from chore_eval.fitting.object import ObjectFit, fit_object
from chore_eval.fitting.rescue import rescue_anchor, rescue_fit
from chore_eval.fitting.start import (
    FieldEstimates,
    FitTemplate,
    HumanInit,
    ObjectInit,
    body_center_target,
    field_estimates,
    human_init,
    object_init,
)
from chore_eval.geometry.procrustes import similarity_transform
from chore_eval.render.silhouette import mask_overlap


@dataclass
class ViewFit:
    """Everything one view's fit produced (fit frame unless said otherwise).

    ``human``/``obj`` the fits (``obj`` None without a template); ``t_fix`` (3,) the translation to the
    real camera; ``estimates`` the field estimates; ``human_init``/``object_init`` the starts;
    ``timings`` seconds per stage (``estimates``, ``human``, ``object``); ``queries`` point queries per
    stage and head; ``config`` the configuration it ran with.
    """

    human: HumanFit
    obj: ObjectFit | None
    camera: FitCamera
    t_fix: np.ndarray
    estimates: FieldEstimates
    human_init: HumanInit
    object_init: ObjectInit | None
    config: FitConfig
    timings: dict[str, float] = field(default_factory=dict)
    queries: dict[str, dict[str, int]] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class ViewProblem:
    """One view's fit problem, all on arrays (fit frame of ``camera`` unless said otherwise).

    ``fields`` the network's (or exact) fields in the fit frame; ``model`` the body model
    (``--body-model``); ``template`` the category's template (None: human only); ``person_mask`` and
    ``obj_mask`` (H, W) in the pixels ``camera.K`` describes, ``obj_mask`` the visible object;
    ``openpose`` (25, 3) real-image keypoints (None: no keypoint term); ``mocap_pose`` (72,) or the
    model's layout and ``mocap_betas`` (10,) FrankMocap's estimate; ``rotation_target`` the
    checkpoint's (``pca`` or ``matrix``); ``pose_prior`` (mean (63,), factor (63, 63)) a user Gaussian.
    """

    fields: FieldQuery
    camera: FitCamera
    model: BodyModel
    template: FitTemplate | None
    person_mask: np.ndarray
    obj_mask: np.ndarray
    openpose: np.ndarray | None
    mocap_pose: np.ndarray
    mocap_betas: np.ndarray
    config: FitConfig
    rotation_target: str = "pca"
    pose_prior: tuple[np.ndarray, np.ndarray] | None = None


def fit_view(problem: ViewProblem, rng: np.random.Generator, fields: FieldQuery | None = None) -> ViewFit:
    """Fit one view (``docs/fitter.md#one-view-end-to-end``).

    ``rng`` the view's seeded generator (every random choice); ``fields`` replaces ``problem.fields``
    (e.g. to count queries).
    """
    p, config = problem, problem.config
    counted = CountingFields(fields or p.fields)
    timings: dict[str, float] = {}
    queries: dict[str, dict[str, int]] = {}

    def stage(name: str, start: float, before: dict[str, int]) -> None:
        timings[name] = time.perf_counter() - start
        after = counted.snapshot()
        queries[name] = {k: after[k] - before.get(k, 0) for k in after}

    start, before = time.perf_counter(), counted.snapshot()
    estimates = field_estimates(counted, p.camera, p.person_mask, p.obj_mask, rng, config)
    center = body_center_target(estimates, p.camera)
    start_pose = human_init(p.model, p.mocap_pose, p.mocap_betas, center, config.quirks.origin_at_center)
    stage("estimates", start, before)

    start, before = time.perf_counter(), counted.snapshot()
    human = fit_human(counted, p.camera, p.model, start_pose, p.openpose, config, rng,
                      z_target=float(center[2]), pose_prior=p.pose_prior)
    stage("human", start, before)

    obj = obj_start = None
    if p.template is not None:
        start, before = time.perf_counter(), counted.snapshot()
        obj_start = object_init(estimates, center, human.body_center, human.height_ratio, p.template, config,
                                rng, p.rotation_target)
        obj = fit_object_rescued(counted, p.camera, human, np.asarray(p.model.faces),
                                 np.asarray(p.model.part_labels), p.template, obj_start, p.obj_mask,
                                 p.person_mask, config, rng)
        stage("object", start, before)
    return ViewFit(human=human, obj=obj, camera=p.camera, t_fix=map_back(p.camera, human.body_center),
                   estimates=estimates, human_init=start_pose, object_init=obj_start, config=config,
                   timings=timings, queries=queries)


def fit_object_rescued(fields: FieldQuery, camera: FitCamera, human: HumanFit, body_faces: np.ndarray,
                       body_parts: np.ndarray, template: FitTemplate, init: ObjectInit,
                       obj_mask: np.ndarray | None, person_mask: np.ndarray | None, config: FitConfig,
                       rng: np.random.Generator) -> ObjectFit:
    """:func:`~chore_eval.fitting.object.fit_object` (same arguments) with the overlap rescue.

    The fitted object is mapped to the real camera as its prediction is (:func:`object_prediction`) and
    its silhouette's IoU with ``obj_mask`` measured with ``camera.K``, as ``k<view>.overlap.json`` does.
    Below :data:`~chore_eval.render.silhouette.LOW_OVERLAP_IOU` the stage runs again (O1–O3, same start,
    same random draws) with the mask anchor at ``config.weights.rescue_anchor``, which moves an object
    whose silhouette misses its mask after O1 onto the mask's centroid and holds it there; the fit with
    the higher IoU is returned, its ``rescue`` the record. Off with ``rescue_anchor`` 0, an always-on
    ``mask_anchor``, no object mask or the silhouette switched off (the rescue is a silhouette term)."""
    t_fix = map_back(camera, human.body_center)
    draws = copy.deepcopy(rng)  # the refit starts from the same random state as the first fit

    def fit(cfg: FitConfig, generator: np.random.Generator) -> ObjectFit:
        return fit_object(fields, camera, human, body_faces, body_parts, template, init, obj_mask,
                          person_mask, cfg, generator)

    def iou(obj: ObjectFit) -> float:
        placed = object_prediction(camera, t_fix, obj.R, obj.t, obj.s, template,
                                   config.quirks.object_pixel_map_back).vertices
        return mask_overlap(placed, template.faces, camera.K, obj_mask, person_mask).iou

    anchor, reason = rescue_anchor(config.weights.rescue_anchor, config.weights.mask_anchor)
    if anchor and (obj_mask is None or not config.ablation.silhouette):
        anchor, reason = 0.0, "no object mask" if obj_mask is None else "silhouette switched off"
    kept, record = rescue_fit(fit(config, rng), iou,
                              lambda weight: fit(config.replace(weights={"mask_anchor": weight}), draws),
                              anchor, reason)
    return dataclasses.replace(kept, rescue=record)


def to_prediction(fit: ViewFit, faces: np.ndarray, template: FitTemplate | None) -> Prediction:
    """The fit as a :class:`~chore_eval.behave.predictions.Prediction` in the real camera frame.

    Person: the fitted pose and betas, ``trans + t_fix``, the posed vertices moved by ``t_fix``.
    Object (BEHAVE's convention v' = scale·R·(v − c) + translation): ``rotation = R``,
    ``translation = s·t + t_fix``, ``scale = s`` (CHORE poses s·(R·v + t)).
    """
    h = fit.human
    person = PersonPrediction(pose=h.pose, betas=h.betas, trans=h.trans + fit.t_fix,
                              vertices=h.vertices + fit.t_fix, faces=np.asarray(faces, dtype=np.int64))
    obj = rescue = None
    if fit.obj is not None and template is not None:
        o = fit.obj
        obj = object_prediction(fit.camera, fit.t_fix, o.R, o.t, o.s, template,
                                fit.config.quirks.object_pixel_map_back)
        rescue = None if o.rescue is None else o.rescue.to_json()
    return Prediction(person=person, obj=obj, rescue=rescue)


def object_prediction(camera: FitCamera, t_fix: np.ndarray, R: np.ndarray, t: np.ndarray, s: float,
                      template: FitTemplate, pixel_map_back: bool) -> ObjectPrediction:
    """The object posed s·(R·v + t) in the fit frame, as a real-camera :class:`ObjectPrediction`
    (BEHAVE's v' = scale·R·(v − c) + translation on the centred template).

    ``pixel_map_back`` off (the release): moved by the body's rigid ``t_fix``, so rotation R,
    translation s·t + t_fix, scale s. On: every posed vertex is mapped back on its own pixel's ray
    (:func:`~chore_eval.fitting.fit_frame.map_points_back`) and the template's similarity pose is the
    least-squares one onto those points, which undoes the fit frame's distortion at the object's depth.
    """
    faces = np.asarray(template.faces, dtype=np.int64)
    posed = s * (np.asarray(template.vertices, dtype=np.float64) @ np.asarray(R).T + t)
    if not pixel_map_back:
        translation = s * np.asarray(t, dtype=np.float64) + t_fix
        return ObjectPrediction(rotation=np.asarray(R), translation=translation, scale=float(s),
                                vertices=posed + t_fix, faces=faces)
    pose = similarity_transform(template.vertices, map_points_back(camera, posed, t_fix))
    return ObjectPrediction(rotation=pose.rotation, translation=pose.translation, scale=pose.scale,
                            vertices=pose(template.vertices), faces=faces)


def _phases(phases: dict) -> dict[str, Any]:
    return {name: p.to_dict() for name, p in phases.items()}


def fit_record(fit: ViewFit) -> dict[str, Any]:
    """The JSON-ready ``k<view>.chore.json`` record: camera (zoom ratio, K_eff, crop), ``t_fix``, the
    initialisation, the final undecayed weighted terms, steps and early stops per phase, contact counts,
    the overlap rescue (``object.rescue``), timings and point queries per stage, and the full
    configuration (profile, quirks, ablation)."""
    est = fit.estimates
    init: dict[str, Any] = {
        "estimates": {"mode": est.mode, "counts": est.counts, "body_center": est.body_center.tolist(),
                      "object_offset": est.object_offset.tolist(),
                      "rotation_mean": est.rotation_mean.tolist()},
        "human": {"trans": fit.human_init.trans.tolist(), "betas": fit.human_init.betas.tolist()},
    }
    if fit.object_init is not None:
        oi = fit.object_init
        init["object"] = {"R": oi.R.tolist(), "t": oi.t.tolist(), "s": oi.s, "candidates": len(oi.candidates),
                          "samples": len(oi.samples), **oi.source}
    record: dict[str, Any] = {
        "profile": fit.config.name,
        "camera": fit.camera.to_dict(),
        "t_fix": fit.t_fix.tolist(),
        "init": init,
        "human": {"phases": _phases(fit.human.phases), "height_ratio": fit.human.height_ratio,
                  "body_points": fit.human.body_points, "steps": fit.human.steps,
                  "early_stop": fit.human.early_stop},
        "timings": {k: round(v, 4) for k, v in fit.timings.items()},
        "queries": fit.queries,
        "config": fit.config.to_dict(),
    }
    if fit.obj is not None:
        o = fit.obj
        record["object"] = {"phases": _phases(o.phases), "contacts": o.contacts, "R": o.R.tolist(),
                            "t": o.t.tolist(), "s": float(o.s),
                            "R_init": None if o.R_init is None else np.asarray(o.R_init).tolist(),
                            "skipped": o.skipped,
                            "rescue": None if o.rescue is None else o.rescue.to_json()}
    return record


def neural_points(fit: ViewFit) -> dict[str, np.ndarray]:
    """``k<view>.neural.npz`` arrays: the points the field estimates were taken over (the neural
    reconstruction with ``--chore-init neural``), moved to the real camera by ``t_fix``:
    ``human_points`` (M, 3), ``human_parts`` (M,), ``object_points`` (K, 3), float32/int16."""
    est = fit.estimates
    return {"human_points": (est.human_points + fit.t_fix).astype(np.float32),
            "human_parts": np.asarray(est.human_parts, dtype=np.int16),
            "object_points": (est.object_points + fit.t_fix).astype(np.float32)}
