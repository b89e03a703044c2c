"""Running a method over a dataset or photos: :func:`run_method` predicts every view (spread by the
run's :class:`~chore_eval.common.parallel.ExecutionOptions`), writes its prediction files and its object's
mask overlap (``k<view>.overlap.json``), and keeps the run's record (``run.json``,
:mod:`chore_eval.methods.records`) and provenance."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chore_eval.behave import BehaveFormatError, BehaveRoot, FrameRef, ViewCalibration
from chore_eval.behave.demo_layout import DEMO_KINECT, DemoImage
from chore_eval.behave.layout import shared_root
from chore_eval.behave.predictions import Prediction, prediction_paths, write_prediction
from chore_eval.behave.templates import TemplateLibrary
from chore_eval.common.atomic import write_json_atomic
from chore_eval.common.provenance import json_ready, write_provenance
from chore_eval.common.rng import keyed_rng
from chore_eval.methods.options import RunOptions
from chore_eval.methods.records import (
    RESCUE_SUMMARY,
    RunResult,
    check_resumable,
    overlap_record_path,
    previous_rescue,
    run_settings,
    write_overlap_record,
    write_run_record,
)
from chore_eval.methods.registry import available_methods
from chore_eval.methods.spec import RunContext
from chore_eval.render.silhouette import LOW_OVERLAP_IOU
from chore_eval.synth.procedural import photo_templates

__all__ = ["plain_reason", "run_method"]

_ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")


def plain_reason(exc: BaseException, where: Path | None = None) -> str:
    """One line for a failed view: the file and problem of a BehaveFormatError (relative to ``where``),
    else "Type: message", without terminal colour codes and on one line."""
    reason = exc.reason(where) if isinstance(exc, BehaveFormatError) else f"{type(exc).__name__}: {exc}"
    return " ".join(_ANSI.sub("", reason).split())


@dataclass(frozen=True)
class _ViewTask:
    """One view to predict (picklable, sent to a worker; the run's options go once per worker): a frame
    of a sequence, or a photo (``sequence`` empty, ``frame`` the image's name, ``path`` its folder)."""

    sequence: str
    frame: str
    path: str | None = None


def _open_view(task: _ViewTask, run: RunOptions
               ) -> tuple[FrameRef, ViewCalibration, BehaveRoot | TemplateLibrary]:
    """(frame, calibration, template source) of a task's view. A photo is checked whole first (every
    file, mask sizes, keypoint counts; BehaveFormatError names the file) and its camera is written beside
    its prediction (``k1.camera.json``: the intrinsics and the rule that gave them)."""
    if run.photos is not None:
        frame, camera = run.photos.open(DemoImage(task.frame, Path(task.path)))
        folder = prediction_paths(run.output, frame.sequence, frame, DEMO_KINECT)["person_pkl"].parent
        write_json_atomic(folder / f"k{DEMO_KINECT}.camera.json", camera.to_json())
        return frame, ViewCalibration.color_only(camera.K, camera.size), photo_templates(run.photos.templates)
    root = shared_root(str(run.gt_root))
    seq = root.sequence(task.sequence)
    return seq.frame(task.frame), root.calibration(seq, run.kinect), root


def _overlap(frame: FrameRef, kinect: int, calibration: ViewCalibration, root: BehaveRoot | TemplateLibrary,
             prediction: Prediction) -> dict[str, Any] | None:
    """The predicted object's :class:`~chore_eval.render.silhouette.MaskOverlap` with the view's object
    mask (JSON-ready, with the threshold and verdict), None for a human-only prediction. The method's
    overlap rescue, if it has one, is recorded by the caller."""
    if prediction.obj is None:
        return None
    from chore_eval.behave.views import read_view_masks
    from chore_eval.render.silhouette import mask_overlap

    person, obj = read_view_masks(frame, kinect, calibration)
    vertices, faces = prediction.obj.mesh(root.template(frame.sequence.object))
    overlap = mask_overlap(vertices, faces, calibration.color_K_for(obj.shape[::-1]), obj, person).to_json()
    return {**overlap, "threshold": LOW_OVERLAP_IOU, "low": overlap["object_mask_iou"] < LOW_OVERLAP_IOU}


def _run_task(task: _ViewTask, shared: tuple[RunOptions, Any]) -> dict[str, Any]:
    """Predict one view, write its files and its object's mask overlap; returns the overlap record (or
    None for a human-only view) under "overlap"."""
    run, method_options = shared
    frame, calibration, root = _open_view(task, run)
    if run.overwrite:  # computed again; a view that now fails leaves no other run's files behind
        for path in prediction_paths(run.output, frame.sequence, frame, run.kinect).values():
            path.unlink(missing_ok=True)
    rng = keyed_rng(run.seed, f"{task.sequence}/{task.frame}/k{run.kinect}")
    context = RunContext(root=root, calibration=calibration, options=method_options, rng=rng,
                         output=run.output)
    prediction = available_methods()[run.method].run(frame, run.kinect, context)
    write_prediction(run.output, frame.sequence, frame, run.kinect, person=prediction.person,
                     obj=prediction.obj)
    record_path = overlap_record_path(run.output, frame, run.kinect)
    rescue = prediction.rescue if not prediction.source else previous_rescue(record_path, run.method)
    try:
        overlap = _overlap(frame, run.kinect, calibration, root, prediction)
    except (BehaveFormatError, ValueError, OSError) as exc:  # the prediction stands; say why it is unmeasured
        overlap = {"object_mask_iou": None, "error": plain_reason(exc)}
    if overlap is None:
        record_path.unlink(missing_ok=True)
        return {"overlap": None, "rescue": None}
    if rescue is not None:
        overlap["rescue"] = rescue
    write_overlap_record(record_path, run.method, overlap)
    return {"overlap": overlap, "rescue": rescue}


def _tasks(run: RunOptions) -> tuple[list[_ViewTask], Path]:
    """The views of a run and the folder failure reasons are shown relative to."""
    if run.photos is not None:
        images = run.photos.image_folders()
        photo_templates(run.photos.templates).template(run.photos.category)  # an unknown category stops here
        return [_ViewTask("", image.name, str(image.path)) for image in images], Path(run.photos.images)
    root = BehaveRoot(run.gt_root)
    if run.split != "all" and not root.split():
        raise ValueError(f"{root.path}: no split.json, so no '{run.split}' split; use --split all")
    return ([_ViewTask(seq.name, frame.name)
             for seq in root.sequences() if (run.split == "all" or seq.split == run.split)
             and run.kinect in seq.kinects for frame in seq.frames()], root.path)


def _add_outcome(result: RunResult, task: _ViewTask, outcome: dict[str, Any] | Exception, kinect: int,
                 where: Path) -> None:
    """Count one view's outcome (``_run_task``'s record, or the exception that ended it) in ``result``:
    a failure with its reason (relative to ``where``), or a written view with its rescue and its
    measured object overlap."""
    if isinstance(outcome, Exception):
        result.failures.append({"sequence": task.sequence, "frame": task.frame, "kinect": str(kinect),
                                "reason": plain_reason(outcome, where)})
        return
    result.written += 1
    overlap, rescue = outcome["overlap"], outcome["rescue"]
    if rescue is not None and rescue.get("ran"):
        result.rescues.append({"sequence": task.sequence, "frame": task.frame,
                               **{k: rescue.get(k) for k in RESCUE_SUMMARY}})
    if overlap is not None and overlap.get("object_mask_iou") is not None:
        result.overlap_measured += 1
        if overlap["low"]:
            result.low_overlap.append({"sequence": task.sequence, "frame": task.frame,
                                       "object_mask_iou": overlap["object_mask_iou"],
                                       "centre_offset_px": overlap["centre_offset_px"]})


def run_method(run: RunOptions, method_options: Any = None) -> RunResult:
    """Run method ``run.method`` on every frame of ``run.split`` seen by ``run.kinect`` (or on every photo
    of ``run.photos``: their predictions go to ``run.output/<image>/``) and write the predictions under
    ``run.output``, with ``run.json`` (settings, counts, failures) and ``provenance.json``;
    ``method_options`` is the method's typed options record (its ``make_options(args)``).

    Failing views are recorded, the run goes on. Before the first view: an output folder holding another
    run's predictions (RunMismatchError, unless ``run.overwrite``), a file the method's ``preflight``
    cannot read, or an unknown object category of photos stop it (ValueError)."""
    methods = available_methods()
    if run.method not in methods:
        raise ValueError(f"unknown method {run.method!r}; available: {', '.join(sorted(methods))}")
    run = run.absolute()
    settings = run_settings(run, method_options)
    check_resumable(run, settings)
    if methods[run.method].preflight is not None:
        methods[run.method].preflight(method_options)
    tasks, where = _tasks(run)
    write_run_record(run, settings, None)
    result = RunResult()
    # The method's options may be large (a fitter's): they go to each worker once, not with every view.
    for index, outcome in run.execution.map(_run_task, tasks, shared=(run, method_options),
                                            desc=f"running {run.method}", unit="view"):
        _add_outcome(result, tasks[index], outcome, run.kinect, where)
    result.failures.sort(key=lambda f: (f["sequence"], f["frame"]))
    result.low_overlap.sort(key=lambda f: (f["sequence"], f["frame"]))
    result.rescues.sort(key=lambda f: (f["sequence"], f["frame"]))
    write_run_record(run, settings, result)
    write_provenance(run.output, json_ready({"run": run, "method_options": method_options}),
                     {"method": run.seed})
    return result
