"""``chore-eval render``: pictures and glTF scenes of every view of a prediction folder.

Per view (next to each other in ``OUT/<same folder as in PRED_ROOT>/``)::

    k<v>.overlay.png      the prediction over the input image (human and object, contact points)
    k<v>.side.png         the prediction turned 90° about the vertical axis (see :mod:`.pictures`)
    k<v>.gt_overlay.png   with --gt: the ground truth in the same views
    k<v>.gt_side.png
    k<v>.panel.png        the pictures above side by side, labelled
    k<v>.scene.glb        human, object, contacts (and the GT) as named glTF nodes (see :mod:`.gltf`)

Where the input image and camera come from: a run on photos (``run.json`` names ``images``) keeps each
image's camera in ``k1.camera.json`` beside its prediction; a run on a BEHAVE-format dataset reads the
view's colour image and calibration from the dataset (``--gt``, else the ``gt_root`` of ``run.json``).
A prediction whose body is not in front of the camera (the ``mocap`` method's unplaced mesh) gets no
overlay, and says so in ``render.json``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave import BehaveFormatError, read_color
from chore_eval.behave.demo_layout import DemoImage, NotDemoLayoutError, find_demo_images
from chore_eval.behave.groundtruth import load_ground_truth
from chore_eval.behave.layout import shared_root
from chore_eval.behave.predictions import Prediction, PredictionMissingError, read_prediction, read_run_record
from chore_eval.behave.templates import ObjectTemplate
from chore_eval.behave.writer import encode_image
from chore_eval.common.atomic import write_bytes_atomic, write_json_atomic
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.common.provenance import provenance_record, write_provenance
from chore_eval.common.rng import keyed_rng
from chore_eval.metrics import Reconstruction
from chore_eval.render.colors import GT_PALETTE, RGB, method_color, method_palette
from chore_eval.render.gltf import reconstruction_meshes, write_scene_glb
from chore_eval.render.pictures import (
    contact_points,
    grid,
    label_tile,
    overlay_picture,
    resize_view,
    side_camera,
    side_picture,
)
from chore_eval.synth.procedural import photo_templates

#: Longer side of the pictures (pixels); larger inputs are shrunk, smaller ones kept.
DEFAULT_MAX_SIDE = 1024
#: The body is "in front of the camera" when its median depth exceeds this (metres).
MIN_BODY_DEPTH = 0.1
_VIEW_FILE = re.compile(r"^k(\d+)\.person\.(pkl|ply)$")


class RenderInputError(ValueError):
    """The prediction folder's inputs cannot be found (no run.json and no --gt, a missing camera)."""


@dataclass(frozen=True)
class ViewPictures:
    """What to draw for one view: the input ``image`` (H, W, 3) uint8 and its intrinsics ``K``, the
    prediction and (optionally) the GT meshes in that camera frame, the prediction's colour."""

    image: np.ndarray
    K: np.ndarray
    prediction: Reconstruction
    color: RGB
    gt: Reconstruction | None = None
    title: str = "prediction"


#: JPEG quality of report galleries (photos in PNG are ~6x larger).
GALLERY_JPEG_QUALITY = 90


def in_front(recon: Reconstruction) -> bool:
    """Whether the body lies in front of the camera (median depth above :data:`MIN_BODY_DEPTH`)."""
    return bool(np.median(recon.body_vertices[:, 2]) > MIN_BODY_DEPTH)


