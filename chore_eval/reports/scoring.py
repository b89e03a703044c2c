"""Score a folder of predictions against a BEHAVE-format ground truth, frame by frame, on all cores.

This is the I/O side of ``chore-eval score``: select the test frames as the paper does, load GT meshes from
the fit files (moved into the scored view's colour camera frame), load each prediction, and hand both to
the pure :func:`chore_eval.metrics.score_reconstruction`. Every selected frame yields one row, whatever
happened to it: ``status`` is ``scored``, ``missing`` (no prediction), ``unreadable`` (a prediction file
is broken), ``gt_error`` (a GT file is missing or broken), ``failed`` (prediction and GT do not fit
together, e.g. different topologies), ``low_visibility`` (excluded by the visibility rule),
``no_full_mask`` (no ``obj_rend_full``, so the visibility is unknown: dropped as CHORE does, unless
``keep_unknown_visibility``) or ``human_track`` (``rhobin`` only: a frame the visibility rule excludes
from the joint and object tracks, scored for the challenge's human track, which has no visibility
filter: only :data:`HUMAN_TRACK_METRICS` are kept).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from chore_eval.behave import (
    BehaveFormatError,
    BehaveRoot,
    read_mask,
    read_mesh,
    read_object_fit,
    read_person_fit,
)
from chore_eval.behave.predictions import Prediction, PredictionMissingError, read_prediction
from chore_eval.common.parallel import parallel_map
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.metrics import FRAME_METRICS, Reconstruction, get_protocol, score_reconstruction

STATUSES = ("scored", "missing", "unreadable", "gt_error", "failed", "low_visibility", "no_full_mask",
            "human_track")
#: The metrics of the RHOBIN human track (no visibility filter), kept on ``human_track`` rows.
HUMAN_TRACK_METRICS = ("v2v_human", "chamfer_human_body", "mpjpe", "pa_mpjpe", "pck", "auc")


@dataclass
class ScoreConfig:
    """What ``chore-eval score`` was asked to do (JSON-serialisable, written to score.json)."""

    gt_root: str
    pred_root: str
    method: str
    protocol: str = "chore-paper"
    prediction_format: str = "layout"  # "layout" or "rhobin"
    split: str = "test"  # "test", "train" or "all"
    kinect: int = 1
    min_visibility: float = 0.3
    keep_unknown_visibility: bool = False  # score frames without obj_rend_full (CHORE drops them)
    categories: list[str] | None = None
    joints: bool = True
    contacts: bool = True
    body_model_dir: str | None = None
    seed: int = 0
    symmetries: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class FrameTask:
    sequence: str
    frame: str
    kinect: int
    category: str
    gender: str
    rhobin: Prediction | None = None  # the frame's entry of a results.pkl, when scoring that format


def select_frames(root: BehaveRoot, config: ScoreConfig,
                  rhobin: dict[tuple[str, str, int], Prediction] | None = None) -> list[FrameTask]:
    """The frames to score: sequences of ``config.split`` (from split.json) and ``config.categories``,
    viewed by ``config.kinect``, every frame folder. Visibility is checked later, per frame, in parallel.

    Raises ValueError when a split is asked for and the root has no split.json.
    """
    if config.split != "all" and not root.split():
        raise ValueError(f"{root.path}: no split.json, so no '{config.split}' split; use --split all")
    tasks = []
    for seq in root.sequences():
        if config.split != "all" and seq.split != config.split:
            continue
        if config.categories and seq.object not in config.categories:
            continue
        if config.kinect not in seq.kinects:
            continue
        for frame in seq.frames():
            entry = None if rhobin is None else rhobin.get((seq.name, frame.name, config.kinect))
            tasks.append(FrameTask(seq.name, frame.name, config.kinect, seq.object, seq.gender, entry))
    return tasks


# ---- per-process caches (each worker builds its own once) -------------------------------------------

@functools.lru_cache(maxsize=4)
def _root(path: str) -> BehaveRoot:
    return BehaveRoot(path)


@functools.lru_cache(maxsize=8)
def _body_model(num_vertices: int, gender: str, model_dir: str | None):
    from chore_eval.body import body_model_for_mesh

    return body_model_for_mesh(num_vertices, gender, model_dir=model_dir)


def _body_inputs(person: dict[str, Any]) -> dict[str, Any]:
    """pose/betas/trans of a fit or prediction as (1, n) float64 tensors, the body model's inputs."""
    import torch

    return {
        "pose": torch.as_tensor(np.asarray(person["pose"], dtype=np.float64).reshape(1, -1)),
        "betas": torch.as_tensor(np.asarray(person["betas"], dtype=np.float64).reshape(1, -1)),
        "trans": torch.as_tensor(np.asarray(person["trans"], dtype=np.float64).reshape(1, 3)),
    }


