"""The CHORE crop rule and its 5-channel network input, as the CHORE release trains: a square of
1200 pixels of BEHAVE's 2048 × 1536 colour space around the centre of the union of the two mask boxes,
resized to R×R. ``chore-prep`` makes training crops with it; :mod:`chore_eval.model.inputs` makes the
test-time crop from the same centre rule.

Pixel convention (OpenCV): pixel (i, j) has its centre at u = i, v = j and covers [i − ½, i + ½].
A crop is (cx, cy, side) in the original image's pixels; crop pixel (p, q) of an R×R crop covers the
original square [cx − side/2 + p·side/R, …], i.e. u = cx − side/2 + (p + ½)·side/R.
"""

from __future__ import annotations

import cv2
import numpy as np

from chore_eval.geometry.camera import KINECT_COLOR_FX
from chore_eval.geometry.masks import mask_box

#: CHORE's crop side in BEHAVE's 2048 × 1536 colour space; scaled to other image sizes.
CROP_SIDE_AT_2048 = 1200.0
REFERENCE_WIDTH = 2048


def base_crop_side(image_width: int, side_at_2048: float = CROP_SIDE_AT_2048) -> float:
    """Crop side in pixels: ``side_at_2048`` (1200 px) scaled to a BEHAVE-shaped image ``image_width``
    wide (the training crops)."""
    return side_at_2048 * image_width / REFERENCE_WIDTH


def camera_crop_side(K: np.ndarray, side_at_2048: float = CROP_SIDE_AT_2048) -> float:
    """The training crop's side for a camera of intrinsics ``K`` (3, 3): ``side_at_2048`` pixels of Kinect
    1's 2048-pixel colour view at the focal length of ``K`` (side · fx / 979.784), so that a body at a
    given depth fills the crop as it fills the training crops. The same as :func:`base_crop_side` for
    Kinect 1's views and every ``chore-synth`` view; for a photo under CHORE's camera rule (fx =
    979.784 / s) the release's 1200 / s of ``data/test_data.py``, whatever the photo's shape; with a
    user's intrinsics it follows their focal length."""
    return side_at_2048 * float(np.asarray(K)[0, 0]) / KINECT_COLOR_FX


def training_crop(
    person_mask: np.ndarray, object_mask: np.ndarray, side_at_2048: float = CROP_SIDE_AT_2048
) -> np.ndarray:
    """(3,) float64 [cx, cy, side] in original pixels: a square of ``side_at_2048 · W / 2048`` pixels
    around the centre of the union of the two (H, W) masks' bounding boxes.

    Raises ValueError when both masks are empty or their shapes differ.
    """
    if np.shape(person_mask) != np.shape(object_mask):
        raise ValueError(
            f"person mask {np.shape(person_mask)} and object mask {np.shape(object_mask)} differ"
        )
    boxes = [box for box in (mask_box(person_mask), mask_box(object_mask)) if box is not None]
    if not boxes:
        raise ValueError("person and object masks are both empty")
    x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
    x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
    side = base_crop_side(np.shape(person_mask)[1], side_at_2048)
    return np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0, side])


def to_crop_pixels(uv: np.ndarray, crop: np.ndarray, resolution: int) -> np.ndarray:
    """Map (..., 2) original-image pixels to pixels of the ``resolution`` × ``resolution`` crop (same
    convention)."""
    cx, cy, side = (float(c) for c in crop)
    factor = resolution / side
    origin = np.array([cx - side / 2.0, cy - side / 2.0])
    return (np.asarray(uv, dtype=np.float64) - origin) * factor - 0.5


