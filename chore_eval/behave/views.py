"""What a method reads for one view of a BEHAVE-format frame: masks, OpenPose, FrankMocap, intrinsics.

These are the inputs a real pipeline has at test time (no ground truth): the PHOSA-style baseline and
the CHORE fitter read them through :func:`read_view_inputs`; a run on photos outside a BEHAVE tree
builds the same :class:`ViewInputs` from its own files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chore_eval.behave.calibration import ViewCalibration
from chore_eval.behave.errors import BehaveFormatError
from chore_eval.behave.layout import FrameRef
from chore_eval.behave.readers import read_mask, read_mask_values, read_mocap, read_openpose

__all__ = ["ViewInputs", "read_view_inputs", "read_view_masks"]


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


def read_view_masks(frame: FrameRef, kinect: int, values: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(person, visible object) (H, W) bool masks of one view (``values``: their uint8 grey values, for
    the release's soft-mask input); BehaveFormatError when a file is missing or unreadable, or the two
    differ in size."""
    read = read_mask_values if values else read_mask
    person_mask = read(frame.view_file("person_mask", kinect))
    obj_mask = read(frame.view_file("obj_mask", kinect))
    if person_mask.shape != obj_mask.shape:
        raise BehaveFormatError(frame.view_file("obj_mask", kinect), "wrong shape",
                                f"mask is {obj_mask.shape}, the person mask {person_mask.shape}")
    return person_mask, obj_mask


def read_view_inputs(frame: FrameRef, kinect: int, calibration: ViewCalibration) -> ViewInputs:
    """Read the masks, OpenPose detections and FrankMocap parameters of view ``kinect`` of ``frame``
    (``calibration`` is that view's); BehaveFormatError names the file when one is missing or
    unreadable."""
    person_mask, obj_mask = read_view_masks(frame, kinect)
    openpose = read_openpose(frame.view_file("openpose", kinect))
    mocap = read_mocap(frame.view_file("mocap_json", kinect))
    K = calibration.color_K_for(person_mask.shape[::-1])  # masks may be stored smaller than calibrated
    return ViewInputs(person_mask, obj_mask, openpose, mocap["pose"], mocap["betas"], K)
