"""What a method reads for one view of a BEHAVE-format frame: masks, OpenPose, FrankMocap, intrinsics.

These are the inputs a real pipeline has at test time (no ground truth): the PHOSA-style baseline and
the CHORE fitter read them through :func:`read_view_inputs`; a run on photos outside a BEHAVE tree
builds the same :class:`ViewInputs` from its own files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chore_eval.behave.calibration import ViewCalibration
from chore_eval.behave.errors import BehaveFormatError
from chore_eval.behave.layout import FrameRef
from chore_eval.behave.readers import read_image_size, read_mask, read_mask_values, read_mocap, read_openpose

__all__ = ["ViewInputs", "check_calibrated_size", "check_mask_size", "read_view_inputs", "read_view_masks"]


@dataclass
class ViewInputs:
    """One view's test-time inputs, in pixels of the masks and that view's colour camera frame.

    ``person_mask``, ``obj_mask`` (H, W) bool (the object mask is the visible one); ``openpose``
    (25, 3) BODY_25 [u, v, confidence]; ``pose`` (72,) FrankMocap's SMPL pose (axis-angle, global
    orientation in this camera frame) and ``betas`` (10,); ``K`` (3, 3) the colour intrinsics for an
    image of the masks' size (rescaled from the calibration when the masks are stored smaller).
    """

    person_mask: np.ndarray
    obj_mask: np.ndarray
    openpose: np.ndarray
    pose: np.ndarray
    betas: np.ndarray
    K: np.ndarray


def check_mask_size(path: Path, mask: np.ndarray, size: tuple[int, int], against: str) -> None:
    """BehaveFormatError naming ``path`` when the (H, W) ``mask`` is not ``size`` (W, H), the size of
    ``against`` (e.g. "the colour image"): a mask must cover the pixels of the image it segments."""
    if (int(mask.shape[1]), int(mask.shape[0])) != tuple(size):
        raise BehaveFormatError(path, "wrong shape", f"mask is {mask.shape[1]}×{mask.shape[0]}, {against} "
                                f"{size[0]}×{size[1]}")


#: How far (pixels) an image's height may be from the calibration's aspect ratio at its width: a resized
#: copy rounds its height.
ASPECT_TOLERANCE_PX = 1.0


def check_calibrated_size(path: Path, size: tuple[int, int], calibration: ViewCalibration) -> None:
    """BehaveFormatError naming the image ``path`` when its ``size`` (W, H) has another aspect ratio than
    the calibrated colour camera (intrinsics are rescaled by the width ratio, so the rows would be off)."""
    cw, ch = calibration.color_size
    if abs(size[1] - ch * size[0] / cw) > ASPECT_TOLERANCE_PX:
        raise BehaveFormatError(path, "wrong shape", f"image is {size[0]}×{size[1]}, the calibrated colour "
                                f"camera {cw}×{ch} (another aspect ratio)")


def read_view_masks(frame: FrameRef, kinect: int, calibration: ViewCalibration | None = None,
                    values: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(person, visible object) (H, W) bool masks of one view; BehaveFormatError naming the file when one
    is missing or unreadable, or a mask's size differs from the colour image (from the other mask when
    the view has no colour image), or the image's aspect ratio from ``calibration``'s. ``values``: the
    masks' uint8 grey values instead, for the release's soft-mask input."""
    read = read_mask_values if values else read_mask
    paths = {kind: frame.view_file(kind, kinect) for kind in ("person_mask", "obj_mask")}
    masks = {kind: read(path) for kind, path in paths.items()}
    color = frame.view_file("color", kinect)
    if color.is_file():
        size = read_image_size(color)
        for kind, mask in masks.items():
            check_mask_size(paths[kind], mask, size, "the colour image")
    else:
        person = masks["person_mask"]
        check_mask_size(paths["obj_mask"], masks["obj_mask"], (person.shape[1], person.shape[0]),
                        "the person mask")
        color, size = paths["person_mask"], (person.shape[1], person.shape[0])
    if calibration is not None:
        check_calibrated_size(color, size, calibration)
    return masks["person_mask"], masks["obj_mask"]


def read_view_inputs(frame: FrameRef, kinect: int, calibration: ViewCalibration) -> ViewInputs:
    """Read the masks, OpenPose detections and FrankMocap parameters of view ``kinect`` of ``frame``
    (``calibration`` is that view's); BehaveFormatError names the file when one is missing or
    unreadable."""
    person_mask, obj_mask = read_view_masks(frame, kinect, calibration)
    openpose = read_openpose(frame.view_file("openpose", kinect))
    mocap = read_mocap(frame.view_file("mocap_json", kinect))
    K = calibration.color_K_for(person_mask.shape[::-1])  # masks may be stored smaller than calibrated
    return ViewInputs(person_mask, obj_mask, openpose, mocap["pose"], mocap["betas"], K)