def _crop_channel(image: np.ndarray, crop: np.ndarray, resolution: int, interpolation: int) -> np.ndarray:
    """Resample a (H, W[, C]) uint8 image into the (R, R[, C]) crop; outside the image is zero.

    When the crop shrinks the image, the image is first reduced with INTER_AREA (anti-aliasing),
    so the final warp is close to 1:1.
    """
    cx, cy, side = (float(c) for c in crop)
    extent_x = extent_y = side  # the crop's size in source pixels, per axis
    if resolution < side:
        height, width = image.shape[:2]
        size = (max(1, round(width * resolution / side)), max(1, round(height * resolution / side)))
        fx, fy = size[0] / width, size[1] / height
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        cx, cy, extent_x, extent_y = fx * (cx + 0.5) - 0.5, fy * (cy + 0.5) - 0.5, side * fx, side * fy
    step_x, step_y = extent_x / resolution, extent_y / resolution
    # Inverse map: crop pixel (p, q) -> source (step_x·p + b_x, step_y·q + b_y).
    matrix = np.array(
        [
            [step_x, 0.0, cx - extent_x / 2.0 + 0.5 * step_x],
            [0.0, step_y, cy - extent_y / 2.0 + 0.5 * step_y],
        ]
    )
    return cv2.warpAffine(
        image,
        matrix,
        (resolution, resolution),
        flags=interpolation | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )


def network_input(
    rgb: np.ndarray,
    person_mask: np.ndarray,
    object_mask: np.ndarray,
    crop: np.ndarray,
    resolution: int = 512,
) -> np.ndarray:
    """(5, R, R) uint8 network input: RGB with the background (outside both masks) zeroed, then the
    person mask and the object mask as 0/255. Divide by 255 for CHORE's input (RGB/255, masks 0/1).

    ``rgb`` is (H, W, 3) uint8, masks (H, W) bool, ``crop`` [cx, cy, side] in original pixels.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"colour image must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if np.shape(person_mask) != rgb.shape[:2] or np.shape(object_mask) != rgb.shape[:2]:
        raise ValueError(
            f"mask sizes {np.shape(person_mask)}, {np.shape(object_mask)} differ from the image "
            f"{rgb.shape[:2]}"
        )
    if resolution < 1:
        raise ValueError(f"resolution must be positive, got {resolution}")
    # Only the part of the image the crop covers (plus an interpolation margin) is processed.
    cx, cy, side = (float(c) for c in crop)
    height, width = rgb.shape[:2]
    x0, y0 = max(0, int(np.floor(cx - side / 2)) - 2), max(0, int(np.floor(cy - side / 2)) - 2)
    x1, y1 = min(width, int(np.ceil(cx + side / 2)) + 3), min(height, int(np.ceil(cy + side / 2)) + 3)
    if x1 <= x0 or y1 <= y0:  # the crop lies outside the image
        return np.zeros((5, resolution, resolution), dtype=np.uint8)
    rgb = rgb[y0:y1, x0:x1]
    person = np.asarray(person_mask, dtype=bool)[y0:y1, x0:x1]
    obj = np.asarray(object_mask, dtype=bool)[y0:y1, x0:x1]
    crop = np.array([cx - x0, cy - y0, side])
    union = (person | obj).view(np.uint8)
    masked = cv2.bitwise_and(rgb, rgb, mask=union)  # background zeroed (cv2: ~10x np.where here)
    masks = cv2.merge([person.view(np.uint8), obj.view(np.uint8)]) * np.uint8(255)
    rgb_crop = _crop_channel(masked, crop, resolution, cv2.INTER_LINEAR)
    _, mask_crop = cv2.threshold(_crop_channel(masks, crop, resolution, cv2.INTER_LINEAR), 127, 255,
                                 cv2.THRESH_BINARY)  # >= 128 → 255, else 0
    person_crop, object_crop = cv2.split(mask_crop)
    # RGB zeroed where neither mask is set, then the five planes (cv2: ~10x numpy's .all(axis=-1) here).
    rgb_crop = cv2.bitwise_and(rgb_crop, rgb_crop, mask=cv2.bitwise_or(person_crop, object_crop))
    out = np.empty((5, resolution, resolution), dtype=np.uint8)
    for index, plane in enumerate((*cv2.split(rgb_crop), person_crop, object_crop)):
        out[index] = plane
    return out
