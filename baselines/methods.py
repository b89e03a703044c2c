"""``chore-eval run --method phosa|naive``: the PHOSA-style baseline and the naive floor, per view.

Registered as :data:`PHOSA` and :data:`NAIVE` in the ``chore_eval.methods`` entry-point group
(``pyproject.toml``; found by :func:`chore_eval.reports.methods.available_methods`). Each run reads the
view's inputs (person and object masks, OpenPose keypoints, the FrankMocap pose and shape, the view's
colour intrinsics and the category's template), calls the pure code in :mod:`baselines.phosa` and returns
the prediction, which the runner writes in the layout ``chore-eval score`` reads. A view whose prediction
files already exist is read back instead of recomputed, so an interrupted run resumes frame by frame.
"""

from __future__ import annotations

import argparse
import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import trimesh

from baselines.phosa.heuristics import HEURISTICS_FILE, derive_parts, load_heuristics
from baselines.phosa.init import (
    InitConfig,
    SilhouetteTarget,
    box_matched_translation,
    initialise_object,
)
from baselines.phosa.optimise import JointConfig, Scene, optimise_scene
from baselines.phosa.placement import place_human
from chore_eval.behave import BehaveFormatError, FrameRef, read_mask, read_mocap, read_openpose
from chore_eval.behave.predictions import PredictionMissingError, prediction_paths, read_prediction
from chore_eval.fitting.silhouette import RenderBox, mask_bbox
from chore_eval.reports.methods import MethodSpec, RunContext


@functools.lru_cache(maxsize=4)
def _body_model(name: str, gender: str, model_dir: str | None, part_labels: str | None = None):
    from chore_eval.body import load_body_model

    return load_body_model(model=name, gender=gender, model_dir=model_dir, part_labels=part_labels)


@functools.lru_cache(maxsize=2)
def _heuristics(path: str):
    return load_heuristics(path)


@functools.lru_cache(maxsize=32)
def _template(root_path: str, name: str, heuristics_path: str):
    """(template, centred vertices, faces, parts, closed) of a category, cached per process."""
    from chore_eval.behave import BehaveRoot

    template = BehaveRoot(root_path).template(name)
    table = _heuristics(heuristics_path)
    if name not in table:
        raise ValueError(f"{heuristics_path}: no heuristics for category '{name}' "
                         "(add a row; see the file's header)")
    parts = derive_parts(table[name], template.vertices, template.faces)
    mesh = trimesh.Trimesh(template.vertices, template.faces, process=False)
    closed = bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)
    return template, template.vertices - template.center, template.faces, parts, closed


@dataclass
class ViewInputs:
    """What a real pipeline has for one view (camera frame of that view)."""

    person_mask: np.ndarray
    obj_mask: np.ndarray
    openpose: np.ndarray
    pose: np.ndarray
    betas: np.ndarray
    K: np.ndarray


def read_view_inputs(frame: FrameRef, kinect: int, context: RunContext) -> ViewInputs:
    """Read the masks, OpenPose detections and FrankMocap parameters of one view (BehaveFormatError names
    the file when one is missing or unreadable)."""
    person_mask = read_mask(frame.view_file("person_mask", kinect))
    obj_mask = read_mask(frame.view_file("obj_mask", kinect))
    if person_mask.shape != obj_mask.shape:
        raise BehaveFormatError(frame.view_file("obj_mask", kinect), "wrong shape",
                                f"mask is {obj_mask.shape}, the person mask {person_mask.shape}")
    openpose = read_openpose(frame.view_file("openpose", kinect))
    mocap = read_mocap(frame.view_file("mocap_json", kinect))
    K = np.asarray(context.calibration.color_K, dtype=np.float64)
    W, H = context.calibration.color_size
    if (H, W) != person_mask.shape:  # masks at another resolution than the calibration: rescale K
        from chore_eval.geometry.camera import scale_intrinsics

        K = scale_intrinsics(K, person_mask.shape[1] / W)
    return ViewInputs(person_mask, obj_mask, openpose, mocap["pose"], mocap["betas"], K)


def place_person(inputs: ViewInputs, model) -> dict[str, Any]:
    """The mocap body (pose and shape frozen) with the translation from the OpenPose reprojection."""
    with torch.no_grad():
        out = model(pose=torch.as_tensor(inputs.pose[None], dtype=torch.float64),
                    betas=torch.as_tensor(inputs.betas[None], dtype=torch.float64))
        keypoints = model.body25(out.vertices, out.joints)[0].numpy()
    t = place_human(keypoints, inputs.openpose, inputs.K)
    return {"pose": inputs.pose, "betas": inputs.betas, "trans": t,
            "vertices": out.vertices[0].numpy() + t, "faces": np.asarray(model.faces, dtype=np.int64)}


def _existing(context: RunContext, frame: FrameRef, kinect: int) -> dict[str, Any] | None:
    """The prediction already written for this view (resume), or None."""
    output = context.options.get("output")
    if output is None or context.options.get("phosa_overwrite"):
        return None
    paths = prediction_paths(output, frame.sequence, frame, kinect)
    if not all(paths[k].is_file() for k in paths):
        return None
    try:
        pred = read_prediction(output, frame.sequence, frame, kinect)
    except (PredictionMissingError, BehaveFormatError, ValueError):
        return None  # unreadable leftovers: recompute
    return {"person": pred.person, "obj": pred.obj}


