"""The three training-frame variants of CHORE (the paper's depth-aware scaling and the two variants
of its ablation table), shared by ``chore-prep``, training and the fitter.

Every variant is a similarity ``v ↦ scale·v + shift`` applied to points in a view's colour camera frame
(metres, x right, y down, z forward):

- ``depth-aware``: ``scale = z0 / z_centre`` about the camera centre, ``shift = 0``. Every point keeps
  its pixel (u = fx·x/z + cx is invariant under x, y, z ↦ s·x, s·y, s·z) while the body centre moves to
  depth z0.
- ``direct-perspective``: identity (the original meshes).
- ``weak-perspective``: a pure translation along the optical axis, ``shift = (0, 0, z0 − z_centre)``,
  so the body centre sits at depth z0 while x and y are kept; projections change (the ablation's point).
"""

from __future__ import annotations

import numpy as np

DEPTH_AWARE = "depth-aware"
DIRECT_PERSPECTIVE = "direct-perspective"
WEAK_PERSPECTIVE = "weak-perspective"
VARIANTS: tuple[str, ...] = (DEPTH_AWARE, DIRECT_PERSPECTIVE, WEAK_PERSPECTIVE)
#: The projection the network uses for each variant's items (``ModelConfig.projection``).
VARIANT_PROJECTION: dict[str, str] = {
    DEPTH_AWARE: "perspective",
    DIRECT_PERSPECTIVE: "perspective",
    WEAK_PERSPECTIVE: "orthographic",
}

#: CHORE's reference depth of the body centre (metres).
DEFAULT_Z0 = 2.2
#: Items whose depth-aware scale falls outside this closed range are skipped (CHORE's rule).
DEFAULT_SCALE_RANGE = (0.6, 1.5)


def depth_aware_scale(body_center: np.ndarray, z0: float = DEFAULT_Z0) -> float:
    """s = z0 / z_centre for a (3,) body centre in the view frame (metres). Raises if z_centre ≤ 0."""
    z = float(np.asarray(body_center, dtype=np.float64).reshape(3)[2])
    if not np.isfinite(z) or z <= 0:
        raise ValueError(f"body centre depth {z:.4g} m is not in front of the camera")
    return z0 / z


def variant_transform(
    variant: str, body_center: np.ndarray, z0: float = DEFAULT_Z0
) -> tuple[float, np.ndarray]:
    """(scale, shift (3,) float64) of ``variant`` for a (3,) view-frame body centre, metres."""
    center = np.asarray(body_center, dtype=np.float64).reshape(3)
    if variant == DEPTH_AWARE:
        return depth_aware_scale(center, z0), np.zeros(3)
    if variant == DIRECT_PERSPECTIVE:
        return 1.0, np.zeros(3)
    if variant == WEAK_PERSPECTIVE:
        depth_aware_scale(center, z0)  # same validity rule as the other variants
        return 1.0, np.array([0.0, 0.0, z0 - center[2]])
    raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")


def apply_transform(points: np.ndarray, scale: float, shift: np.ndarray) -> np.ndarray:
    """(..., 3) float64 points mapped by v ↦ scale·v + shift."""
    return scale * np.asarray(points, dtype=np.float64) + np.asarray(shift, dtype=np.float64)


def scale_skip_reason(scale: float, scale_range: tuple[float, float] = DEFAULT_SCALE_RANGE) -> str | None:
    """The manifest reason when a depth-aware ``scale`` breaks the skip rule, else None."""
    low, high = scale_range
    if scale < low or scale > high:
        return f"depth-aware scale {scale:.3f} outside [{low:g}, {high:g}]"
    return None


def parse_variants(text: str) -> list[str]:
    """``"all"`` or a comma-separated list of variant names → list in canonical order."""
    if text == "all":
        return list(VARIANTS)
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in VARIANTS]
    if unknown or not names:
        raise ValueError(
            f"unknown variant {', '.join(unknown) or text!r}; expected all or {', '.join(VARIANTS)}"
        )
    return [name for name in VARIANTS if name in names]
