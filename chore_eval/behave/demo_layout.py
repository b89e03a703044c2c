"""Photos outside a BEHAVE tree, in CHORE's demo layout: one folder per image, no calibration, no fits.

::

    DIR/<image>/k1.color.jpg        the photo, any size (png accepted)
    DIR/<image>/k1.person_mask.jpg  person mask, same size, > 127 inside (png accepted)
    DIR/<image>/k1.obj_mask.jpg     visible object mask (``k1.obj_rend_mask.jpg`` accepted, as CHORE does)
    DIR/<image>/k1.color.json       OpenPose BODY_25: ``body_joints``, 75 numbers (x, y, confidence)
    DIR/<image>/k1.mocap.json       FrankMocap: ``pose`` (72 SMPL values), ``betas`` (10)
    DIR/<image>/k1.mocap.ply        optional: FrankMocap's mesh

These are the per-view files of a BEHAVE frame for Kinect 1 (same names), so a folder is read with the
BEHAVE readers. ``DIR`` may also be one image folder itself. The camera is not known: by default CHORE's
rule for such images (:func:`chore_eval.geometry.camera.chore_image_intrinsics`), or the user's
intrinsics. :func:`read_demo_view` checks a folder completely (every file readable, masks of the photo's
size, 75 keypoint numbers, 72 + 10 mocap numbers) and raises :class:`BehaveFormatError` naming the file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave.errors import BehaveFormatError
from chore_eval.behave.layout import VIEW_KINDS, FrameRef, SequenceInfo, pick_view_file
from chore_eval.behave.readers import read_color, read_mask, read_mesh, read_mocap, read_openpose
from chore_eval.behave.views import check_mask_size
from chore_eval.geometry.camera import (
    BEHAVE_MEAN_CROP_CENTER,
    behave_resize_scale,
    chore_image_intrinsics,
    intrinsics_matrix,
)
from chore_eval.geometry.masks import mask_box_center

__all__ = [
    "DEMO_KINECT", "DemoImage", "DemoView", "ImageCamera", "NotDemoLayoutError", "PhotoSet",
    "find_demo_images", "read_demo_view", "image_camera", "mask_union_center", "parse_intrinsics",
]

#: The view id of every demo image (CHORE's demo names its files ``k1.*``).
DEMO_KINECT = 1
#: The input files of a demo folder, by view-file kind (``mocap_ply`` is optional).
DEMO_KINDS = ("color", "person_mask", "obj_mask", "openpose", "mocap_json", "mocap_ply")


class NotDemoLayoutError(ValueError):
    """A path is not a folder of images in CHORE's demo layout."""


@dataclass(frozen=True)
class DemoImage:
    """One image folder of the demo layout (paths only, nothing read). ``kinect`` is the view id in the
    file names (1 in the demo layout; a BEHAVE frame folder is read as the image of view ``kinect``)."""

    name: str
    path: Path
    kinect: int = DEMO_KINECT

    def file(self, kind: str) -> Path:
        """The ``kind`` file of this image (a key of ``VIEW_KINDS``); it may not exist."""
        return self.path / pick_view_file(kind, self.kinect, lambda name: (self.path / name).is_file())

    def frame(self, category: str, gender: str = "neutral") -> FrameRef:
        """This image as a frame of view :data:`DEMO_KINECT` that a method reads like a BEHAVE frame
        (``frame.view_file(kind, 1)`` are the demo files; the sequence carries the object ``category`` and
        the person's ``gender``). The photo set is a sequence with an empty name, so a prediction written
        for the frame goes to ``PRED_ROOT/<image>/``."""
        sequence = SequenceInfo(name="", path=self.path.parent, date="", subject="", object=category,
                                gender=gender, kinects=[DEMO_KINECT], split=None, config_dir=self.path,
                                intrinsic_dir=self.path)
        return FrameRef(sequence, self.name, self.path)


def _is_image_folder(path: Path) -> bool:
    names = {f"k{DEMO_KINECT}.{suffix}" for kind in DEMO_KINDS[:-1] for suffix in VIEW_KINDS[kind]}
    try:
        with os.scandir(path) as entries:
            return any(e.name in names for e in entries)
    except OSError:
        return False


