"""``chore-eval run --method phosa|naive``: the PHOSA-style baseline and the naive floor, per view.

Registered as :data:`PHOSA` and :data:`NAIVE` in the ``chore_eval.methods`` entry-point group
(``pyproject.toml``; found by :func:`chore_eval.methods.available_methods`). Each run reads the
view's inputs (person and object masks, OpenPose keypoints, the FrankMocap pose and shape, the view's
colour intrinsics and the category's template), calls the pure code in :mod:`baselines.phosa` and returns
the prediction, which the runner writes in the layout ``chore-eval score`` reads. A view whose prediction
files already exist is read back instead of recomputed, so an interrupted run resumes frame by frame.
Their options are one :class:`PhosaOptions` record, built once from the command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from baselines.phosa.heuristics import HEURISTICS_FILE, derive_parts, load_heuristics
from baselines.phosa.init import (
    InitConfig,
    SilhouetteTarget,
    box_matched_translation,
    initialise_object,
)
from baselines.phosa.optimise import RESCUE_MASK_ANCHOR, JointConfig, JointResult, Scene, optimise_scene
from baselines.phosa.placement import place_human
from chore_eval.behave import BehaveRoot, FrameRef
from chore_eval.behave.predictions import ObjectPrediction, PersonPrediction, Prediction
from chore_eval.behave.templates import TemplateLibrary
from chore_eval.behave.views import ViewInputs, read_view_inputs
from chore_eval.common.argtypes import count, non_negative, positive
from chore_eval.fitting.rescue import OverlapRescue, rescue_anchor, rescue_fit
from chore_eval.geometry.masks import mask_bbox
from chore_eval.methods import BodyModelOptions, MethodSpec, RunContext, existing_prediction
from chore_eval.render.silhouette import LOW_OVERLAP_IOU, RenderBox, mask_overlap


@dataclass(frozen=True)
class PhosaOptions:
    """Options of ``--method phosa`` and ``--method naive``: the body model, the initialisation and joint
    stage settings, the heuristics table (None: ``baselines/heuristics.yaml``), the mask-anchor weight of
    the overlap rescue (``rescue``, 0: off; :func:`joint_stage`) and whether views with existing
    prediction files are recomputed."""

    body: BodyModelOptions = field(default_factory=BodyModelOptions)
    init: InitConfig = field(default_factory=InitConfig)
    joint: JointConfig = field(default_factory=JointConfig)
    heuristics: str | None = None
    rescue: float = RESCUE_MASK_ANCHOR
    overwrite: bool = False

    @property
    def heuristics_path(self) -> str:
        return str(self.heuristics or HEURISTICS_FILE)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> PhosaOptions:
        return cls(body=BodyModelOptions.from_args(args),
                   init=InitConfig(hypotheses=args.phosa_hypotheses, refine=args.phosa_refine,
                                   steps=args.phosa_init_steps),
                   joint=JointConfig(steps=args.phosa_steps, w_mask_anchor=args.phosa_mask_anchor),
                   heuristics=args.phosa_heuristics, rescue=args.phosa_rescue,
                   overwrite=args.phosa_overwrite)


@functools.lru_cache(maxsize=2)
def _heuristics(path: str):
    return load_heuristics(path)


@dataclass(frozen=True)
class CategoryTemplate:
    """A category's template ready for the baseline: ``centred`` (V, 3) vertices (minus their mean, the
    frame an object pose acts on), ``faces`` (F, 3), the heuristics' object ``parts`` and ``closed``
    (back faces may be culled)."""

    category: str
    centred: np.ndarray
    faces: np.ndarray
    parts: Any
    closed: bool

    def prediction(self, R: np.ndarray, t: np.ndarray, scale: float) -> ObjectPrediction:
        """The template posed by v' = scale·R·v + t, as an object prediction (pose and mesh)."""
        return ObjectPrediction(rotation=R, translation=t, scale=float(scale),
                                vertices=scale * self.centred @ R.T + t, faces=self.faces)


@functools.lru_cache(maxsize=32)
def _template(root: BehaveRoot | TemplateLibrary, name: str, heuristics_path: str) -> CategoryTemplate:
    """The baseline's template of a category from ``root`` (the run's template source: a dataset, or the
    templates of photos; one object per process, so the cache holds), cached per process."""
    template = root.template(name)
    table = _heuristics(heuristics_path)
    if name not in table:
        raise ValueError(f"{heuristics_path}: no heuristics for category '{name}' "
                         "(add a row; see the file's header)")
    parts = derive_parts(table[name], template.vertices, template.faces)
    return CategoryTemplate(name, template.centred, template.faces, parts, template.closed)


