"""Methods that ``chore-eval run --method NAME`` runs over a BEHAVE-format dataset or photos, and their
registry.

A method is a :class:`MethodSpec`: a function ``run(frame, kinect, context) -> Prediction`` that predicts
one view of one frame in that view's colour camera frame (:class:`~chore_eval.behave.predictions.Prediction`,
written by :func:`~chore_eval.behave.predictions.write_prediction`), a one-line help, and optionally its
own command-line options (``add_arguments``) with the typed options record built from them once, in the
console script (``make_options(args)``; the run hands it to every view as ``context.options``).

Methods are registered under their name in the entry-point group :data:`METHOD_GROUP`
(``chore_eval.methods``), so any package adds one without editing this library; ``baselines`` declares
its two in the toolkit's ``pyproject.toml``::

    [project.entry-points."chore_eval.methods"]
    phosa = "baselines.methods:PHOSA"

where ``baselines/methods.py`` has ``PHOSA = MethodSpec(run=run_phosa, help=..., add_arguments=...,
make_options=...)`` (see :mod:`chore_eval.common.plugins` for how a source checkout's own entries are
found).

Built in: ``mocap``, the simulated or real FrankMocap output of each view (``k<view>.mocap.ply`` when
present, else ``k<view>.mocap.json`` posed with the body model): human only, the paper's Table 2 baseline.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave import BehaveFormatError, BehaveRoot, FrameRef, ViewCalibration, read_mesh, read_mocap
from chore_eval.behave.demo_layout import DEMO_KINECT, DemoImage, PhotoSet
from chore_eval.behave.layout import shared_root
from chore_eval.behave.predictions import (
    PersonPrediction,
    Prediction,
    PredictionMissingError,
    prediction_paths,
    read_prediction,
    write_prediction,
)
from chore_eval.behave.templates import TemplateLibrary
from chore_eval.common.atomic import write_json_atomic
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.common.plugins import group_entry_points
from chore_eval.common.provenance import changed_settings, describe_changes, json_ready, write_provenance
from chore_eval.common.rng import keyed_rng
from chore_eval.render.silhouette import LOW_OVERLAP_IOU
from chore_eval.synth.templates import PROCEDURAL_TEMPLATES

__all__ = [
    "METHOD_GROUP", "METHODS", "BodyModelOptions", "MethodSpec", "RunContext", "RunMismatchError",
    "RunOptions", "RunResult", "add_body_model_arguments", "available_methods", "existing_prediction",
    "run_method", "run_mocap", "run_settings",
]

#: The entry-point group methods are registered in.
METHOD_GROUP = "chore_eval.methods"
SPLITS = ("test", "train", "all")


@dataclass(frozen=True)
class RunOptions:
    """What ``chore-eval run`` was asked to do, besides the method's own options: method ``method`` on
    the views ``kinect`` of the ``split`` sequences ("test", "train" or "all") of ``gt_root``, or on the
    ``photos`` (CHORE's demo layout, view 1; then ``gt_root`` is None and ``split`` unused), writing under
    ``output``; ``seed`` seeds every view's generator; ``execution`` how views are spread;
    ``overwrite`` redo every view of an ``output`` that holds another run's predictions (by default
    that is refused, and an output made with the same settings is resumed)."""

    method: str
    gt_root: Path | None
    output: Path
    split: str = "test"
    kinect: int = 1
    seed: int = 0
    execution: ExecutionOptions = field(default_factory=ExecutionOptions)
    photos: PhotoSet | None = None
    overwrite: bool = False

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"unknown split {self.split!r}; expected one of {', '.join(SPLITS)}")
        if (self.gt_root is None) == (self.photos is None):
            raise ValueError("a run reads either a BEHAVE-format dataset or photos (--images), not both")
        if self.photos is not None and self.kinect != DEMO_KINECT:
            raise ValueError(f"photos in CHORE's demo layout are view {DEMO_KINECT} (k{DEMO_KINECT}.*), "
                             f"not view {self.kinect}")


@dataclass
class RunContext:
    """What a method may use besides the frame: where templates come from (``root.template(name)``: the
    dataset, or for photos their :class:`~chore_eval.behave.templates.TemplateLibrary`), the view's
    calibration (for photos a colour camera only), the method's typed options
    (``MethodSpec.make_options(args)``, None when it has none), the folder the predictions go to (for
    :func:`existing_prediction`) and a generator seeded for this frame and view.

    A method that reads its view through ``frame.view_file``, :func:`chore_eval.behave.views.read_view_inputs`
    and ``root.template`` runs on photos unchanged: a photo is a frame whose files are CHORE's demo files
    (:meth:`chore_eval.behave.demo_layout.DemoImage.frame`)."""

    root: BehaveRoot | TemplateLibrary
    calibration: ViewCalibration
    options: Any
    rng: np.random.Generator
    output: Path | None = None


@dataclass(frozen=True)
class MethodSpec:
    """A registered method: its per-view function, a one-line help, optional extra CLI options and the
    function that turns the parsed options into the method's typed options record. ``preflight(options)``
    reads the files every view needs (a checkpoint, a table, a prior) once, before the first view, and
    raises ValueError naming the file that cannot be read: the run ends there, not view by view."""

    run: Callable[[FrameRef, int, RunContext], Prediction]
    help: str = ""
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None
    make_options: Callable[[argparse.Namespace], Any] | None = None
    preflight: Callable[[Any], None] | None = None


def existing_prediction(output: Path | None, frame: FrameRef, kinect: int) -> Prediction | None:
    """The prediction already written for this view under ``output`` (a resumed run), or None when
    there is none, only part of its files, or an unreadable leftover (then it is recomputed)."""
    if output is None:
        return None
    paths = prediction_paths(output, frame.sequence, frame, kinect)
    if not all(path.is_file() for path in paths.values()):
        return None
    try:
        return read_prediction(output, frame.sequence, frame, kinect)
    except (PredictionMissingError, BehaveFormatError, ValueError):
        return None


# ---- the built-in FrankMocap method ------------------------------------------------------------------

@dataclass(frozen=True)
class BodyModelOptions:
    """Which body model poses parameters: ``body_model`` "free" | "smplh" | "smpl", with the user's
    model files in ``model_dir`` (None: ``$CHORE_BODY_MODELS``) and CHORE's per-vertex part file
    ``part_labels`` (None: the skinning-based parts)."""

    body_model: str = "free"
    model_dir: str | None = None
    part_labels: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BodyModelOptions:
        """The options of :func:`add_body_model_arguments`. A ``--part-labels`` file is resolved and
        checked against the body model here, once, before any view (its error names the file)."""
        options = cls(body_model=args.body_model, model_dir=args.model_dir)
        if not args.part_labels:
            return options
        from chore_eval.body import load_body_model

        options = dataclasses.replace(options, part_labels=str(Path(args.part_labels).expanduser().resolve()))
        gender = "neutral" if options.body_model == "free" else "male"  # official SMPL-H: no neutral
        load_body_model(options.body_model, gender, options.model_dir, part_labels=options.part_labels)
        return options

    def load(self, gender: str):
        """The shared body model (:func:`chore_eval.body.shared_body_model`) for ``gender``."""
        from chore_eval.body import shared_body_model

        return shared_body_model(self.body_model, gender, self.model_dir, self.part_labels)


def add_body_model_arguments(parser: argparse.ArgumentParser) -> None:
    """``--body-model`` and ``--model-dir`` (:class:`BodyModelOptions`), shared by the methods."""
    parser.add_argument("--body-model", choices=("free", "smplh", "smpl"), default="free",
                        help="body model that poses mocap.json when a view has no mocap.ply (default: free)")
    parser.add_argument("--model-dir", default=None,
                        help="folder with the user's SMPL/SMPL-H model files (for --body-model smpl/smplh)")
    parser.add_argument("--part-labels", default=None, metavar="FILE",
                        help="CHORE's per-vertex part file (smpl_parts_dense.pkl; yours, not shipped) for "
                             "methods that use body parts (phosa's part interaction, the CHORE fitter) "
                             "with a 6890-vertex --body-model smplh/smpl (default: the skinning-based parts)")


def run_mocap(frame: FrameRef, kinect: int, context: RunContext) -> Prediction:
    """The view's FrankMocap estimate as a human-only prediction.

    The mesh is ``k<view>.mocap.ply`` when present; otherwise the SMPL pose (72) and betas (10) of
    ``k<view>.mocap.json`` are posed with the body model of ``context.options``
    (:class:`BodyModelOptions`; translation zero: a regressor gives no metric depth, and Procrustes
    takes care of the placement).
    """
    json_path = frame.view_file("mocap_json", kinect)
    ply_path = frame.view_file("mocap_ply", kinect)
    params: dict[str, Any] = {}
    if json_path.is_file():
        mocap = read_mocap(json_path)
        params = {"pose": mocap["pose"], "betas": mocap["betas"], "trans": np.zeros(3)}
    if ply_path.is_file():
        vertices, faces = read_mesh(ply_path)
    elif params:
        model = context.options.load(frame.sequence.gender)
        vertices = model.pose_arrays(params["pose"], params["betas"], params["trans"]).vertices
        faces = model.faces
    else:
        raise BehaveFormatError(json_path, "missing", "no FrankMocap output (mocap.json or mocap.ply)")
    return Prediction(person=PersonPrediction(**params, vertices=vertices, faces=faces))


#: The built-in methods (``mocap``); the others come from the ``chore_eval.methods`` entry points.
METHODS: dict[str, MethodSpec] = {
    "mocap": MethodSpec(run=run_mocap, help="FrankMocap human only (the paper's Table 2 baseline)",
                        add_arguments=add_body_model_arguments, make_options=BodyModelOptions.from_args),
}


@functools.cache
def available_methods() -> dict[str, MethodSpec]:
    """Name → spec of the built-in methods (:data:`METHODS`) and of every entry point in
    :data:`METHOD_GROUP`, in that order (cached per process). An entry that fails to load, or names
    neither a :class:`MethodSpec` nor a function, is left out with a warning on stderr."""
    methods = dict(METHODS)
    for ep in group_entry_points(METHOD_GROUP):
        if ep.name in methods:
            continue
        try:
            spec = ep.load()
        except Exception as exc:  # a broken plugin must not take the other methods down
            print(f"chore-eval: warning: method {ep.name!r} ({ep.value}) failed to load: "
                  f"{type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        if not isinstance(spec, MethodSpec):
            if not callable(spec):
                print(f"chore-eval: warning: method {ep.name!r} ({ep.value}) is neither a MethodSpec nor "
                      "a function", file=sys.stderr)
                continue
            spec = MethodSpec(run=spec)
        methods[ep.name] = spec
    return methods


# ---- running a method over a dataset -------------------------------------------------------------------

@dataclass
class RunResult:
    """Counts, the views that could not be predicted (with the reason), how many predicted objects had
    their mask overlap measured, the views whose object misses its mask (:data:`LOW_OVERLAP_IOU`), and
    the views whose fit the method's overlap rescue fitted again (``chore_eval.fitting.rescue``:
    sequence, frame, IoU before and after, which fit was kept, whether it is the rescued one)."""

    written: int = 0
    failures: list[dict[str, str]] = field(default_factory=list)
    overlap_measured: int = 0
    low_overlap: list[dict[str, Any]] = field(default_factory=list)
    rescues: list[dict[str, Any]] = field(default_factory=list)

    @property
    def rescued(self) -> int:
        """Views whose rescued fit was kept."""
        return sum(1 for r in self.rescues if r["rescued"])


#: The fields of a method's rescue record that ``run.json`` lists per rescued view.
RESCUE_SUMMARY = ("iou_before", "iou_after", "kept", "rescued")
#: The per-view record of the overlap, beside the view's prediction files: ``k<view>.<OVERLAP_RECORD>``.
OVERLAP_RECORD = "overlap.json"


#: A run's record in its output folder: its settings (what a resumed run must match), and at the end the
#: counts and failures.
RUN_RECORD = "run.json"
#: Option names that say how to resume, not what to compute: left out of a run's settings.
RESUME_FLAGS = ("overwrite",)
_ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")


class RunMismatchError(ValueError):
    """An output folder holds predictions of another run (other method, dataset, view, seed or options)."""


def _without_resume_flags(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_resume_flags(v) for k, v in value.items() if k not in RESUME_FLAGS}
    return value


def _flat(record: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one level of dotted keys ("method_options.joint.steps")."""
    out: dict[str, Any] = {}
    for key, value in record.items():
        if isinstance(value, dict) and value:
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def run_settings(run: RunOptions, method_options: Any = None) -> dict[str, Any]:
    """What the predictions of a run depend on (JSON-ready): method, dataset or photos, view, seed and
    the method's options; not the split (a resumed run may cover more sequences), the execution, or
    whether views are recomputed."""
    run = _absolute(run)
    source = {"gt_root": str(run.gt_root)} if run.photos is None else {"photos": json_ready(run.photos)}
    return {"method": run.method, **source, "kinect": run.kinect, "seed": run.seed,
            "method_options": _without_resume_flags(json_ready(method_options))}


