"""Score a folder of predictions against a BEHAVE-format ground truth, frame by frame, on all cores.

This is the I/O side of ``chore-eval score``: select the test frames as the paper does, load GT meshes from
the fit files (moved into the scored view's colour camera frame:
:func:`chore_eval.behave.groundtruth.load_ground_truth`), load each prediction, and hand both to the pure
:func:`chore_eval.metrics.score_reconstruction` under the configuration's
:class:`~chore_eval.metrics.Protocol`. Every selected frame yields one row, whatever happened to it:
``status`` is ``scored``, ``missing`` (no prediction), ``unreadable`` (a prediction file is broken),
``gt_error`` (a GT file is missing or broken), ``failed`` (prediction and GT do not fit together, e.g.
different topologies), ``low_visibility`` (excluded by the visibility rule), ``no_full_mask`` (no
``obj_rend_full``, so the visibility is unknown: dropped as CHORE does, unless ``keep_unknown_visibility``)
or ``human_track`` (protocols with ``human_track``, i.e. ``rhobin``: a frame the visibility rule excludes
from the joint and object tracks, scored for the challenge's human track, which has no visibility filter:
only :data:`HUMAN_TRACK_METRICS` are kept).

A row is a :class:`FrameScore`; :meth:`FrameScore.to_row` gives the ``frames.csv`` columns in order.
:func:`score_dataset` scores one prediction folder; :func:`score_methods` several of the same frames in
one pass, each frame's GT read and drawn once for all (:class:`FrameGroundTruth`), every folder's rows
those of :func:`score_dataset` alone, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave import BehaveFormatError, BehaveRoot, read_mask
from chore_eval.behave.groundtruth import GroundTruth, load_ground_truth
from chore_eval.behave.layout import shared_root
from chore_eval.behave.predictions import Prediction, PredictionMissingError, read_prediction
from chore_eval.behave.views import check_mask_size
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.metrics import FRAME_METRICS, PROTOCOLS, Protocol, Reconstruction, score_reconstruction
from chore_eval.metrics.sharing import SharedGroundTruth

STATUSES = ("scored", "missing", "unreadable", "gt_error", "failed", "low_visibility", "no_full_mask",
            "human_track")
#: The metrics of the RHOBIN human track (no visibility filter), kept on ``human_track`` rows.
HUMAN_TRACK_METRICS = ("v2v_human", "chamfer_human_body", "mpjpe", "pa_mpjpe", "pck", "auc")


@dataclass(frozen=True)
class ScoreConfig:
    """What ``chore-eval score`` was asked to do (:meth:`to_json` is written to score.json). The
    protocol's ``seed`` draws the surface samples (``seed`` in the JSON)."""

    gt_root: str
    pred_root: str
    method: str
    protocol: Protocol = PROTOCOLS["chore-paper"]
    prediction_format: str = "layout"  # "layout" or "rhobin"
    split: str = "test"  # "test", "train" or "all"
    kinect: int = 1
    min_visibility: float = 0.3
    keep_unknown_visibility: bool = False  # score frames without obj_rend_full (CHORE drops them)
    categories: list[str] | None = None
    joints: bool = True
    contacts: bool = True
    body_model_dir: str | None = None
    symmetries: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The configuration as JSON (score.json's ``config``): the fields in order, the protocol by its
        name, its seed as ``seed`` just before ``symmetries``."""
        out = asdict(self)
        symmetries = out.pop("symmetries")
        return {**out, "protocol": self.protocol.name, "seed": self.protocol.seed, "symmetries": symmetries}


@dataclass(frozen=True)
class FrameScore:
    """One selected frame's outcome (a row of ``frames.csv``; the module docstring lists ``status``).

    ``visibility``: visible / full object pixels (NaN when unknown or not measured); ``alignment``: what
    the Procrustes was estimated on ("" when not scored); ``metrics``: values of
    :data:`~chore_eval.metrics.FRAME_METRICS` in SI units (metres, degrees, pixels, fractions; absent ones
    are NaN); ``extra``: a metric step's own columns (e.g. the neural row's point counts), after them.
    """

    sequence: str
    frame: str
    kinect: int
    category: str
    status: str = ""
    message: str = ""
    visibility: float = np.nan
    human_only: bool = False
    alignment: str = ""
    metrics: Mapping[str, float] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_row(self) -> dict[str, Any]:
        """The ``frames.csv`` row: identification, status, message, visibility, human_only, alignment,
        every :data:`~chore_eval.metrics.FRAME_METRICS` value, then ``extra``, in that column order."""
        row: dict[str, Any] = {"sequence": self.sequence, "frame": self.frame, "kinect": self.kinect,
                               "category": self.category, "status": self.status, "message": self.message,
                               "visibility": self.visibility, "human_only": self.human_only,
                               "alignment": self.alignment}
        row.update({m: self.metrics.get(m, np.nan) for m in FRAME_METRICS})
        row.update(self.extra)
        return row

    def with_metrics(self, values: Mapping[str, Any]) -> FrameScore:
        """This frame with a metric step's output (:data:`FrameScorer`): its ``alignment``, its
        :data:`~chore_eval.metrics.FRAME_METRICS` values, anything else into ``extra``."""
        metrics = {k: v for k, v in values.items() if k in FRAME_METRICS}
        extra = {k: v for k, v in values.items() if k not in FRAME_METRICS and k != "alignment"}
        return replace(self, alignment=str(values.get("alignment", self.alignment)), metrics=metrics,
                       extra={**self.extra, **extra})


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


def unmatched_predictions(root: BehaveRoot, pred_root: str | Path, kinect: int) -> list[str]:
    """Prediction views of ``pred_root`` (``<seq>/<frame>/k<kinect>.person|object.pkl``) that have no
    ground truth in ``root``: "<seq>/" for a sequence the root lacks (with its frame count), "<seq>/<frame>"
    for a frame; sorted. They are never scored, so a report lists them."""
    pred_root = Path(pred_root)
    known = {seq.name: {f.name for f in seq.frames()} for seq in root.sequences()}
    names = (f"k{kinect}.person.pkl", f"k{kinect}.object.pkl")
    out = []
    for seq_dir in sorted(p for p in pred_root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        frames = sorted(f.name for f in seq_dir.iterdir()
                        if f.is_dir() and any((f / n).is_file() for n in names))
        if seq_dir.name not in known:
            if frames:
                out.append(f"{seq_dir.name}/ ({len(frames)} frames)")
            continue
        out.extend(f"{seq_dir.name}/{frame}" for frame in frames if frame not in known[seq_dir.name])
    return out


# ---- predictions -----------------------------------------------------------------------------------

def prediction_reconstruction(pred: Prediction, gt: GroundTruth, root: BehaveRoot, task: FrameTask,
                              config: ScoreConfig) -> Reconstruction:
    """Turn a prediction into meshes: given vertices are used as they are; parameters are posed with the
    body model of the GT's family (by its vertex count) and the object template."""
    person = pred.person
    vertices, faces = person.vertices, person.faces
    joints = None
    if vertices is None or (gt.recon.joints is not None and person.has_parameters):
        from chore_eval.body import evaluation_joints, shared_body_model_for_mesh

        model = shared_body_model_for_mesh(len(gt.recon.body_vertices), task.gender, config.body_model_dir)
        # Joints alone (no skinning) when the prediction brings its own mesh.
        posed = model.pose_arrays(person.pose, person.betas, person.trans, vertices=vertices is None)
        joints = evaluation_joints(posed.joints)
        if vertices is None:
            vertices = posed.vertices
        if faces is None:
            faces = np.asarray(model.faces, dtype=np.int64)
    if faces is None:  # vertices without faces (results.pkl): the GT body's topology
        faces = gt.recon.body_faces
    recon = Reconstruction(body_vertices=vertices, body_faces=faces, joints=joints)
    obj = pred.obj
    if obj is not None:
        recon.object_vertices, recon.object_faces = obj.mesh(root.template(task.category))
        recon.object_rotation = obj.rotation
        recon.object_translation = obj.translation
    return recon


