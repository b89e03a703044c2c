"""Test-time network inputs: the release's test crop (``data/test_data.py``: the person shown as at
depth z0) and the 5-channel crop.

Pure array functions (no file access). The crop centre and the 5-channel image come from
:mod:`chore_eval.model.crop` (the training crop), so training and test inputs are made by one code
path; only the crop side differs at test time. Crop convention and the test-time virtual camera:
:mod:`chore_eval.model.sampling`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chore_eval.geometry.camera import project
from chore_eval.model.crop import base_crop_side, camera_crop_side, network_input, training_crop
from chore_eval.model.sampling import virtual_intrinsics
from chore_eval.model.variants import DEFAULT_Z0, DEPTH_AWARE, VARIANTS

__all__ = ["InputError", "PreparedView", "base_crop_side", "camera_crop_side", "crop_side_at_test_time",
           "prepare_test_view"]


class InputError(ValueError):
    """Inputs that cannot make a crop (empty masks, no confident keypoints)."""


def _box(points: np.ndarray, enlarge: float) -> tuple[float, float]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    size = (hi - lo) * enlarge
    return float(size[0]), float(size[1])


def crop_side_at_test_time(
    openpose: np.ndarray,
    mocap_vertices: np.ndarray,
    mocap_body25: np.ndarray,
    K: np.ndarray,
    z0: float = DEFAULT_Z0,
    min_confidence: float = 0.3,
    enlarge: float = 1.1,
) -> float:
    """Crop side (pixels) that makes the person appear as at depth z0 (the release's test crop).

    ``openpose`` (25, 3) detected [u, v, confidence]; ``mocap_vertices`` (V, 3) and ``mocap_body25``
    (25, 3) the initial body mesh and its BODY_25 joints in the camera frame (metres). The mesh is
    translated so its vertex mean sits at (0, 0, z0), its joints projected with ``K``; the crop scales
    with the ratio of the detected to the projected box widths (heights when the detected box is tall).
    The base side is :func:`camera_crop_side` of ``K`` (1200 px of Kinect 1's view at K's focal length).
    """
    openpose = np.asarray(openpose, dtype=np.float64)
    confident = openpose[:, 2] > min_confidence
    if confident.sum() < 2:
        raise InputError(f"only {int(confident.sum())} OpenPose joints above confidence {min_confidence}")
    shift = np.array([0.0, 0.0, z0]) - np.asarray(mocap_vertices, dtype=np.float64).mean(axis=0)
    projected = project(np.asarray(mocap_body25, dtype=np.float64)[confident] + shift, np.asarray(K))
    det_w, det_h = _box(openpose[confident, :2], enlarge)
    proj_w, proj_h = _box(projected, enlarge)
    ratio = det_h / proj_h if det_h > det_w else det_w / proj_w
    if not np.isfinite(ratio) or ratio <= 0:
        raise InputError("degenerate keypoint boxes: cannot scale the crop")
    return camera_crop_side(K) * ratio


@dataclass(frozen=True)
class PreparedView:
    """One test view ready for the network (pixels of the original image, metres).

    ``image`` (5, R, R) uint8 network input cut from ``crop`` = [cx, cy, side]: for the depth-aware
    variant the zoomed crop of side ``ratio·base_side``; for the direct- and weak-perspective variants
    the training crop (side ``base_side``, no zoom; ``ratio`` is still the crop rule's, which the weak
    variant needs to place its fit in depth). ``K`` the view's intrinsics; ``K_eff`` the intrinsics to
    query the network with (:func:`chore_eval.model.sampling.virtual_intrinsics` for depth-aware, ``K``
    otherwise). ``encode(image, K_eff, crop)`` is CHORE's test camera: the network sees the person as a
    body of metric size at z0, and ``project(p, K_eff)`` is the real image pixel of a fit-frame point.
    """

    image: np.ndarray
    crop: np.ndarray
    K: np.ndarray
    K_eff: np.ndarray
    base_side: float
    ratio: float
    variant: str = DEPTH_AWARE


def prepare_test_view(
    color: np.ndarray,
    person_mask: np.ndarray,
    obj_mask: np.ndarray,
    K: np.ndarray,
    openpose: np.ndarray,
    mocap_vertices: np.ndarray,
    mocap_body25: np.ndarray,
    resolution: int,
    z0: float = DEFAULT_Z0,
    variant: str = DEPTH_AWARE,
) -> PreparedView:
    """The network input and virtual camera of one test view (see :class:`PreparedView`).

    The crop centre is the training rule's; its side follows :func:`crop_side_at_test_time` for the
    depth-aware variant and stays the base side for the others (their training crops were never
    zoomed). Raises :class:`InputError` when the masks are empty or the keypoints cannot size the crop.
    """
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}")
    try:
        crop = training_crop(person_mask, obj_mask)  # the centre rule is the training one
        K = np.asarray(K, dtype=np.float64)
        base = camera_crop_side(K)
        side = crop_side_at_test_time(openpose, mocap_vertices, mocap_body25, K, z0)
        ratio = side / base
        if variant == DEPTH_AWARE:
            crop[2] = side
            K_eff = virtual_intrinsics(K, crop[:2], ratio)
        else:
            crop[2] = base
            K_eff = K.copy()
        image = network_input(color, person_mask, obj_mask, crop, resolution)
    except InputError:
        raise
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return PreparedView(image=image, crop=crop, K=K, K_eff=K_eff, base_side=base, ratio=ratio,
                        variant=variant)