def _has_predictions(output: Path) -> bool:
    """Whether ``output`` holds prediction files (``<seq>/<frame>/k*.person.pkl`` or, for photos,
    ``<photo>/k*.person.pkl``)."""
    return output.is_dir() and any(True for pattern in ("*/*/k*.person.pkl", "*/k*.person.pkl")
                                   for _ in output.glob(pattern))


def check_resumable(run: RunOptions, settings: dict[str, Any]) -> None:
    """Refuse (RunMismatchError) an ``run.output`` that holds predictions or a run record made with
    other ``settings``, unless ``run.overwrite``; the same settings resume."""
    output = Path(run.output)
    if run.overwrite:
        return
    record_path = output / RUN_RECORD
    if not record_path.is_file():
        if _has_predictions(output):
            raise RunMismatchError(f"{output} holds predictions without a {RUN_RECORD} (of an unknown "
                                   "run): pass --overwrite to redo every view, or use another -o")
        return
    try:
        record = json.loads(record_path.read_text(encoding="utf-8"))
        previous = record.get("settings") or {k: record[k] for k in ("method", "kinect") if k in record}
    except (OSError, ValueError, AttributeError):
        raise RunMismatchError(f"{record_path}: unreadable; pass --overwrite to redo every view, or use "
                               "another -o") from None
    before, now = _flat(previous), _flat(settings if "settings" in record else
                                         {k: settings[k] for k in previous if k in settings})
    changed = changed_settings(before, now)
    if changed:
        raise RunMismatchError(f"{output} holds predictions of another run "
                               f"({describe_changes(before, now, changed)}): pass --overwrite to redo "
                               "every view, or use another -o")


