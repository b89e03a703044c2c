"""Bounding boxes of binary image masks, in OpenCV pixel coordinates (pixel (i, j) centred at u = i,
v = j). A pixel is in the mask where its value is above 0.5 (bool, 0/1 and 0/255 masks alike)."""

from __future__ import annotations

import numpy as np

__all__ = ["mask_box", "mask_bbox", "mask_box_center"]


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x_min, y_min, x_max, y_max) inclusive pixel indices of a (H, W) mask, None when empty."""
    mask = np.asarray(mask)
    mask = mask if mask.dtype == bool else mask > 0.5
    cols = np.flatnonzero(mask.any(axis=0))
    if cols.size == 0:
        return None
    rows = np.flatnonzero(mask.any(axis=1))
    return int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])


def mask_bbox(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """(u0, v0, u1, v1) box of a (H, W) mask through the outer pixel edges (:func:`mask_box` ± ½
    pixel, the box a silhouette covers), None when empty."""
    box = mask_box(mask)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    return x0 - 0.5, y0 - 0.5, x1 + 0.5, y1 + 0.5


def mask_box_center(mask: np.ndarray) -> tuple[int, int] | None:
    """CHORE's integer box centre ``(bmin + bmax) // 2`` of a (H, W) mask, ``bmax`` one past the last
    pixel (``x0 + x1_inclusive + 1``), in pixels; None when the mask is empty."""
    box = mask_box(mask)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    return (x0 + x1 + 1) // 2, (y0 + y1 + 1) // 2