def place_person(inputs: ViewInputs, model) -> PersonPrediction:
    """The mocap body (pose and shape frozen) with the translation from the OpenPose reprojection."""
    vertices, joints = model.pose_arrays(inputs.pose, inputs.betas)
    t = place_human(model.body25(vertices, joints), inputs.openpose, inputs.K)
    return PersonPrediction(pose=inputs.pose, betas=inputs.betas, trans=t, vertices=vertices + t,
                            faces=model.faces)


@dataclass(frozen=True)
class _View:
    """What both methods start from for one view."""

    inputs: ViewInputs
    model: Any
    person: PersonPrediction
    template: CategoryTemplate


def _prepare_view(frame: FrameRef, kinect: int, context: RunContext) -> _View:
    options: PhosaOptions = context.options
    inputs = read_view_inputs(frame, kinect, context.calibration)
    model = options.body.load(frame.sequence.gender)
    template = _template(context.root, frame.sequence.object, options.heuristics_path)
    return _View(inputs, model, place_person(inputs, model), template)


def _fallback_box(inputs: ViewInputs) -> tuple[float, float, float, float]:
    # No visible object pixels: the object is (at best) behind the person; use the person's box.
    box = mask_bbox(inputs.person_mask)
    if box is None:
        H, W = inputs.person_mask.shape
        box = (0.25 * W, 0.25 * H, 0.75 * W, 0.75 * H)
    return box


def _naive_object(view: _View, box: tuple[float, float, float, float]) -> ObjectPrediction:
    """The template, identity rotation in the camera frame, translated so its projection fills ``box``."""
    t = box_matched_translation(view.template.centred, view.inputs.K, box)[0]
    return view.template.prediction(np.eye(3), t, 1.0)


def _resumed(frame: FrameRef, kinect: int, context: RunContext) -> Prediction | None:
    return None if context.options.overwrite else existing_prediction(context.output, frame, kinect)


def run_naive(frame: FrameRef, kinect: int, context: RunContext) -> Prediction:
    """The floor: the template with the identity rotation in the camera frame, translated so its projected
    box matches the visible object mask box, and the placed mocap human."""
    done = _resumed(frame, kinect, context)
    if done is not None:
        return done
    view = _prepare_view(frame, kinect, context)
    box = mask_bbox(view.inputs.obj_mask) or _fallback_box(view.inputs)
    return Prediction(person=view.person, obj=_naive_object(view, box))


def joint_stage(scene: Scene, template: CategoryTemplate, rotation: np.ndarray, translation: np.ndarray,
                options: PhosaOptions) -> tuple[JointResult, OverlapRescue]:
    """The joint stage from the initial pose (rotation (3, 3), translation (3,), camera frame, metres),
    with the overlap rescue: when the object's silhouette ends with an IoU below
    :data:`~chore_eval.render.silhouette.LOW_OVERLAP_IOU` with ``scene.obj_mask`` (the measure of
    ``k<view>.overlap.json``), the stage runs again from the same start with the mask anchor at
    ``options.rescue`` and the result with the higher IoU is kept. An always-on
    ``--phosa-mask-anchor`` (``options.joint.w_mask_anchor`` > 0) or ``options.rescue`` 0 leaves it off."""
    def fit(joint: JointConfig) -> JointResult:
        return optimise_scene(scene, rotation, translation, joint, cull_backfaces=template.closed)

    def iou(result: JointResult) -> float:
        placed = template.prediction(result.rotation, result.translation, result.obj_scale).vertices
        return mask_overlap(placed, template.faces, scene.K, scene.obj_mask, scene.person_mask).iou

    anchor, reason = rescue_anchor(options.rescue, options.joint.w_mask_anchor)
    return rescue_fit(fit(options.joint), iou,
                      lambda weight: fit(dataclasses.replace(options.joint, w_mask_anchor=weight)),
                      anchor, reason)