def _run_record(run: RunOptions, settings: dict[str, Any], result: RunResult | None) -> dict[str, Any]:
    """``run.json``: method, dataset (or photos), view, the settings, and once finished the counts."""
    if run.photos is None:
        record = {"method": run.method, "gt_root": str(run.gt_root), "split": run.split, "kinect": run.kinect}
    else:
        record = {"method": run.method, **json_ready(run.photos), "kinect": run.kinect}
        record["object"] = record.pop("category")
    if result is None:
        return {**record, "finished": False, "settings": settings}
    return {**record, "written": result.written, "failures": result.failures,
            "object_overlap": {"threshold": LOW_OVERLAP_IOU, "measured": result.overlap_measured,
                               "low": result.low_overlap, "rescues": result.rescues,
                               "rescued": result.rescued},
            "settings": settings}


def plain_reason(exc: BaseException, where: Path | None = None) -> str:
    """One line for a failed view: the file and problem of a BehaveFormatError (relative to ``where``),
    else "Type: message", without terminal colour codes and on one line."""
    reason = exc.reason(where) if isinstance(exc, BehaveFormatError) else f"{type(exc).__name__}: {exc}"
    return " ".join(_ANSI.sub("", reason).split())


@functools.lru_cache(maxsize=4)
def _templates(folder: Path | None) -> TemplateLibrary:
    return TemplateLibrary(folder, builtin=PROCEDURAL_TEMPLATES)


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
        return frame, ViewCalibration.color_only(camera.K, camera.size), _templates(run.photos.templates)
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
    folder = prediction_paths(run.output, frame.sequence, frame, run.kinect)["person_pkl"].parent
    record_path = folder / f"k{run.kinect}.{OVERLAP_RECORD}"
    rescue = prediction.rescue if not prediction.source else _previous_rescue(record_path, run.method)
    try:
        overlap = _overlap(frame, run.kinect, calibration, root, prediction)
    except (BehaveFormatError, ValueError, OSError) as exc:  # the prediction stands; say why it is unmeasured
        overlap = {"object_mask_iou": None, "error": plain_reason(exc)}
    if overlap is None:
        record_path.unlink(missing_ok=True)
        return {"overlap": None, "rescue": None}
    if rescue is not None:
        overlap["rescue"] = rescue
    write_json_atomic(record_path, {"method": run.method, **overlap})
    return {"overlap": overlap, "rescue": rescue}