def view_pictures(view: ViewPictures, rng: np.random.Generator, max_side: int | None = DEFAULT_MAX_SIDE
                  ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], list[str]]:
    """(pictures by name, contact points by reconstruction, notes) of one view; pictures are uint8 RGB:
    ``overlay`` (not for a body behind the camera plane), ``side`` (and ``gt_overlay``, ``gt_side`` with
    a GT) and the labelled ``panel``."""
    image, K = resize_view(view.image, view.K, max_side)
    size = (image.shape[1], image.shape[0])
    recons = {"prediction": view.prediction} | ({"gt": view.gt} if view.gt is not None else {})
    palettes = {"prediction": method_palette(view.color), "gt": GT_PALETTE}
    contacts = {name: contact_points(r, rng) for name, r in recons.items()}
    camera = side_camera(view.prediction, K, size, framed=[view.gt] if view.gt is not None else [])
    pictures: dict[str, np.ndarray] = {}
    notes = []
    tiles = []
    for name, recon in recons.items():
        prefix = "" if name == "prediction" else "gt_"
        label = view.title if name == "prediction" else "ground truth"
        if in_front(recon):
            pictures[prefix + "overlay"] = overlay_picture(image, K, recon, palettes[name], contacts[name])
            tiles.append(label_tile(pictures[prefix + "overlay"], label))
        else:
            notes.append(f"{name}: the body is not in front of the camera (median depth "
                         f"{np.median(recon.body_vertices[:, 2]):.2f} m), no overlay")
            tiles.append(label_tile(image, f"{label}: not placed in the camera"))
        pictures[prefix + "side"] = side_picture(recon, camera, size, palettes[name], contacts[name])
        tiles.append(label_tile(pictures[prefix + "side"], f"{label}, side view"))
    order = [0, 1] if view.gt is None else [0, 2, 1, 3]  # with a GT: predictions left, GT right
    pictures["panel"] = grid([tiles[i] for i in order], 2)
    return pictures, contacts, notes


def write_view_pictures(folder: str | Path, kinect: int, view: ViewPictures, rng: np.random.Generator,
                        max_side: int | None = DEFAULT_MAX_SIDE,
                        glb: bool = True) -> tuple[list[Path], list[str]]:
    """Write the pictures (and ``k<v>.scene.glb``) of one view into ``folder``; returns (files, notes)."""
    folder = Path(folder)
    pictures, contacts, notes = view_pictures(view, rng, max_side)
    written = []
    for name, picture in pictures.items():
        path = folder / f"k{kinect}.{name}.png"
        write_bytes_atomic(path, encode_image(picture, ".png"))
        written.append(path)
    if glb:
        meshes = reconstruction_meshes("prediction", view.prediction, method_palette(view.color),
                                       contacts["prediction"])
        if view.gt is not None:
            meshes += reconstruction_meshes("gt", view.gt, GT_PALETTE, contacts["gt"])
        written.append(write_scene_glb(folder / f"k{kinect}.scene.glb", meshes))
    return written, notes


def prediction_meshes(pred: Prediction, template: ObjectTemplate | None) -> Reconstruction:
    """The meshes of a prediction read from its folder: the ``.ply`` files, or the object posed from its
    ``.pkl`` with ``template`` (v' = scale·R·(v − mean) + t). ValueError when the body has no mesh."""
    person = pred.person
    if person.vertices is None or person.faces is None:
        raise ValueError("the person prediction has no mesh (.ply); only .ply predictions are rendered")
    recon = Reconstruction(body_vertices=person.vertices, body_faces=person.faces)
    if pred.obj is not None:
        recon.object_vertices, recon.object_faces = pred.obj.mesh(template)
    return recon


# ---- prediction folders ---------------------------------------------------------------------------

def find_prediction_views(pred_root: str | Path) -> list[tuple[str, int]]:
    """(folder relative to ``pred_root``, view id) of every view with a person file, sorted."""
    pred_root = Path(pred_root)
    views = set()
    for path in pred_root.rglob("k*.person.*"):
        match = _VIEW_FILE.match(path.name)
        if match and path.is_file():
            views.add((path.parent.relative_to(pred_root).as_posix(), int(match.group(1))))
    return sorted(views)


@dataclass(frozen=True)
class RenderTask:
    """One view to draw (picklable): where its prediction is, where its input image and camera come from."""

    rel: str
    kinect: int
    pred_root: str
    out_root: str
    method: str
    seed: int
    max_side: int | None
    image_dir: str | None = None  # a run on photos: the photo's folder (CHORE's demo layout)
    templates: str | None = None
    category: str | None = None
    data_root: str | None = None  # a run on a BEHAVE tree: rel is <sequence>/<frame>
    gt: bool = False
    color: RGB | None = None  # default: the method's own colour
    title: str = ""  # default: the method's name

    @property
    def key(self) -> str:
        """``<rel>/k<view>``: the view's name (and its contact-sampling stream)."""
        return f"{self.rel}/k{self.kinect}"


