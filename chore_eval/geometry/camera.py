"""Pinhole cameras in the OpenCV/Kinect convention (x right, y down, z forward; metres, pixels).

Every function works on numpy arrays and on torch tensors alike (only broadcasting arithmetic is used),
so preprocessing, fitting and evaluation share one projection.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np

Array = TypeVar("Array")

#: BEHAVE Kinect colour intrinsics at 2048×1536 (CHORE uses them for every view).
KINECT_COLOR_FX = 979.784
KINECT_COLOR_FY = 979.840
KINECT_COLOR_CX = 1018.952
KINECT_COLOR_CY = 779.486
KINECT_COLOR_SIZE = (2048, 1536)  # (width, height)


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The (3, 3) float64 pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def kinect_color_intrinsics(image_scale: float = 1.0) -> np.ndarray:
    """BEHAVE's Kinect colour intrinsics (3, 3) for an image resized by ``image_scale``."""
    return scale_intrinsics(
        intrinsics_matrix(KINECT_COLOR_FX, KINECT_COLOR_FY, KINECT_COLOR_CX, KINECT_COLOR_CY), image_scale
    )


def scale_intrinsics(K: np.ndarray, factor: float) -> np.ndarray:
    """Intrinsics (3, 3) of the same camera after resizing the image by ``factor``.

    Pixel centres follow OpenCV's resize: u' = factor·(u + 0.5) − 0.5.
    """
    K = np.array(K, dtype=np.float64)
    out = K.copy()
    out[0, 0] *= factor
    out[1, 1] *= factor
    out[0, 2] = factor * (K[0, 2] + 0.5) - 0.5
    out[1, 2] = factor * (K[1, 2] + 0.5) - 0.5
    return out


def project(points: Array, K: Array) -> Array:
    """Project (..., 3) camera-frame points with (3, 3) intrinsics to (..., 2) pixels: u = fx·x/z + cx.

    ``K`` may also be a batch (..., 3, 3) that broadcasts against the points' leading dimensions.
    """
    z = points[..., 2:3]
    xy = points[..., 0:2] / z
    return xy * K[..., [0, 1], [0, 1]] + K[..., [0, 1], [2, 2]]


def backproject(uv: Array, depth: Array, K: Array) -> Array:
    """Lift (..., 2) pixels with (...,) depths (metres along z) to (..., 3) camera-frame points."""
    x = (uv[..., 0] - K[0, 2]) / K[0, 0] * depth
    y = (uv[..., 1] - K[1, 2]) / K[1, 1] * depth
    if isinstance(uv, np.ndarray):
        return np.stack([x, y, depth * np.ones_like(x)], axis=-1)
    import torch

    return torch.stack([x, y, depth * torch.ones_like(x)], dim=-1)


def transform_points(points: Array, R: Array, t: Array) -> Array:
    """Apply p' = R·p + t to (..., 3) points with (3, 3) R and (3,) t."""
    return points @ R.T + t


def invert_rigid(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of p' = R·p + t: returns (Rᵀ, −Rᵀ·t)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    return R.T, -R.T @ t


#: Mean crop centre of BEHAVE's training views in 2048×1536 pixels (CHORE's release, data/test_data.py).
BEHAVE_MEAN_CROP_CENTER = (1008.0, 995.0)


def behave_resize_scale(size: tuple[int, int]) -> float:
    """CHORE's factor bringing an image of ``size`` (W, H) to BEHAVE's colour space: 2048/W for a
    landscape image (W > H), else 1536/H."""
    w, h = size
    return KINECT_COLOR_SIZE[0] / w if w > h else KINECT_COLOR_SIZE[1] / h


def chore_image_intrinsics(size: tuple[int, int], box_center: tuple[int, int]) -> np.ndarray:
    """The (3, 3) intrinsics CHORE assumes for an image that is not from BEHAVE, in its own pixels.

    CHORE's release (``data/test_data.py`` with ``use_mean_center``, as ``recon/recon_fit_coco.py`` and
    ``demo.py`` run it) resizes the image by s = :func:`behave_resize_scale` (pixel coordinates times s),
    shifts it so that the crop centre c = round(s·box_center) lands on the training set's mean crop
    centre m = :data:`BEHAVE_MEAN_CROP_CENTER`, and treats the result as a Kinect 1 colour image
    (:func:`kinect_color_intrinsics`). A pixel u of the image is therefore u' = s·u − c + m in the
    Kinect image, so in the image's own pixels the camera is f' = f/s, c' = (c_K − m + c)/s.
    ``box_center`` is the release's integer centre ``(bmin + bmax) // 2`` of the union of the person and
    object mask boxes (``bmax`` one past the last pixel).
    """
    s = behave_resize_scale(size)
    center = np.round(s * np.asarray(box_center, dtype=np.float64))
    shift = center - np.asarray(BEHAVE_MEAN_CROP_CENTER)
    return intrinsics_matrix(KINECT_COLOR_FX / s, KINECT_COLOR_FY / s, (KINECT_COLOR_CX + shift[0]) / s,
                             (KINECT_COLOR_CY + shift[1]) / s)