def visibility(root: BehaveRoot, task: FrameTask) -> float:
    """Visible / full object pixels (obj_rend_mask / obj_rend_full) of the view; NaN without a full mask;
    BehaveFormatError when the two masks differ in size (the ratio would mean nothing)."""
    frame = root.sequence(task.sequence).frame(task.frame)
    full_path = frame.view_file("obj_full", task.kinect)
    if not full_path.is_file():
        return float("nan")
    full_mask = read_mask(full_path)
    visible_path = frame.view_file("obj_mask", task.kinect)
    visible_mask = read_mask(visible_path)
    check_mask_size(visible_path, visible_mask, full_mask.shape[::-1], f"the full mask {full_path.name}")
    full = int(full_mask.sum())
    return int(visible_mask.sum()) / full if full else 0.0


#: ``scorer(recon, gt, protocol, rng, task, config) -> metrics``: the metric step of :func:`score_frame`
#: (a module-level function, so that workers can receive it): {metric: value} with the ``alignment``
#: (:meth:`FrameScore.with_metrics`). It may raise PredictionMissingError (status ``missing``) or
#: ValueError / OSError (``failed``).
FrameScorer = Callable[[Reconstruction, GroundTruth, Protocol, np.random.Generator, FrameTask, ScoreConfig],
                       dict[str, Any]]