def _previous_rescue(record_path: Path, method: str) -> dict[str, Any] | None:
    """The rescue record a resumed view's overlap record holds (the view is read back, not fitted again:
    its rescue is the one that made it), None without one."""
    try:
        record = json.loads(record_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("method") != method:
        return None
    rescue = record.get("rescue")
    return rescue if isinstance(rescue, dict) else None


def _absolute(run: RunOptions) -> RunOptions:
    """``run`` with absolute paths: the views may run in workers on other machines, in other folders."""
    def resolve(path: Path | None) -> Path | None:
        return None if path is None else Path(path).expanduser().resolve()

    photos = run.photos if run.photos is None else dataclasses.replace(
        run.photos, images=resolve(run.photos.images), templates=resolve(run.photos.templates))
    return dataclasses.replace(run, gt_root=resolve(run.gt_root), output=resolve(run.output), photos=photos)


def _tasks(run: RunOptions) -> tuple[list[_ViewTask], Path]:
    """The views of a run and the folder failure reasons are shown relative to."""
    if run.photos is not None:
        images = run.photos.image_folders()
        _templates(run.photos.templates).template(run.photos.category)  # an unknown category stops here
        return [_ViewTask("", image.name, str(image.path)) for image in images], Path(run.photos.images)
    root = BehaveRoot(run.gt_root)
    if run.split != "all" and not root.split():
        raise ValueError(f"{root.path}: no split.json, so no '{run.split}' split; use --split all")
    return ([_ViewTask(seq.name, frame.name)
             for seq in root.sequences() if (run.split == "all" or seq.split == run.split)
             and run.kinect in seq.kinects for frame in seq.frames()], root.path)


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
    run = _absolute(run)
    settings = run_settings(run, method_options)
    check_resumable(run, settings)
    if methods[run.method].preflight is not None:
        methods[run.method].preflight(method_options)
    tasks, where = _tasks(run)
    write_json_atomic(run.output / RUN_RECORD, _run_record(run, settings, None))
    result = RunResult()
    # The method's options may be large (a fitter's): they go to each worker once, not with every view.
    for index, outcome in run.execution.map(_run_task, tasks, shared=(run, method_options),
                                            desc=f"running {run.method}", unit="view"):
        if isinstance(outcome, Exception):
            task = tasks[index]
            result.failures.append({"sequence": task.sequence, "frame": task.frame, "kinect": str(run.kinect),
                                    "reason": plain_reason(outcome, where)})
        else:
            result.written += 1
            overlap, rescue = outcome["overlap"], outcome["rescue"]
            if rescue is not None and rescue.get("ran"):
                task = tasks[index]
                result.rescues.append({"sequence": task.sequence, "frame": task.frame,
                                       **{k: rescue.get(k) for k in RESCUE_SUMMARY}})
            if overlap is not None and overlap.get("object_mask_iou") is not None:
                result.overlap_measured += 1
                if overlap["low"]:
                    task = tasks[index]
                    result.low_overlap.append({"sequence": task.sequence, "frame": task.frame,
                                               "object_mask_iou": overlap["object_mask_iou"],
                                               "centre_offset_px": overlap["centre_offset_px"]})
    result.failures.sort(key=lambda f: (f["sequence"], f["frame"]))
    result.low_overlap.sort(key=lambda f: (f["sequence"], f["frame"]))
    result.rescues.sort(key=lambda f: (f["sequence"], f["frame"]))
    write_json_atomic(run.output / RUN_RECORD, _run_record(run, settings, result))
    write_provenance(run.output, json_ready({"run": run, "method_options": method_options}),
                     {"method": run.seed})
    return result