ViewSource = tuple[np.ndarray, np.ndarray, ObjectTemplate | None, Reconstruction | None]


def _behave_view(task: RenderTask) -> ViewSource:
    """(image, K, template, GT or None) of a view of a BEHAVE-format dataset."""
    root = shared_root(task.data_root)
    sequence, frame_name = task.rel.split("/")
    seq = root.sequence(sequence)
    frame = seq.frame(frame_name)
    image = read_color(frame.view_file("color", task.kinect))
    K = root.calibration(seq, task.kinect).color_K_for((image.shape[1], image.shape[0]))
    gt = None
    if task.gt:
        gt = load_ground_truth(root, sequence, frame_name, task.kinect, joints=False).recon
    try:
        template = root.template(seq.object)
    except BehaveFormatError:
        template = None
    return image, K, template, gt


def _image_view(task: RenderTask) -> ViewSource:
    """(image, K, template, None) of a photo: the camera is the one the run wrote beside the prediction."""
    image_dir = Path(task.image_dir)
    image = read_color(DemoImage(task.rel, image_dir).file("color"))
    camera_path = Path(task.pred_root) / task.rel / f"k{task.kinect}.camera.json"
    try:
        K = np.asarray(json.loads(camera_path.read_text(encoding="utf-8"))["K"], dtype=np.float64)
        K = K.reshape(3, 3)
    except FileNotFoundError:
        raise BehaveFormatError(camera_path, "missing", "runs on photos write each image's camera") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BehaveFormatError(camera_path, "unreadable", str(exc)) from None
    template = None
    if task.category:
        try:
            template = photo_templates(task.templates).template(task.category)
        except (ValueError, OSError):
            template = None
    return image, K, template, None


def load_view(task: RenderTask) -> tuple[ViewPictures, np.random.Generator]:
    """The view's inputs, prediction (and GT) ready to draw, and its contact-sampling generator."""
    image, K, template, gt = (_image_view if task.image_dir else _behave_view)(task)
    # A run on photos writes PRED_ROOT/<image>/ (its sequence has an empty name), a BEHAVE run
    # PRED_ROOT/<sequence>/<frame>/.
    sequence, frame = task.rel.split("/") if "/" in task.rel else ("", task.rel)
    pred = read_prediction(task.pred_root, sequence, frame, task.kinect)
    recon = prediction_meshes(pred, template)
    rng = keyed_rng(task.seed, task.key)
    color = method_color(task.method) if task.color is None else task.color
    return ViewPictures(image=image, K=K, prediction=recon, color=color, gt=gt,
                        title=task.title or task.method), rng


def render_task(task: RenderTask) -> dict[str, Any]:
    """Draw one view into ``out_root/rel`` (runs in a worker): returns {"view", "files", "notes"}."""
    view, rng = load_view(task)
    files, notes = write_view_pictures(Path(task.out_root) / task.rel, task.kinect, view, rng, task.max_side)
    return {"view": task.key, "files": [str(Path(f).relative_to(task.out_root)) for f in files],
            "notes": notes}


def panel_task(args: tuple[RenderTask, str]) -> str:
    """Write only the labelled panel of a view to the path ``args[1]`` as JPEG (report galleries)."""
    task, path = args
    view, rng = load_view(task)
    pictures, _, _ = view_pictures(view, rng, task.max_side)
    write_bytes_atomic(path, encode_image(pictures["panel"], ".jpg", GALLERY_JPEG_QUALITY))
    return path


@dataclass
class RenderResult:
    """Views drawn (with their files and notes) and the views that failed (with the reason)."""

    rendered: list[dict[str, Any]] = field(default_factory=list)
    failures: list[dict[str, str]] = field(default_factory=list)