def mesh_scorer(recon: Reconstruction, gt: GroundTruth, protocol: Protocol, rng: np.random.Generator,
                task: FrameTask, config: ScoreConfig,
                shared: SharedGroundTruth | None = None) -> dict[str, Any]:
    """The default metric step: every metric of :func:`chore_eval.metrics.score_reconstruction`
    (``shared``: the frame's GT draws, when several methods are scored on it)."""
    return score_reconstruction(recon, gt.recon, protocol, rng, K=gt.K, template_points=gt.template_points,
                                symmetries=config.symmetries.get(task.category), contacts=config.contacts,
                                shared=shared)


class FrameGroundTruth:
    """What every method scored on one frame reads of its GT, read once: the view's visibility, the
    :class:`GroundTruth` (each, or the BehaveFormatError reading it raised, kept on first use) and the
    GT draws of :func:`mesh_scorer` (:class:`~chore_eval.metrics.sharing.SharedGroundTruth`). Frame
    selection, visibility rule and GT loading follow ``config`` (its ``gt_root``, ``min_visibility``,
    ``joints``, ``body_model_dir``: the same for every method scored with it)."""

    def __init__(self, task: FrameTask, config: ScoreConfig) -> None:
        self.task, self.config = task, config
        self.root = shared_root(config.gt_root)
        self._kept: dict[str, Any] = {}
        self.draws: SharedGroundTruth | None = None

    def _once(self, name: str, read: Callable[[], Any]) -> Any:
        if name not in self._kept:
            try:
                self._kept[name] = read()
            except BehaveFormatError as exc:
                self._kept[name] = exc
        if isinstance(self._kept[name], BehaveFormatError):
            raise self._kept[name]
        return self._kept[name]

    def visibility(self) -> float:
        """:func:`visibility` of the frame's view."""
        return self._once("visibility", lambda: visibility(self.root, self.task))

    def ground_truth(self) -> GroundTruth:
        """:func:`~chore_eval.behave.groundtruth.load_ground_truth` of the frame's view."""
        def load() -> GroundTruth:
            task, config = self.task, self.config
            gt = load_ground_truth(self.root, task.sequence, task.frame, task.kinect, joints=config.joints,
                                   model_dir=config.body_model_dir)
            self.draws = SharedGroundTruth(gt.recon)
            return gt
        return self._once("ground_truth", load)

    def scorer(self, scorer: FrameScorer) -> FrameScorer:
        """``scorer``, or for :func:`mesh_scorer` the same step drawing through this frame's GT draws."""
        if scorer is not mesh_scorer:
            return scorer
        return lambda recon, gt, *rest: mesh_scorer(recon, gt, *rest, shared=self.draws)


def score_frame(task: FrameTask, config: ScoreConfig, scorer: FrameScorer = mesh_scorer,
                frame: FrameGroundTruth | None = None) -> FrameScore:
    """One frame's :class:`FrameScore` (see the module docstring for ``status``) with the metric step
    ``scorer``; ``frame``: the frame's GT as read for the methods scored before (by default read here).
    Runs in a worker."""
    score = FrameScore(task.sequence, task.frame, task.kinect, task.category)
    protocol = config.protocol
    frame = FrameGroundTruth(task, config) if frame is None else frame
    root = frame.root
    excluded, why = "", ""  # the visibility rule's verdict ("low_visibility" or "no_full_mask") and why
    try:
        if config.min_visibility > 0:
            score = replace(score, visibility=frame.visibility())
            if np.isnan(score.visibility) and not config.keep_unknown_visibility:
                excluded, why = "no_full_mask", f"no k{task.kinect}.obj_rend_full: visibility unknown"
            elif score.visibility < config.min_visibility:
                excluded, why = "low_visibility", f"visibility {score.visibility:.2f}"
            if excluded and not protocol.human_track:
                return replace(score, status=excluded, message=why if excluded == "no_full_mask" else "")
    except BehaveFormatError as exc:
        return replace(score, status="gt_error", message=exc.reason(root.path))
    try:
        if config.prediction_format == "rhobin":
            if task.rhobin is None:
                raise PredictionMissingError("no entry in results.pkl")
            pred = task.rhobin
        else:
            pred = read_prediction(config.pred_root, task.sequence, task.frame, task.kinect)
    except PredictionMissingError as exc:
        return replace(score, status="missing", message=str(exc))
    except BehaveFormatError as exc:
        return replace(score, status="unreadable", message=exc.reason(config.pred_root))
    score = replace(score, human_only=pred.human_only)
    if excluded:  # the human track only, whose metrics do not look at the object
        pred = Prediction(person=pred.person, obj=None, source=pred.source)
    try:
        gt = frame.ground_truth()
    except BehaveFormatError as exc:
        return replace(score, status="gt_error", message=exc.reason(root.path))
    try:
        recon = prediction_reconstruction(pred, gt, root, task, config)
        rng = protocol.frame_rng(f"{task.sequence}/{task.frame}/k{task.kinect}")
        metrics = frame.scorer(scorer)(recon, gt, protocol, rng, task, config)
    except PredictionMissingError as exc:
        return replace(score, status="missing", message=str(exc))
    except (ValueError, OSError) as exc:  # BehaveFormatError and the body model's errors included
        return replace(score, status="failed", message=str(exc))
    score = replace(score.with_metrics(metrics), status="scored", message=gt.note)
    if excluded:
        kept = {m: v for m, v in score.metrics.items() if m in HUMAN_TRACK_METRICS}
        score = replace(score, metrics=kept, alignment="", status="human_track",
                        message="; ".join(filter(None, [f"human track only ({why})", gt.note])))
    return score


