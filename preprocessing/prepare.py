"""One item (frame × view) of chore-prep: read the BEHAVE files, compute every variant, write the npz.

This module is the I/O boundary around the pure computation of :mod:`preprocessing.targets`,
:mod:`chore_eval.model.crop` and :mod:`chore_eval.model.variants`. :func:`prepare_item` is what the process
pool runs; it never raises for a bad item but returns manifest rows saying what happened.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave import BehaveFormatError, BehaveRoot, read_color
from chore_eval.behave.groundtruth import load_view_ground_truth
from chore_eval.behave.layout import shared_root
from chore_eval.behave.views import check_calibrated_size, check_mask_size
from chore_eval.common.provenance import file_sha256
from chore_eval.common.rng import keyed_rng
from chore_eval.model.crop import CROP_SIDE_AT_2048, network_input, training_crop
from chore_eval.model.items import (
    ITEM_FORMAT_VERSION,
    ItemFormatError,
    ItemVersionError,
    item_path,
    load_item,
    write_item,
)
from chore_eval.model.variants import (
    DEFAULT_SCALE_RANGE,
    DEFAULT_Z0,
    VARIANTS,
    depth_aware_scale,
    scale_skip_reason,
)
from preprocessing.manifest import ManifestEntry
from preprocessing.targets import QuerySettings, ViewGeometry, variant_targets

#: GT meshes and the fits' poses must agree to this (metres), else the item fails.
FIT_TOLERANCE = 0.02
KEPT_REASON = "kept valid existing file"
#: Reason of a done row whose existing file had another item format: prefix + "<old> file as format <new>".
RECOMPUTED_PREFIX = "recomputed item format "


def file_digest(path: str | Path) -> str:
    """``sha256:<hex>`` of a file's bytes (what a resumed run must have used), or why it is unreadable."""
    try:
        return "sha256:" + file_sha256(path)
    except OSError as exc:
        return f"unreadable {path} ({exc.strerror})"


@dataclass(frozen=True)
class PrepConfig:
    """Everything that decides the content of an item file (and so must match on resume)."""

    variants: tuple[str, ...] = VARIANTS
    z0: float = DEFAULT_Z0
    queries: QuerySettings = field(default_factory=QuerySettings)
    resolution: int = 512
    seed: int = 0
    scale_range: tuple[float, float] = DEFAULT_SCALE_RANGE
    crop_side_at_2048: float = CROP_SIDE_AT_2048
    part_labels: str | None = None  # CHORE's part file for SMPL-topology bodies (None: skinning weights)

    def content_settings(self) -> dict[str, Any]:
        """JSON-ready settings that an existing item must have been made with to be kept on resume."""
        q = self.queries
        return {
            "z0": self.z0,
            "points": list(q.counts),
            "sigmas": list(q.sigmas),
            "box": [list(b) for b in q.box],
            "uniform_fraction": q.uniform_fraction,
            "resolution": self.resolution,
            "seed": self.seed,
            "scale_range": list(self.scale_range),
            "crop_side_at_2048": self.crop_side_at_2048,
            "part_labels": None if self.part_labels is None else file_digest(self.part_labels),
        }


@dataclass(frozen=True)
class ItemTask:
    """One (sequence, frame, view) to prepare into ``out`` (picklable, sent to a worker)."""

    root: str
    out: str
    sequence: str
    frame: str
    kinect: int
    config: PrepConfig
    overwrite: bool = False

    @property
    def item(self) -> str:
        return f"{self.sequence}/{self.frame}/k{self.kinect}"


@dataclass
class ViewInputs:
    """What one item needs from disk: view-frame geometry and the (H, W) images (original pixels)."""

    geometry: ViewGeometry
    rgb: np.ndarray
    person_mask: np.ndarray
    object_mask: np.ndarray
    K: np.ndarray


def load_view_inputs(
    root: BehaveRoot, sequence: str, frame: str, kinect: int, part_labels: str | None = None
) -> ViewInputs:
    """Read one item's GT (:func:`chore_eval.behave.groundtruth.load_view_ground_truth`: fits, meshes and
    masks in the view frame), its colour image and intrinsics, and check that they agree. Body parts
    come from the body model's skinning weights, or from the ``part_labels`` file.

    Raises :class:`BehaveFormatError` or ValueError with a message naming the file and the problem.
    """
    gt = load_view_ground_truth(root, sequence, frame, kinect, body="required", check_mesh=True,
                                require_object=True, masks=True, part_labels=part_labels)
    ref = root.sequence(sequence).frame(frame)
    person_pkl, person_ply = ref.person_fit_paths()
    if gt.body_fit_gap > FIT_TOLERANCE:
        raise ValueError(
            f"{person_ply}: differs from {person_pkl.name} posed by the body model by up to "
            f"{gt.body_fit_gap * 100:.1f} cm"
        )
    obj = gt.obj
    if obj.fit_gap is not None and obj.fit_gap > FIT_TOLERANCE:
        object_pkl, object_ply = ref.object_fit_paths()
        raise ValueError(
            f"{object_ply}: differs from the template posed by {object_pkl.name} by up to "
            f"{obj.fit_gap * 100:.1f} cm"
        )
    geometry = ViewGeometry(
        human_vertices=gt.body_vertices,
        human_faces=gt.body_faces,
        part_labels=np.asarray(gt.body_model.part_labels),
        object_vertices=obj.vertices,
        object_faces=obj.faces,
        body_center=gt.body_center,
        object_rotation=obj.rotation,
    )

    rgb = read_color(ref.view_file("color", kinect))
    person_mask, object_mask = gt.person_mask, gt.obj_mask
    for name, mask in (("person_mask", person_mask), ("obj_mask", object_mask)):
        check_mask_size(ref.view_file(name, kinect), mask, rgb.shape[1::-1], "the colour image")
    check_calibrated_size(ref.view_file("color", kinect), rgb.shape[1::-1], gt.calibration)
    if not (person_mask.any() or object_mask.any()):
        raise ValueError(
            f"{ref.view_file('person_mask', kinect)}, {ref.view_file('obj_mask', kinect)}: both masks are "
            "empty"
        )
    K = gt.calibration.color_K_for(rgb.shape[1::-1])  # an image stored at another resolution than calibrated
    return ViewInputs(geometry, rgb, person_mask, object_mask, K)