def render_tasks(pred_root: str | Path, out_root: str | Path, gt_root: str | Path | None = None,
                 seed: int = 0, max_side: int | None = DEFAULT_MAX_SIDE,
                 views: list[tuple[str, int]] | None = None) -> list[RenderTask]:
    """The views of ``pred_root`` to draw into ``out_root`` (all of them unless ``views`` is given).

    RenderInputError when the input images cannot be found: a BEHAVE-layout prediction folder needs
    ``--gt`` or a ``run.json`` naming its dataset.
    """
    pred_root = Path(pred_root).resolve()
    if not pred_root.is_dir():
        raise RenderInputError(f"{pred_root}: not a folder of predictions")
    record = read_run_record(pred_root) or {}
    method = str(record.get("method") or pred_root.name)
    views = find_prediction_views(pred_root) if views is None else views
    common = dict(pred_root=str(pred_root), out_root=str(Path(out_root).resolve()), method=method, seed=seed,
                  max_side=max_side)
    if record.get("images"):
        if gt_root is not None:
            raise RenderInputError(f"{pred_root}: a run on photos has no ground truth to show (--gt)")
        try:
            folders = {image.name: str(image.path) for image in find_demo_images(record["images"])}
        except NotDemoLayoutError as exc:
            raise RenderInputError(f"{pred_root}/run.json: {exc}") from None
        return [RenderTask(rel, k, image_dir=folders.get(rel, str(Path(record["images"]) / rel)),
                           templates=record.get("templates"),
                           category=record.get("object"), **common) for rel, k in views]
    data_root = gt_root if gt_root is not None else record.get("gt_root")
    if not data_root:
        raise RenderInputError(f"{pred_root}: no run.json naming the dataset of these predictions; "
                               "pass --gt BEHAVE_ROOT")
    data_root = str(shared_root(str(Path(data_root).resolve())).path)
    return [RenderTask(rel, k, data_root=data_root, gt=gt_root is not None, **common)
            for rel, k in views if rel.count("/") == 1]


def render_predictions(tasks: list[RenderTask],
                       execution: ExecutionOptions = ExecutionOptions(),  # noqa: B008 (frozen dataclass)
                       progress: bool | None = None) -> RenderResult:
    """Draw ``tasks`` as ``execution`` says; a view that fails is recorded and the others go on."""
    result = RenderResult()
    for index, outcome in execution.map(render_task, tasks, desc="rendering", unit="view",
                                        disable_progress=progress is False):
        task = tasks[index]
        if isinstance(outcome, Exception):
            where = task.data_root or task.pred_root
            reason = outcome.reason(where) if isinstance(outcome, BehaveFormatError) else \
                (str(outcome) if isinstance(outcome, (ValueError, PredictionMissingError)) else
                 f"{type(outcome).__name__}: {outcome}")
            result.failures.append({"view": task.key, "reason": reason})
        else:
            result.rendered.append(outcome)
    result.rendered.sort(key=lambda r: r["view"])
    result.failures.sort(key=lambda r: r["view"])
    return result


def render_folder(pred_root: str | Path, out_root: str | Path, gt_root: str | Path | None = None,
                  seed: int = 0, max_side: int | None = DEFAULT_MAX_SIDE,
                  execution: ExecutionOptions = ExecutionOptions(),  # noqa: B008 (frozen dataclass)
                  progress: bool | None = None) -> RenderResult:
    """``chore-eval render``: draw every view of ``pred_root`` into ``out_root`` and write ``render.json``
    (views drawn with their files and notes, failures, the provenance record) and, unless ``out_root`` is
    ``pred_root`` (whose ``provenance.json`` is the run's), ``provenance.json``."""
    tasks = render_tasks(pred_root, out_root, gt_root=gt_root, seed=seed, max_side=max_side)
    if not tasks:
        raise RenderInputError(f"{pred_root}: no predictions found (k<view>.person.pkl/.ply)")
    result = render_predictions(tasks, execution=execution, progress=progress)
    out = Path(out_root)
    config = {"pred_root": str(Path(pred_root).resolve()),
              "gt_root": None if gt_root is None else str(Path(gt_root).resolve()), "max_side": max_side}
    provenance = provenance_record(config, {"contacts": seed})
    write_json_atomic(out / "render.json", {**config, "rendered": result.rendered,
                                            "failures": result.failures, "provenance": provenance})
    if out.resolve() != Path(pred_root).resolve():  # drawn beside the predictions: theirs stays
        write_provenance(out, config, {"contacts": seed})
    return result