def _score_task(task: FrameTask, run: tuple[tuple[ScoreConfig, ...], FrameScorer]) -> list[FrameScore]:
    """:func:`score_frame` of a task for each of the run's configurations, with its metric step, the
    frame's GT read once (:class:`FrameGroundTruth`); the run is sent once per worker."""
    configs, scorer = run
    frame = FrameGroundTruth(task, configs[0])
    return [score_frame(task, config, scorer, frame) for config in configs]


def _score_frames(configs: tuple[ScoreConfig, ...], execution: ExecutionOptions,
                  rhobin: dict[tuple[str, str, int], Prediction] | None, progress: bool | None,
                  scorer: FrameScorer) -> list[list[FrameScore]]:
    """Per configuration, the :class:`FrameScore` of every frame ``configs[0]`` selects, in (sequence,
    frame) order, all configurations scored in one pass over the frames."""
    tasks = select_frames(shared_root(configs[0].gt_root), configs[0], rhobin)
    scores: list[list[FrameScore] | None] = [None] * len(tasks)
    for index, result in execution.map(_score_task, tasks, shared=(configs, scorer), desc="scoring",
                                       unit="frame", disable_progress=progress is False):
        if isinstance(result, Exception):  # a bug, not bad input: keep the frame, say what happened
            task = tasks[index]
            result = [FrameScore(task.sequence, task.frame, task.kinect, task.category, status="failed",
                                 message=f"{type(result).__name__}: {result}")] * len(configs)
        scores[index] = result
    done = [r for r in scores if r is not None]
    return [[frame[i] for frame in done] for i in range(len(configs))]


def score_dataset(config: ScoreConfig, execution: ExecutionOptions = ExecutionOptions(),  # noqa: B008
                  rhobin: dict[tuple[str, str, int], Prediction] | None = None,
                  progress: bool | None = None, scorer: FrameScorer = mesh_scorer) -> list[FrameScore]:
    """The :class:`FrameScore` of every selected frame in (sequence, frame) order, scored as ``execution``
    says with the metric step ``scorer``."""
    return _score_frames((config,), execution, rhobin, progress, scorer)[0]


#: The fields of :class:`ScoreConfig` that every configuration of :func:`score_methods` shares: which
#: frames, which GT, and the visibility rule and protocol that decide each frame's GT draws.
SHARED_FIELDS = ("gt_root", "split", "kinect", "categories", "protocol", "min_visibility",
                 "keep_unknown_visibility", "joints", "body_model_dir")


def score_methods(configs: Sequence[ScoreConfig],
                  execution: ExecutionOptions = ExecutionOptions(),  # noqa: B008
                  progress: bool | None = None) -> dict[str, list[FrameScore]]:
    """Score several prediction folders of the same frames in one pass (e.g. an ablation's rows and
    baselines): {method: its :class:`FrameScore` list}, each the list :func:`score_dataset` gives for its
    configuration alone, row for row and bit for bit. Each frame's GT is read once for every method and
    its surface samples, their KD-trees and the GT contact labels are drawn once for every method whose
    metrics reach the draw in the same generator state (:mod:`chore_eval.metrics.sharing`).

    ValueError when the configurations differ in a field of :data:`SHARED_FIELDS`, two have the same
    ``method``, one reads the ``rhobin`` format, or there are none."""
    configs = tuple(configs)
    if not configs:
        raise ValueError("score_methods needs at least one configuration")
    for name in SHARED_FIELDS:
        values = {repr(getattr(c, name)) for c in configs}
        if len(values) > 1:
            raise ValueError(f"score_methods scores one set of frames: the configurations differ in "
                             f"{name} ({', '.join(sorted(values))})")
    methods = [c.method for c in configs]
    if len(set(methods)) < len(methods):
        raise ValueError(f"score_methods needs one configuration per method, got {', '.join(methods)}")
    if any(c.prediction_format != "layout" for c in configs):
        raise ValueError("score_methods reads prediction folders (format 'layout'), not results.pkl")
    return dict(zip(methods, _score_frames(configs, execution, None, progress, mesh_scorer), strict=True))
