"""The CHORE release's test-time network input (its ``data/test_data.py``), next to the toolkit's own
(:func:`chore_eval.model.crop.network_input`), which its own checkpoints were trained with.

The release, as read from its code (an independent implementation):

- the image is first brought to BEHAVE's 2048 × 1536 colour space (factor s of
  :func:`chore_eval.geometry.camera.behave_resize_scale`, ``cv2.resize`` bilinear; BEHAVE's own views
  are already there);
- the crop centre is the integer ``(bmin + bmax) // 2`` of the box of the mask union (``bmax`` one past
  the last pixel), found on the masks as stored, then ``round(s·centre)``; the union is the two masks'
  grey values added as uint8, which wraps past 255, and thresholded at > 127
  (:func:`release_mask_union`);
- for photos (its demo and COCO runs) the image is shifted so that centre lands on BEHAVE's mean crop
  centre, onto a canvas that keeps only what falls inside 2048 × 1536, in float64;
- the crop of side ``1200·r`` is cut by slicing rows and columns ``round(c − side/2) … round(c + side/2)``
  (numpy's round, halves to even) with zeros outside, except that the slice ends at ``W − 1``: the
  image's last column (and row) is never used and comes out zero (:func:`slice_crop`);
- it is resized to R × R with ``cv2.resize`` bilinear (no anti-aliasing), divided by 255; the masks stay
  soft (grey / 255) and the RGB is zeroed where neither mask is above 0.5.

Pure array functions; the zoom ratio r comes from :func:`chore_eval.model.inputs.crop_side_at_test_time`.
"""

from __future__ import annotations

import cv2
import numpy as np

from chore_eval.geometry.camera import BEHAVE_MEAN_CROP_CENTER, KINECT_COLOR_SIZE, behave_resize_scale
from chore_eval.geometry.masks import mask_box_center
from chore_eval.model.config import RELEASE_WEIGHTS_FORMAT
from chore_eval.model.crop import CROP_SIDE_AT_2048

__all__ = ["RELEASE_WEIGHTS_FORMAT", "TEST_INPUTS", "TEST_INPUT_CHOICES", "release_crop_center",
           "release_mask_union", "release_network_input", "resolve_test_input", "slice_crop"]

#: The two test-time inputs: the toolkit's (binary masks, anti-aliased warp) and the release's.
TEST_INPUTS = ("toolkit", "release")
#: What a user may ask for: ``auto`` is ``release`` for release weights, ``toolkit`` otherwise.
TEST_INPUT_CHOICES = ("auto", *TEST_INPUTS)
#: The release's mask threshold (``masks2bbox``: > 127).
_MASK_THRESHOLD = 127


def resolve_test_input(requested: str, weights_format: str) -> str:
    """``toolkit`` or ``release`` for a ``requested`` :data:`TEST_INPUT_CHOICES` and the checkpoint's
    ``weights_format``: ``auto`` gives ``release`` for :data:`RELEASE_WEIGHTS_FORMAT`, else ``toolkit``."""
    if requested not in TEST_INPUT_CHOICES:
        raise ValueError(f"unknown test input {requested!r}; choose one of {', '.join(TEST_INPUT_CHOICES)}")
    if requested != "auto":
        return requested
    return "release" if weights_format == RELEASE_WEIGHTS_FORMAT else "toolkit"