def find_demo_images(root: str | Path) -> list[DemoImage]:
    """The image folders under ``root``, sorted by name: ``root`` itself when it holds ``k1.*`` input
    files, else each sub-folder that does (other sub-folders are ignored)."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise NotDemoLayoutError(f"{root}: not a folder of images (expected {root}/<image>/k1.color.jpg)")
    root = root.resolve()
    if _is_image_folder(root):
        return [DemoImage(root.name, root)]
    with os.scandir(root) as entries:
        folders = sorted(e.name for e in entries if e.is_dir() and not e.name.startswith("."))
    images = [DemoImage(name, root / name) for name in folders if _is_image_folder(root / name)]
    if not images:
        raise NotDemoLayoutError(f"{root}: no image folders in CHORE's demo layout (expected "
                                 f"{root}/<image>/k1.color.jpg, k1.person_mask.jpg, k1.obj_mask.jpg, "
                                 "k1.color.json, k1.mocap.json)")
    return images


@dataclass
class DemoView:
    """Everything read from one image folder: ``color`` (H, W, 3) uint8 RGB, ``person_mask`` /
    ``obj_mask`` (H, W) bool, ``openpose`` (25, 3) (u px, v px, confidence), ``pose`` (72,) and
    ``betas`` (10,) FrankMocap SMPL parameters, ``mocap_mesh`` (vertices, faces) or None."""

    image: DemoImage
    color: np.ndarray
    person_mask: np.ndarray
    obj_mask: np.ndarray
    openpose: np.ndarray
    pose: np.ndarray
    betas: np.ndarray
    mocap_mesh: tuple[np.ndarray, np.ndarray] | None

    @property
    def size(self) -> tuple[int, int]:
        """(W, H) of the photo."""
        return int(self.color.shape[1]), int(self.color.shape[0])


def read_demo_view(image: DemoImage) -> DemoView:
    """Read and check every input file of ``image`` (see the module docstring)."""
    color = read_color(image.file("color"))
    h, w = color.shape[:2]
    masks = []
    for kind in ("person_mask", "obj_mask"):
        path = image.file(kind)
        mask = read_mask(path)
        check_mask_size(path, mask, (w, h), "the colour image")
        masks.append(mask)
    openpose = read_openpose(image.file("openpose"))
    mocap = read_mocap(image.file("mocap_json"))
    ply = image.file("mocap_ply")
    mesh = read_mesh(ply) if ply.exists() else None
    return DemoView(image=image, color=color, person_mask=masks[0], obj_mask=masks[1], openpose=openpose,
                    pose=mocap["pose"], betas=mocap["betas"], mocap_mesh=mesh)


def mask_union_center(person_mask: np.ndarray, obj_mask: np.ndarray) -> tuple[int, int] | None:
    """CHORE's crop centre ``(bmin + bmax) // 2`` of the union of two (H, W) masks' boxes (``bmax`` one
    past the last pixel), integer pixels; None when both masks are empty."""
    return mask_box_center(np.asarray(person_mask, dtype=bool) | np.asarray(obj_mask, dtype=bool))


@dataclass(frozen=True)
class ImageCamera:
    """The camera of a photo: ``K`` (3, 3) in its own pixels, the ``rule`` that gave it ("chore": CHORE's
    rule for non-BEHAVE images; "intrinsics": given by the user) and the rule's numbers."""

    K: np.ndarray
    size: tuple[int, int]
    rule: str
    resize_scale: float | None = None
    box_center: tuple[int, int] | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"K": np.asarray(self.K).tolist(), "image_size": list(self.size),
                               "rule": self.rule}
        if self.rule == "chore":
            out.update(resize_scale=self.resize_scale, box_center=list(self.box_center),
                       mean_crop_center=list(BEHAVE_MEAN_CROP_CENTER))
        return out


def image_camera(view: DemoView, intrinsics: tuple[float, float, float, float] | None = None) -> ImageCamera:
    """The camera of ``view``: ``intrinsics`` (fx, fy, cx, cy) in the photo's pixels when given, else
    CHORE's rule from the photo's size and the masks' union box (BehaveFormatError when both are empty)."""
    if intrinsics is not None:
        return ImageCamera(K=intrinsics_matrix(*intrinsics), size=view.size, rule="intrinsics")
    center = mask_union_center(view.person_mask, view.obj_mask)
    if center is None:
        raise BehaveFormatError(view.image.file("person_mask"), "bad content", "person and object masks "
                                "are both empty (CHORE's camera rule needs their box)")
    return ImageCamera(K=chore_image_intrinsics(view.size, center), size=view.size, rule="chore",
                       resize_scale=behave_resize_scale(view.size), box_center=center)


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` (pixels of the photo) as four floats; ValueError with the reason otherwise."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--intrinsics {text!r}: expected four numbers fx,fy,cx,cy") from None
    if len(values) != 4 or not all(np.isfinite(values)) or values[0] <= 0 or values[1] <= 0:
        raise ValueError(f"--intrinsics {text!r}: expected four finite numbers fx,fy,cx,cy with fx, fy > 0")
    return values  # type: ignore[return-value]



@dataclass(frozen=True)
class PhotoSet:
    """The photos of a run (``chore-eval run --images``): the image folders under ``images`` (CHORE's demo
    layout), all showing an object of ``category``, whose templates come from ``templates`` (a folder in
    BEHAVE's ``objects/`` layout; None: the toolkit's procedural ones); the camera of each photo is
    ``intrinsics`` (fx, fy, cx, cy in its pixels) or, when None, CHORE's rule; ``gender`` of the body
    model ("neutral", "male", "female")."""

    images: Path
    category: str
    templates: Path | None = None
    intrinsics: tuple[float, float, float, float] | None = None
    gender: str = "neutral"

    def image_folders(self) -> list[DemoImage]:
        """The image folders (:func:`find_demo_images`); NotDemoLayoutError when there are none."""
        return find_demo_images(self.images)

    def open(self, image: DemoImage) -> tuple[FrameRef, ImageCamera]:
        """Check every input file of ``image`` (BehaveFormatError naming the file) and return it as a frame
        (:meth:`DemoImage.frame`) with its camera."""
        view = read_demo_view(image)
        return image.frame(self.category, self.gender), image_camera(view, self.intrinsics)
