"""Spatially coherent orderings of point sets.

BVH and KD-tree queries visit the same nodes for nearby points; querying points in Z-order (Morton
order) instead of random order keeps those nodes in cache. For chore-prep's 110 000 query points this
makes Open3D's exact distances about 1.3x and nearest-vertex searches about 1.7x faster.
"""

from __future__ import annotations

import numpy as np

MORTON_BITS = 10  # per axis: a 1024³ grid over the points' bounding box


def _spread_bits(values: np.ndarray) -> np.ndarray:
    """Insert two zero bits after each of the low 10 bits of (N,) uint32 ``values``."""
    x = values & np.uint32(0x3FF)
    x = (x | (x << np.uint32(16))) & np.uint32(0x030000FF)
    x = (x | (x << np.uint32(8))) & np.uint32(0x0300F00F)
    x = (x | (x << np.uint32(4))) & np.uint32(0x030C30C3)
    x = (x | (x << np.uint32(2))) & np.uint32(0x09249249)
    return x


def morton_codes(points: np.ndarray) -> np.ndarray:
    """(N,) uint32 Z-order codes (30 bits) of (N, 3) points on a 1024³ grid over their bounding box."""
    points = np.asarray(points).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, dtype=np.uint32)
    columns = np.ascontiguousarray(points.T)  # min/max over contiguous columns: ~10x numpy's axis=0 on (N, 3)
    low = columns.min(axis=1)
    extent = float((columns.max(axis=1) - low).max())
    cells = (points - low) * ((2**MORTON_BITS - 1) / extent if extent > 0 else 0.0)
    q = np.clip(cells, 0, 2**MORTON_BITS - 1).astype(np.uint32)
    x, y, z = (_spread_bits(q[:, axis]) for axis in range(3))
    return x | (y << np.uint32(1)) | (z << np.uint32(2))


def spatial_order(points: np.ndarray) -> np.ndarray:
    """(N,) permutation that sorts (N, 3) points into Z-order (the same for the same input)."""
    return np.argsort(morton_codes(points))


def z_ordered(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) ``points`` in Z-order and the (N,) permutation that put them there
    (``points[order]``); scatter per-point results back with ``out[order] = results``."""
    order = spatial_order(points)
    return points[order], order