def _object_prediction(centered, faces, R, t, scale) -> dict[str, Any]:
    return {"rotation": R, "translation": t, "scale": float(scale),
            "vertices": scale * centered @ R.T + t, "faces": faces}


def _inputs_and_template(frame: FrameRef, kinect: int, context: RunContext):
    heur_path = str(context.options.get("phosa_heuristics") or HEURISTICS_FILE)
    inputs = read_view_inputs(frame, kinect, context)
    model = _body_model(context.options.get("body_model") or "free", frame.sequence.gender,
                        context.options.get("model_dir"), context.options.get("part_labels"))
    person = place_person(inputs, model)
    category = frame.sequence.object
    template, centered, faces, parts, closed = _template(str(context.root.path), category, heur_path)
    return heur_path, inputs, model, person, category, centered, faces, parts, closed


def _fallback_box(inputs: ViewInputs) -> tuple[float, float, float, float]:
    # No visible object pixels: the object is (at best) behind the person; use the person's box.
    box = mask_bbox(inputs.person_mask)
    if box is None:
        H, W = inputs.person_mask.shape
        box = (0.25 * W, 0.25 * H, 0.75 * W, 0.75 * H)
    return box


def run_naive(frame: FrameRef, kinect: int, context: RunContext) -> dict[str, Any]:
    """The floor: the template with the identity rotation in the camera frame, translated so its projected
    box matches the visible object mask box, and the placed mocap human."""
    done = _existing(context, frame, kinect)
    if done is not None:
        return done
    _, inputs, _, person, _, centered, faces, _, _ = _inputs_and_template(frame, kinect, context)
    box = mask_bbox(inputs.obj_mask) or _fallback_box(inputs)
    t = box_matched_translation(centered, inputs.K, box)[0]
    return {"person": person, "obj": _object_prediction(centered, faces, np.eye(3), t, 1.0)}


def run_phosa(frame: FrameRef, kinect: int, context: RunContext) -> dict[str, Any]:
    """PHOSA on one view: placed mocap human, object initialised from rotation hypotheses and refined
    jointly with the person's scale under the interaction, depth-order, collision and prior terms."""
    done = _existing(context, frame, kinect)
    if done is not None:
        return done
    opts = context.options
    heur_path, inputs, model, person, category, centered, faces, parts, closed = _inputs_and_template(
        frame, kinect, context)
    box = mask_bbox(inputs.obj_mask)
    if box is None:  # nothing to fit: the naive placement behind the person
        t = box_matched_translation(centered, inputs.K, _fallback_box(inputs))[0]
        return {"person": person, "obj": _object_prediction(centered, faces, np.eye(3), t, 1.0)}
    init_cfg = InitConfig(hypotheses=int(opts.get("phosa_hypotheses") or InitConfig.hypotheses),
                          refine=int(opts.get("phosa_refine") or InitConfig.refine),
                          steps=int(opts.get("phosa_init_steps") or InitConfig.steps))
    joint_cfg = JointConfig(steps=int(opts.get("phosa_steps") if opts.get("phosa_steps") is not None
                                      else JointConfig.steps))
    target = SilhouetteTarget.from_masks(inputs.obj_mask, inputs.person_mask,
                                         RenderBox.around(box, 1.2, init_cfg.resolution))
    init = initialise_object(centered, faces, inputs.K, target, box, context.rng, init_cfg,
                             cull_backfaces=closed)
    scene = Scene(centered=centered, faces=faces, obj_parts=parts, body_vertices=person["vertices"],
                  body_faces=person["faces"], body_parts=np.asarray(model.part_labels), K=inputs.K,
                  obj_mask=inputs.obj_mask, person_mask=inputs.person_mask,
                  heuristics=_heuristics(heur_path)[category])
    result = optimise_scene(scene, init.rotation, init.translation, joint_cfg, cull_backfaces=closed)
    person = dict(person, vertices=result.person_scale * person["vertices"])
    return {"person": person,
            "obj": _object_prediction(centered, faces, result.rotation, result.translation, result.obj_scale)}


def add_phosa_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of --method phosa / naive (the body model options are shared with --method mocap)."""
    parser.add_argument("--phosa-hypotheses", type=int, default=None,
                        help="rotation hypotheses per view, uniform on SO(3) "
                             f"(default {InitConfig.hypotheses})")
    parser.add_argument("--phosa-refine", type=int, default=None,
                        help=f"best hypotheses refined by the silhouette loss (default {InitConfig.refine})")
    parser.add_argument("--phosa-init-steps", type=int, default=None,
                        help=f"Adam steps refining each kept hypothesis (default {InitConfig.steps})")
    parser.add_argument("--phosa-steps", type=int, default=None,
                        help=f"Adam steps of the joint optimisation (default {JointConfig.steps}; 0 = "
                             "initialisation only)")
    parser.add_argument("--phosa-heuristics", default=None,
                        help="heuristics table (YAML) to use instead of baselines/heuristics.yaml")
    parser.add_argument("--phosa-overwrite", action="store_true",
                        help="recompute views whose prediction files exist (default: resume, keep them)")


PHOSA = MethodSpec(run=run_phosa, help="PHOSA-style heuristic baseline (object + human, CPU)",
                   add_arguments=add_phosa_arguments)
NAIVE = MethodSpec(run=run_naive, help="floor: identity-rotation object at the mask box, placed mocap human",
                   add_arguments=add_phosa_arguments)