def _pose_body(model, person: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices and (24, 3) evaluation joints of ``model`` posed by pose/betas/trans (float64)."""
    import torch

    from chore_eval.body import evaluation_joints

    with torch.no_grad():
        out = model(**_body_inputs(person))
    joints = evaluation_joints(out.joints)
    return out.vertices[0].numpy().astype(np.float64), np.asarray(joints[0], dtype=np.float64)


def _body_joints(model, person: dict[str, Any]) -> np.ndarray:
    """(24, 3) evaluation joints of ``model`` posed by pose/betas/trans, without skinning the vertices
    (the same values as :func:`_pose_body`'s, for a fraction of the time)."""
    import torch

    from chore_eval.body import evaluation_joints

    with torch.no_grad():
        joints = model.joints(**_body_inputs(person))
    return np.asarray(evaluation_joints(joints)[0], dtype=np.float64)


# ---- ground truth ----------------------------------------------------------------------------------

@dataclass
class GroundTruth:
    recon: Reconstruction
    template_points: np.ndarray | None  # centred template (W, 3) the GT object pose acts on
    K: np.ndarray
    note: str = ""  # why joint metrics are skipped, when they are


def load_ground_truth(root: BehaveRoot, task: FrameTask, config: ScoreConfig) -> GroundTruth:
    """GT meshes (and joints when asked) of one frame in view ``task.kinect``'s colour camera frame."""
    seq = root.sequence(task.sequence)
    frame = seq.frame(task.frame)
    calib = root.calibration(seq, task.kinect)
    person_pkl, person_ply = frame.person_fit_paths()
    body_v, body_f = read_mesh(person_ply)
    joints = None
    joints_note = ""
    if config.joints:
        fit = read_person_fit(person_pkl)
        try:
            model = _body_model(len(body_v), seq.gender, config.body_model_dir)
        except (ValueError, OSError) as exc:  # no body model for this mesh: joint metrics are skipped
            joints_note = f"joint metrics skipped: {exc}"
        else:
            joints = calib.world_to_camera(_body_joints(model, fit))
    recon = Reconstruction(body_vertices=calib.world_to_camera(body_v), body_faces=body_f, joints=joints)

    template_points = None
    obj_pkl, obj_ply = frame.object_fit_paths()
    if obj_pkl.is_file() or obj_ply.is_file():
        template = root.template(seq.object)
        fit = read_object_fit(obj_pkl)
        R_wl, t_wl = calib.world_to_local
        if obj_ply.is_file():
            obj_world, _ = read_mesh(obj_ply)
            if len(obj_world) != len(template.vertices):
                raise BehaveFormatError(obj_ply, "wrong shape", f"{len(obj_world)} vertices, the template "
                                        f"has {len(template.vertices)}")
        else:
            obj_world = template.posed(fit["angle"], fit["trans"])
        recon.object_vertices = calib.world_to_camera(obj_world)
        recon.object_faces = template.faces
        recon.object_rotation = R_wl @ axis_angle_to_matrix(fit["angle"])
        recon.object_translation = R_wl @ fit["trans"] + t_wl
        template_points = template.vertices - template.center
    return GroundTruth(recon=recon, template_points=template_points, K=calib.color_K, note=joints_note)


# ---- predictions -----------------------------------------------------------------------------------

def prediction_reconstruction(pred: Prediction, gt: GroundTruth, root: BehaveRoot, task: FrameTask,
                              config: ScoreConfig) -> Reconstruction:
    """Turn a prediction into meshes: given vertices are used as they are; parameters are posed with the
    body model of the GT's family (by its vertex count) and the object template."""
    person = pred.person or {}
    vertices = person.get("vertices")
    faces = person.get("faces")
    joints = None
    if vertices is None and "pose" not in person:
        raise ValueError("the person prediction has neither vertices nor pose parameters")
    if vertices is None or (gt.recon.joints is not None and "pose" in person):
        model = _body_model(len(gt.recon.body_vertices), task.gender, config.body_model_dir)
        if vertices is None:
            vertices, joints = _pose_body(model, person)
        else:
            joints = _body_joints(model, person)
        if faces is None:
            faces = np.asarray(model.faces, dtype=np.int64)
    if faces is None:  # vertices without faces (results.pkl): the GT body's topology
        faces = gt.recon.body_faces
    recon = Reconstruction(body_vertices=np.asarray(vertices, dtype=np.float64), body_faces=faces,
                           joints=joints)
    if pred.obj is not None:
        template = root.template(task.category)
        obj = pred.obj
        recon.object_faces = obj.get("faces", template.faces)
        recon.object_rotation = obj.get("rotation")
        recon.object_translation = obj.get("translation")
        if obj.get("vertices") is not None:
            recon.object_vertices = np.asarray(obj["vertices"], dtype=np.float64)
        elif obj.get("rotation") is not None:
            centred = template.vertices - template.center
            recon.object_vertices = obj.get("scale", 1.0) * centred @ obj["rotation"].T + obj["translation"]
        else:
            raise ValueError("the object prediction has neither vertices nor a pose")
    return recon


def visibility(root: BehaveRoot, task: FrameTask) -> float:
    """Visible / full object pixels (obj_rend_mask / obj_rend_full) of the view; NaN without a full mask."""
    frame = root.sequence(task.sequence).frame(task.frame)
    full_path = frame.view_file("obj_full", task.kinect)
    if not full_path.is_file():
        return float("nan")
    full = int(read_mask(full_path).sum())
    visible = int(read_mask(frame.view_file("obj_mask", task.kinect)).sum())
    return visible / full if full else 0.0


#: ``scorer(recon, gt, protocol, rng, task, config) -> metrics``: the metric step of :func:`score_frame`
#: (a module-level function, so that workers can receive it). It may raise PredictionMissingError
#: (status ``missing``) or ValueError / OSError (``failed``).
FrameScorer = Callable[[Reconstruction, GroundTruth, Any, np.random.Generator, FrameTask, ScoreConfig],
                       dict[str, Any]]


def mesh_scorer(recon: Reconstruction, gt: GroundTruth, protocol, rng: np.random.Generator, task: FrameTask,
                config: ScoreConfig) -> dict[str, Any]:
    """The default metric step: every metric of :func:`chore_eval.metrics.score_reconstruction`."""
    return score_reconstruction(recon, gt.recon, protocol, rng, K=gt.K, template_points=gt.template_points,
                                symmetries=config.symmetries.get(task.category), contacts=config.contacts)


def score_frame(args: tuple[FrameTask, ScoreConfig] | tuple[FrameTask, ScoreConfig, FrameScorer]
                ) -> dict[str, Any]:
    """One row of the per-frame table (see the module docstring for ``status``). Runs in a worker.
    ``args`` may carry a third element, the metric step (default :func:`mesh_scorer`)."""
    task, config = args[0], args[1]
    scorer = args[2] if len(args) > 2 else mesh_scorer
    row: dict[str, Any] = {"sequence": task.sequence, "frame": task.frame, "kinect": task.kinect,
                           "category": task.category, "status": "", "message": "", "visibility": np.nan,
                           "human_only": False, "alignment": ""}
    row.update(dict.fromkeys(FRAME_METRICS, np.nan))
    root = _root(config.gt_root)
    excluded, why = "", ""  # the visibility rule's verdict ("low_visibility" or "no_full_mask") and why
    try:
        if config.min_visibility > 0:
            row["visibility"] = visibility(root, task)
            if np.isnan(row["visibility"]) and not config.keep_unknown_visibility:
                excluded, why = "no_full_mask", f"no k{task.kinect}.obj_rend_full: visibility unknown"
            elif row["visibility"] < config.min_visibility:
                excluded, why = "low_visibility", f"visibility {row['visibility']:.2f}"
            if excluded and config.protocol != "rhobin":
                row.update(status=excluded, message=why if excluded == "no_full_mask" else "")
                return row
    except BehaveFormatError as exc:
        row.update(status="gt_error", message=exc.reason(root.path))
        return row
    try:
        if config.prediction_format == "rhobin":
            if task.rhobin is None:
                raise PredictionMissingError("no entry in results.pkl")
            pred = task.rhobin
        else:
            pred = read_prediction(config.pred_root, task.sequence, task.frame, task.kinect)
    except PredictionMissingError as exc:
        row.update(status="missing", message=str(exc))
        return row
    except BehaveFormatError as exc:
        row.update(status="unreadable", message=exc.reason(config.pred_root))
        return row
    row["human_only"] = pred.human_only
    if excluded:  # rhobin: the human track only, whose metrics do not look at the object
        pred = Prediction(person=pred.person, obj=None, source=pred.source)
    try:
        gt = load_ground_truth(root, task, config)
    except BehaveFormatError as exc:
        row.update(status="gt_error", message=exc.reason(root.path))
        return row
    try:
        recon = prediction_reconstruction(pred, gt, root, task, config)
        protocol = get_protocol(config.protocol, config.seed)
        rng = protocol.frame_rng(f"{task.sequence}/{task.frame}/k{task.kinect}")
        metrics = scorer(recon, gt, protocol, rng, task, config)
    except PredictionMissingError as exc:
        row.update(status="missing", message=str(exc))
        return row
    except (ValueError, OSError) as exc:  # BehaveFormatError and the body model's errors included
        row.update(status="failed", message=str(exc))
        return row
    row.update(metrics)
    row["status"] = "scored"
    row["message"] = gt.note
    if excluded:
        row.update({m: np.nan for m in FRAME_METRICS if m not in HUMAN_TRACK_METRICS}, alignment="",
                   status="human_track",
                   message="; ".join(filter(None, [f"human track only ({why})", gt.note])))
    return row


def score_dataset(config: ScoreConfig, workers: int | None = None,
                  rhobin: dict[tuple[str, str, int], Prediction] | None = None,
                  progress: bool | None = None, scorer: FrameScorer = mesh_scorer) -> list[dict[str, Any]]:
    """Rows of every selected frame in (sequence, frame) order, scored by ``workers`` processes with the
    metric step ``scorer``."""
    root = _root(config.gt_root)
    tasks = select_frames(root, config, rhobin)
    rows: list[dict[str, Any] | None] = [None] * len(tasks)
    for index, result in parallel_map(score_frame, [(t, config, scorer) for t in tasks], workers=workers,
                                      desc="scoring", unit="frame", disable_progress=progress is False):
        if isinstance(result, Exception):  # a bug, not bad input: keep the frame, say what happened
            task = tasks[index]
            result = {"sequence": task.sequence, "frame": task.frame, "kinect": task.kinect,
                      "category": task.category, "status": "failed",
                      "message": f"{type(result).__name__}: {result}"}
        rows[index] = result
    return [r for r in rows if r is not None]