def _row(task: ItemTask, variant: str, status: str, reason: str, scale: float | None,
         seconds: float) -> ManifestEntry:
    return ManifestEntry(task.sequence, task.frame, task.kinect, variant, status, reason, scale, seconds)


def _existing_scale(path: Path) -> float | int | None:
    """The stored scale of a complete, valid item at ``path``, else None (to be made) or, for a
    well-formed file of another item format, that format's version as an int (to be recomputed)."""
    if not path.exists():
        return None
    try:
        return float(load_item(path)["scale"])
    except ItemVersionError as exc:
        return int(exc.version)
    except ItemFormatError:
        return None


def _remove(paths: Iterable[Path]) -> None:
    """Delete stale or corrupt item files of rows that end skipped or failed: the item files of OUT
    are then exactly the manifest's done rows."""
    for path in paths:
        path.unlink(missing_ok=True)


def _reason(exc: BaseException, root: Path) -> str:
    if isinstance(exc, BehaveFormatError):
        return exc.reason(root)
    text = str(exc).replace(str(root) + "/", "")
    return text if isinstance(exc, ValueError) else f"{type(exc).__name__}: {text}"


def prepare_item(task: ItemTask) -> list[ManifestEntry]:
    """Prepare every requested variant of one item; returns one manifest entry per variant.

    Valid existing files are kept unless ``task.overwrite``. A depth-aware scale outside the configured
    range skips every variant of the item. Errors become ``failed`` rows; nothing is raised.
    """
    start = time.perf_counter()
    config = task.config
    root_path = Path(task.root)
    paths = {v: item_path(task.out, v, task.sequence, task.frame, task.kinect) for v in config.variants}
    rows: list[dict] = []
    todo = []
    old_formats: dict[str, int] = {}
    for variant, path in paths.items():
        scale = None if task.overwrite else _existing_scale(path)
        if isinstance(scale, int):
            old_formats[variant] = scale
            todo.append(variant)
        elif scale is None:
            todo.append(variant)
        else:
            rows.append(_row(task, variant, "done", KEPT_REASON, scale, time.perf_counter() - start))
    if not todo:
        return rows

    try:
        inputs = load_view_inputs(
            shared_root(task.root), task.sequence, task.frame, task.kinect, config.part_labels
        )
        da_scale = depth_aware_scale(inputs.geometry.body_center, config.z0)
        skip = scale_skip_reason(da_scale, config.scale_range)
        if skip is None:
            crop = training_crop(inputs.person_mask, inputs.object_mask, config.crop_side_at_2048)
            image = network_input(inputs.rgb, inputs.person_mask, inputs.object_mask, crop, config.resolution)
    except Exception as exc:  # the item's reason goes to the manifest, the run goes on
        reason = _reason(exc, root_path)
        elapsed = time.perf_counter() - start
        _remove(paths[v] for v in todo)
        return rows + [_row(task, v, "failed", reason, None, elapsed / len(todo)) for v in todo]
    if skip is not None:
        elapsed = time.perf_counter() - start
        _remove(paths[v] for v in todo)
        return rows + [_row(task, v, "skipped", skip, da_scale, elapsed / len(todo)) for v in todo]

    shared = (time.perf_counter() - start) / len(todo)
    for variant in todo:
        variant_start = time.perf_counter()
        try:
            # A fresh Generator per variant: same stream whatever variants are requested or re-run.
            rng = keyed_rng(config.seed, task.sequence, task.frame, task.kinect)
            targets = variant_targets(inputs.geometry, variant, rng, config.z0, config.queries)
            write_item(paths[variant], {**targets, "crop": crop, "image": image, "K": inputs.K})
        except Exception as exc:
            seconds = shared + time.perf_counter() - variant_start
            _remove([paths[variant]])
            rows.append(_row(task, variant, "failed", _reason(exc, root_path), None, seconds))
            continue
        seconds = shared + time.perf_counter() - variant_start
        reason = (
            f"{RECOMPUTED_PREFIX}{old_formats[variant]} file as format {ITEM_FORMAT_VERSION}"
            if variant in old_formats
            else ""
        )
        rows.append(_row(task, variant, "done", reason, float(targets["scale"]), seconds))
    return rows
