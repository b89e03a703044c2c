"""Test-time network inputs: the release's test crop (``data/test_data.py``: the person shown as at
depth z0) and the 5-channel crop.

Pure array functions (no file access). The crop centre and the 5-channel image come from
:mod:`chore_eval.model.crop` (the training crop), so training and test inputs are made by one code
path; only the crop side differs at test time. Crop convention and the test-time virtual camera:
:mod:`chore_eval.model.pixel_features`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chore_eval.body.keypoints import BODY25_NAMES
from chore_eval.geometry.camera import project
from chore_eval.model.crop import base_crop_side, camera_crop_side, network_input, training_crop
from chore_eval.model.pixel_features import virtual_intrinsics
from chore_eval.model.release_input import TEST_INPUTS, release_network_input
from chore_eval.model.variants import DEFAULT_Z0, DEPTH_AWARE, VARIANTS

__all__ = ["CROP_ANCHORS", "InputError", "PreparedView", "base_crop_side", "camera_crop_side",
           "crop_anchor_point", "crop_side_at_test_time", "prepare_test_view"]

#: How the test crop finds the zoom ratio r (``crop_side_at_test_time``). ``mid-hip`` (default): r =
#: z0 / d, d the depth at which the FrankMocap body, its BODY_25 MidHip on the detected MidHip's ray,
#: projects to the detected keypoint box; the MidHip is the point ``chore-prep``'s depth-aware scaling puts
#: at z0 (``model.variants.depth_aware_scale``; the release's ``preprocess_scale.py`` too: its
#: ``get_smpl_center`` is BODY_25 joint 8), so r is the training scale z0 / z_midhip, exactly for exact
#: inputs. ``vertex-mean``: the release's test crop (``data/test_data.py: fullbody_crop``), the mesh's
#: vertex mean at (0, 0, z0) and one box comparison (its width-or-height rule); the vertex mean lies
#: nearer the camera than the mid-hip (a median 17.5 cm in the synthetic Kinect views, which look down
#: on the person), so its r is a median 1.074× the training scale (40 train views,
#: ``reports/chore_fitter/comparison/crop_ratio.py``) and the network sees persons smaller than it was
#: trained on.
CROP_ANCHORS: tuple[str, ...] = ("mid-hip", "vertex-mean")
_MID_HIP = BODY25_NAMES.index("mid_hip")
#: Fixed-point steps of the ``mid-hip`` depth solve, and its relative tolerance on r.
_DEPTH_STEPS, _DEPTH_TOLERANCE = 20, 1e-6


class InputError(ValueError):
    """Inputs that cannot make a crop (empty masks, no confident keypoints)."""


def _box(points: np.ndarray, enlarge: float) -> tuple[float, float]:
    lo, hi = points.min(axis=0), points.max(axis=0)
    size = (hi - lo) * enlarge
    return float(size[0]), float(size[1])


def crop_anchor_point(anchor: str, mocap_vertices: np.ndarray, mocap_body25: np.ndarray) -> np.ndarray:
    """(3,) float64 point of the initial body (``mocap_vertices`` (V, 3), ``mocap_body25`` (25, 3), one
    frame) that the crop rule ``anchor`` (:data:`CROP_ANCHORS`) places: the BODY_25 MidHip or the
    vertex mean."""
    if anchor == "mid-hip":
        return np.asarray(mocap_body25, dtype=np.float64)[_MID_HIP]
    if anchor == "vertex-mean":
        return np.asarray(mocap_vertices, dtype=np.float64).mean(axis=0)
    raise ValueError(f"unknown crop anchor {anchor!r}; expected one of {', '.join(CROP_ANCHORS)}")


def crop_side_at_test_time(
    openpose: np.ndarray,
    mocap_vertices: np.ndarray,
    mocap_body25: np.ndarray,
    K: np.ndarray,
    z0: float = DEFAULT_Z0,
    min_confidence: float = 0.3,
    enlarge: float = 1.1,
    anchor: str = "mid-hip",
) -> float:
    """Crop side (pixels) that makes the person appear as at depth z0 (CHORE's test crop).

    ``openpose`` (25, 3) detected [u, v, confidence]; ``mocap_vertices`` (V, 3) and ``mocap_body25``
    (25, 3) the initial body mesh and its BODY_25 joints in the camera frame (metres). The body is
    translated so its ``anchor`` point (:data:`CROP_ANCHORS`) sits at depth d, its confident joints
    projected with ``K``, and the box of the detected joints compared with theirs (the 1.1× ``enlarge``
    of both cancels). ``vertex-mean`` (the release): d = z0 on the optical axis, r = the ratio of the
    widths when both boxes are wide, of the heights otherwise. ``mid-hip``: the MidHip on the detected
    MidHip's ray (the optical axis when that joint is not confident), the longer side of the detected box
    compared (a measurement: the release's rule also asks the FrankMocap body's box, whose shape its pose
    error can flip, e.g. a person lying along the line of sight), d solved by the fixed point
    d ← d / (box ratio at d) from d = z0, r = z0 / d. The side is r times :func:`camera_crop_side` of
    ``K`` (1200 px of Kinect 1's view at K's focal length).
    """
    openpose = np.asarray(openpose, dtype=np.float64)
    confident = openpose[:, 2] > min_confidence
    if confident.sum() < 2:
        raise InputError(f"only {int(confident.sum())} OpenPose joints above confidence {min_confidence}")
    K = np.asarray(K, dtype=np.float64)
    joints = np.asarray(mocap_body25, dtype=np.float64)[confident] - crop_anchor_point(
        anchor, mocap_vertices, mocap_body25)
    det_w, det_h = _box(openpose[confident, :2], enlarge)
    ray = np.array([0.0, 0.0, 1.0])
    if anchor == "mid-hip" and confident[_MID_HIP]:
        ray = np.append((openpose[_MID_HIP, :2] - K[:2, 2]) / np.diag(K)[:2], 1.0)

    def box_ratio(depth: float) -> float:
        proj_w, proj_h = _box(project(joints + depth * ray, K), enlarge)
        wide = det_w >= det_h and (anchor == "mid-hip" or proj_w >= proj_h)
        detected, projected = (det_w, proj_w) if wide else (det_h, proj_h)
        if not (detected > 0 and projected > 0 and np.isfinite(detected / projected)):
            raise InputError("degenerate keypoint boxes: cannot scale the crop")
        return detected / projected

    if anchor == "vertex-mean":
        return camera_crop_side(K) * box_ratio(z0)
    depth = z0
    for _ in range(_DEPTH_STEPS):
        step = box_ratio(depth)
        depth /= step
        if abs(step - 1.0) < _DEPTH_TOLERANCE:
            break
    return camera_crop_side(K) * z0 / depth


@dataclass(frozen=True)
class PreparedView:
    """One test view ready for the network (pixels of the original image, metres).

    ``image`` (5, R, R) network input cut from ``crop`` = [cx, cy, side] (uint8 for the ``toolkit``
    ``test_input``, float32 in [0, 1] for the ``release``'s, :mod:`chore_eval.model.release_input`):
    for the depth-aware variant the zoomed crop of side ``ratio·base_side``; for the direct- and
    weak-perspective variants the training crop (side ``base_side``, no zoom; ``ratio`` is still the
    crop rule's, which the weak variant needs to place its fit in depth). ``K`` the view's intrinsics;
    ``K_eff`` the intrinsics to query the network with
    (:func:`chore_eval.model.pixel_features.virtual_intrinsics` for depth-aware, ``K`` otherwise).
    ``encode(image, K_eff, crop)`` is CHORE's test camera: the network sees the person as a body of
    metric size at z0, and ``project(p, K_eff)`` is the real image pixel of a fit-frame point.
    """

    image: np.ndarray
    crop: np.ndarray
    K: np.ndarray
    K_eff: np.ndarray
    base_side: float
    ratio: float
    variant: str = DEPTH_AWARE
    test_input: str = "toolkit"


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
    crop_anchor: str = "mid-hip",
    test_input: str = "toolkit",
    mean_center: bool = False,
) -> PreparedView:
    """The network input and virtual camera of one test view (see :class:`PreparedView`).

    ``toolkit`` ``test_input`` (masks (H, W) bool): the crop centre is the training rule's; its side
    follows :func:`crop_side_at_test_time` (with ``crop_anchor``) for the depth-aware variant and stays
    the base side for the others (their training crops were never zoomed). ``release`` (masks (H, W)
    uint8 grey values; depth-aware only): the release's crop, zoom (the ``vertex-mean`` anchor, whatever
    ``crop_anchor`` says) and soft masks (:func:`chore_eval.model.release_input.release_network_input`;
    ``mean_center`` for photos, as its photo runs do). Raises :class:`InputError` when the masks are empty
    or the keypoints cannot size the crop.
    """
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}")
    if test_input == "release":
        return _release_view(color, person_mask, obj_mask, K, openpose, mocap_vertices, mocap_body25,
                             resolution, z0, variant, mean_center)
    if test_input != "toolkit":
        raise ValueError(f"unknown test input {test_input!r}; choose one of {', '.join(TEST_INPUTS)}")
    try:
        crop = training_crop(person_mask, obj_mask)  # the centre rule is the training one
        K = np.asarray(K, dtype=np.float64)
        base = camera_crop_side(K)
        side = crop_side_at_test_time(openpose, mocap_vertices, mocap_body25, K, z0, anchor=crop_anchor)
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


def _release_view(color: np.ndarray, person_mask: np.ndarray, obj_mask: np.ndarray, K: np.ndarray,
                  openpose: np.ndarray, mocap_vertices: np.ndarray, mocap_body25: np.ndarray,
                  resolution: int, z0: float, variant: str, mean_center: bool) -> PreparedView:
    """:func:`prepare_test_view` with the release's input (see there)."""
    if variant != DEPTH_AWARE:
        raise ValueError(f"the release's test input is the depth-aware variant's (the release's); this "
                         f"network is {variant}: use the toolkit's test input")
    try:
        K = np.asarray(K, dtype=np.float64)
        base = camera_crop_side(K)
        ratio = crop_side_at_test_time(openpose, mocap_vertices, mocap_body25, K, z0,
                                       anchor="vertex-mean") / base
        image, crop = release_network_input(color, person_mask, obj_mask, ratio, resolution, mean_center)
    except InputError:
        raise
    except ValueError as exc:
        raise InputError(str(exc)) from None
    ratio = float(crop[2]) / base  # the side actually cut, in the image's pixels
    return PreparedView(image=image, crop=crop, K=K, K_eff=virtual_intrinsics(K, crop[:2], ratio),
                        base_side=base, ratio=ratio, variant=variant, test_input="release")