def release_mask_union(person: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """(H, W) bool union of two (H, W) uint8 grey masks as the release forms it: their sum as uint8
    (wrapping past 255, so two grey edges can cancel) above 127."""
    total = np.asarray(person, dtype=np.uint8) + np.asarray(obj, dtype=np.uint8)  # uint8: wraps
    return total > _MASK_THRESHOLD


def release_crop_center(person: np.ndarray, obj: np.ndarray) -> tuple[int, int]:
    """The release's integer crop centre (x, y) of two (H, W) uint8 grey masks, in their pixels:
    ``(bmin + bmax) // 2`` of the union's box, ``bmax`` exclusive. ValueError when the union is empty."""
    center = mask_box_center(release_mask_union(person, obj))
    if center is None:
        raise ValueError("person and object masks are both empty")
    return center


def slice_crop(image: np.ndarray, center: np.ndarray, side: float) -> np.ndarray:
    """The release's crop of a (H, W[, C]) image: rows/columns ``round(c − side/2)`` (inclusive) to
    ``round(c + side/2)`` (exclusive) around ``center`` (x, y), zero outside the image and in the image's
    last row and column (the slice stops at ``W − 1``, ``H − 1``); same dtype."""
    h, w = image.shape[:2]
    c = np.asarray(center, dtype=np.float64).reshape(2)
    lo = np.round(c - side / 2.0).astype(int)
    hi = np.round(c + side / 2.0).astype(int)
    x0, y0 = max(0, lo[0]), max(0, lo[1])
    x1, y1 = min(w - 1, hi[0]), min(h - 1, hi[1])
    out = np.zeros((hi[1] - lo[1], hi[0] - lo[0]) + image.shape[2:], dtype=image.dtype)
    if x1 > x0 and y1 > y0:
        out[y0 - lo[1]:y1 - lo[1], x0 - lo[0]:x1 - lo[0]] = image[y0:y1, x0:x1]
    return out


def _kinect_space(images: list[np.ndarray], size: tuple[int, int]) -> tuple[list[np.ndarray], float]:
    """The images resized to BEHAVE's colour space (width 2048 when landscape, else height 1536) and
    the factor s; unchanged when already there."""
    w, h = size
    s = behave_resize_scale(size)
    new = (KINECT_COLOR_SIZE[0], int(h * s)) if w > h else (int(w * s), KINECT_COLOR_SIZE[1])
    if new == (w, h):
        return images, s
    return [cv2.resize(image, new, interpolation=cv2.INTER_LINEAR) for image in images], s


def _onto_canvas(image: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """``image`` moved by the integer ``shift`` (x, y) onto a float64 canvas of at least 2048 × 1536,
    keeping only what lands inside 2048 × 1536 (the release's mean-centre padding)."""
    h, w = image.shape[:2]
    limit = np.array(KINECT_COLOR_SIZE)
    end = np.array([w, h]) + shift
    size = np.maximum(limit, end)
    out = np.zeros((size[1], size[0]) + image.shape[2:], dtype=np.float64)
    dst0, dst1 = np.maximum(0, shift), np.minimum(limit, end)
    src0 = np.maximum(0, -shift)
    src1 = np.array([w, h]) - np.maximum(0, end - limit)
    if np.all(dst1 > dst0):
        out[dst0[1]:dst1[1], dst0[0]:dst1[0]] = image[src0[1]:src1[1], src0[0]:src1[0]]
    return out


def release_network_input(
    color: np.ndarray,
    person: np.ndarray,
    obj: np.ndarray,
    zoom: float,
    resolution: int,
    mean_center: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """The release's (5, R, R) float32 network input and the crop [cx, cy, side] it was cut from, in
    the pixels of ``color`` (H, W, 3) uint8 RGB and the (H, W) uint8 grey masks ``person``, ``obj``.

    ``zoom`` is the ratio r (the crop side is ``1200·r`` in BEHAVE's colour space); ``mean_center``
    shifts the crop centre onto BEHAVE's mean crop centre first (the release's photo runs). The crop
    comes back to the image's pixels by the relation the toolkit's camera for that case assumes: with
    the shift t, u = (u' − t)/s (:func:`chore_eval.geometry.camera.chore_image_intrinsics`), without it
    OpenCV's resize, u = (u' + ½)/s − ½ (the identity for BEHAVE's 2048-pixel views).
    """
    color, person, obj = (np.asarray(a) for a in (color, person, obj))
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise ValueError(f"colour image must be (H, W, 3) uint8, got {color.shape} {color.dtype}")
    if person.shape != color.shape[:2] or obj.shape != color.shape[:2]:
        raise ValueError(f"mask sizes {person.shape}, {obj.shape} differ from the image {color.shape[:2]}")
    if person.dtype != np.uint8 or obj.dtype != np.uint8:
        raise ValueError(f"the release's input needs the masks' uint8 grey values, got {person.dtype}, "
                         f"{obj.dtype}")
    size = (color.shape[1], color.shape[0])
    box_center = np.array(release_crop_center(person, obj), dtype=np.float64)
    images, s = _kinect_space([color, person, obj], size)
    center = np.round(s * box_center)
    if mean_center:
        shift = (np.array(BEHAVE_MEAN_CROP_CENTER) - center).astype(int)
        images = [_onto_canvas(image, shift) for image in images]
        center = center + shift
    side = CROP_SIDE_AT_2048 * float(zoom)
    rgb, person_crop, obj_crop = (
        cv2.resize(slice_crop(image, center, side), (resolution, resolution), interpolation=cv2.INTER_LINEAR)
        / 255.0 for image in images)
    union = (person_crop > 0.5) | (obj_crop > 0.5)
    planes = np.concatenate([(rgb * union[..., None]).transpose(2, 0, 1), person_crop[None], obj_crop[None]])
    if mean_center:
        crop_center = (center - shift) / s
    else:
        crop_center = (center + 0.5) / s - 0.5
    return planes.astype(np.float32), np.array([crop_center[0], crop_center[1], side / s])
