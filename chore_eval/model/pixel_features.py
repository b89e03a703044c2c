"""Pixel-aligned feature sampling: camera-frame points → crop coordinates → bilinear feature lookup.

Crop convention. A crop is (cx, cy, side) in pixels of the original image, in OpenCV's continuous
pixel coordinates (pixel j's centre at u = j). The square covers u ∈ [cx − side/2, cx + side/2] and
v likewise, and is resized to R×R: crop pixel i's centre is u = cx − side/2 + (i + 0.5)·side/R.
A point's normalised crop coordinate a = (u − (cx − side/2)) / side lies in [0, 1] inside the crop
and maps to ``grid_sample``'s [−1, 1] with ``align_corners=False`` as g = 2a − 1. Preprocessing
(image crops) and the test-time crop follow the same rule.

Test-time virtual camera (depth-aware variant, ``docs/fitter.md#the-virtual-camera``). At test time
the crop is zoomed by the ratio r = crop_side_at_test_time / base_crop_side so that the person appears as
a body of metric size at depth z0, but CHORE projects query points as if the crop still had the base side
S (the zoomed crop is *treated* as a crop of side S). A point p of this virtual frame lands on the real
image pixel u = cc + r·(π_K(p) − cc), with cc the crop centre; that is the projection by the effective
intrinsics ``K_eff = virtual_intrinsics(K, cc, r)``, and ``crop_grid(p, K_eff, (cc, r·S))`` equals
``crop_grid(p, K, (cc, S))``. Passing (K, (cc, r·S)) instead would give an effective focal length f/r and
stretch every reconstruction by r sideways.

Projection: ``perspective`` is the pinhole u = fx·x/z + cx (depth-aware and direct-perspective
variants); ``orthographic`` is the weak-perspective variant u = fx·x/z0 + cx, i.e. orthographic with
the scale fx/z0 the person has at depth z0.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from chore_eval.geometry.camera import project
from chore_eval.model.variants import DEFAULT_Z0

_MIN_DEPTH = 1e-3  # metres; points nearer than this (or behind the camera) count as outside


def project_points(
    points: torch.Tensor, K: torch.Tensor, projection: str = "perspective", z0: float = DEFAULT_Z0
) -> torch.Tensor:
    """(B, N, 3) camera-frame points (metres) and (B, 3, 3) intrinsics → (B, N, 2) pixels."""
    if projection == "perspective":
        z = points[..., 2:3]
        safe = torch.where(z.abs() < _MIN_DEPTH, torch.full_like(z, _MIN_DEPTH), z)
        points = torch.cat([points[..., :2], safe], dim=-1)
    elif projection == "orthographic":
        points = torch.cat([points[..., :2], torch.full_like(points[..., 2:3], z0)], dim=-1)
    else:
        raise ValueError(f"unknown projection {projection!r}")
    return project(points, K[:, None])


def virtual_intrinsics(K: np.ndarray, crop_center: np.ndarray, ratio: float) -> np.ndarray:
    """(3, 3) float64 ``K_eff`` of the test-time virtual camera (module docstring): focal lengths ×r and
    principal point cc + r·(c − cc), so ``project(p, K_eff) = cc + r·(project(p, K) − cc)``."""
    K = np.asarray(K, dtype=np.float64)
    cc = np.asarray(crop_center, dtype=np.float64).reshape(2)
    out = K.copy()
    out[:2, :2] *= ratio
    out[:2, 2] = cc + ratio * (K[:2, 2] - cc)
    return out


def crop_grid(
    points: torch.Tensor,
    K: torch.Tensor,
    crop: torch.Tensor,
    projection: str = "perspective",
    z0: float = DEFAULT_Z0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalised ``grid_sample`` coordinates (B, N, 2) in [−1, 1] and an (B, N) inside-the-crop mask.

    ``crop`` is (B, 3) [cx, cy, side] in original-image pixels (see the module docstring).
    """
    uv = project_points(points, K, projection, z0)
    corner = crop[:, None, :2] - crop[:, None, 2:3] / 2
    a = (uv - corner) / crop[:, None, 2:3]
    inside = ((a >= 0) & (a <= 1)).all(dim=-1)
    if projection == "perspective":
        inside = inside & (points[..., 2] > _MIN_DEPTH)
    return 2 * a - 1, inside


def sample_features(
    feature_map: torch.Tensor, grid: torch.Tensor, align_corners: bool = False
) -> torch.Tensor:
    """Bilinear samples (B, N, C) of a (B, C, H, W) map at (B, N, 2) grid coordinates (zero outside).

    ``align_corners=False`` (the toolkit's networks) reads g = ±1 at the map's outer edges, as the crop
    convention above says; ``True`` (``ModelConfig.sample_align_corners``, the CHORE release's networks)
    reads it at the centres of the corner cells, up to half a feature cell nearer the centre.
    """
    sampled = F.grid_sample(
        feature_map, grid[:, :, None, :], mode="bilinear", padding_mode="zeros", align_corners=align_corners
    )
    return sampled.squeeze(-1).transpose(1, 2)