def run_phosa(frame: FrameRef, kinect: int, context: RunContext) -> Prediction:
    """PHOSA on one view: placed mocap human, object initialised from rotation hypotheses and refined
    jointly with the person's scale under the interaction, depth-order, collision and prior terms."""
    done = _resumed(frame, kinect, context)
    if done is not None:
        return done
    options: PhosaOptions = context.options
    view = _prepare_view(frame, kinect, context)
    inputs, template, person = view.inputs, view.template, view.person
    box = mask_bbox(inputs.obj_mask)
    if box is None:  # nothing to fit: the naive placement behind the person
        return Prediction(person=person, obj=_naive_object(view, _fallback_box(inputs)))
    target = SilhouetteTarget.from_masks(inputs.obj_mask, inputs.person_mask,
                                         RenderBox.around(box, 1.2, options.init.resolution))
    init = initialise_object(template.centred, template.faces, inputs.K, target, box, context.rng,
                             options.init, cull_backfaces=template.closed)
    scene = Scene(centered=template.centred, faces=template.faces, obj_parts=template.parts,
                  body_vertices=person.vertices, body_faces=person.faces,
                  body_parts=np.asarray(view.model.part_labels), K=inputs.K, obj_mask=inputs.obj_mask,
                  person_mask=inputs.person_mask,
                  heuristics=_heuristics(options.heuristics_path)[template.category])
    result, rescue = joint_stage(scene, template, init.rotation, init.translation, options)
    scaled = PersonPrediction(pose=person.pose, betas=person.betas, trans=person.trans,
                              vertices=result.person_scale * person.vertices, faces=person.faces)
    return Prediction(person=scaled,
                      obj=template.prediction(result.rotation, result.translation, result.obj_scale),
                      rescue=rescue.to_json())


def add_phosa_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of --method phosa / naive (the body model options are shared with --method mocap)."""
    parser.add_argument("--phosa-hypotheses", type=positive(int), default=InitConfig.hypotheses,
                        help="rotation hypotheses per view, uniform on SO(3) "
                             f"(default {InitConfig.hypotheses})")
    parser.add_argument("--phosa-refine", type=positive(int), default=InitConfig.refine,
                        help=f"best hypotheses refined by the silhouette loss (default {InitConfig.refine})")
    parser.add_argument("--phosa-init-steps", type=count, default=InitConfig.steps,
                        help=f"Adam steps refining each kept hypothesis (default {InitConfig.steps})")
    parser.add_argument("--phosa-steps", type=count, default=JointConfig.steps,
                        help=f"Adam steps of the joint optimisation (default {JointConfig.steps}; 0 = "
                             "initialisation only)")
    parser.add_argument("--phosa-mask-anchor", type=non_negative(float), default=JointConfig.w_mask_anchor,
                        metavar="W",
                        help="weight of a term that keeps the object's projected centre on its mask's "
                             "centroid during the joint stage (default 0: off). On a photo whose FrankMocap "
                             "arm misses the held object, the contact term otherwise drags the object off "
                             "its mask (e.g. 10; see k<view>.overlap.json)")
    parser.add_argument("--phosa-rescue", type=non_negative(float), default=RESCUE_MASK_ANCHOR, metavar="W",
                        help="mask-anchor weight of the overlap rescue (default "
                             f"{RESCUE_MASK_ANCHOR:g}; 0: off): a joint stage whose object ends with a "
                             f"silhouette IoU below {LOW_OVERLAP_IOU} with its mask runs again from the same "
                             "start with the mask anchor at W, and the fit with the higher IoU is kept; a "
                             "fit that lands is left as it is (k<view>.overlap.json 'rescue'). Off while "
                             "--phosa-mask-anchor anchors every fit")
    parser.add_argument("--phosa-heuristics", default=None,
                        help="heuristics table (YAML) to use instead of baselines/heuristics.yaml")
    parser.add_argument("--phosa-overwrite", action="store_true",
                        help="recompute views whose prediction files exist (default: resume, keep them)")


def preflight_phosa(options: PhosaOptions) -> None:
    """Read the heuristics table once, before the first view (HeuristicsError names the file)."""
    _heuristics(options.heuristics_path)


#: The PHOSA-style baseline (entry point ``phosa``).
PHOSA = MethodSpec(run=run_phosa, help="PHOSA-style heuristic baseline (object + human, CPU)",
                   add_arguments=add_phosa_arguments, make_options=PhosaOptions.from_args,
                   preflight=preflight_phosa)
#: The naive floor (entry point ``naive``).
NAIVE = MethodSpec(run=run_naive, help="floor: identity-rotation object at the mask box, placed mocap human",
                   add_arguments=add_phosa_arguments, make_options=PhosaOptions.from_args,
                   preflight=preflight_phosa)
