"""The fit frame of each network variant: the camera the fields live in, and the way back to the real one.

``docs/fitter.md#the-fit-frame-of-each-variant``. The network's fields live in a frame that depends on the
variant it was trained on:

- depth-aware: crop zoomed to side r·S, queried with ``K_eff`` + (cc, r·S); fit in CHORE's virtual
  frame; 2D through ``K_eff``; back to the real camera by the rigid ``t_fix``;
- direct-perspective: crop side S, queried with K + (cc, S); fit in the real camera frame; 2D through
  K; nothing to map back;
- weak-perspective: crop side S, orthographic query at z0 (u = fx·x/z0 + cx, also for 2D terms); fit in
  the real frame translated in z; back by (0, 0, z0/r − z0).

In the virtual frame a body of metric size sits near depth z0, and a point p projects through ``K_eff``
onto its real image pixel (``chore_eval.model.pixel_features`` explains the camera). :func:`map_back`
returns the rigid translation that carries a fit to the real camera: it keeps the metric size, so the
pose, shape, rotation and contacts stay valid, and it is exact at the body centre's depth. Off that
depth a point at image offset o from the centre moves by about ``o·Δz·|1/z0 − 1/z_real|`` (second order):
for a body at 3.1 m (r = 0.71) about 1 % of its image height at the feet, 5 px at 2048 wide.
:func:`map_to_fit` is its inverse, used to put GT geometry into the fit frame (oracle fields).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from chore_eval.geometry.camera import backproject, project
from chore_eval.model.inputs import PreparedView
from chore_eval.model.pixel_features import virtual_intrinsics
from chore_eval.model.variants import (
    DEFAULT_Z0,
    DEPTH_AWARE,
    DIRECT_PERSPECTIVE,
    VARIANT_PROJECTION,
    VARIANTS,
    WEAK_PERSPECTIVE,
)


@dataclass(frozen=True)
class FitCamera:
    """The camera of one view's fit (pixels of the real image, metres).

    ``K`` (3, 3) the view's intrinsics; ``K_eff`` (3, 3) the query/projection intrinsics (``K`` for the
    direct and weak variants); ``crop`` (3,) [cx, cy, side] the crop that was cut (side r·S for
    depth-aware, S otherwise); ``base_side`` S; ``ratio`` r, the crop rule's zoom; ``variant``; ``z0``.
    """

    K: np.ndarray
    K_eff: np.ndarray
    crop: np.ndarray
    base_side: float
    ratio: float
    variant: str = DEPTH_AWARE
    z0: float = DEFAULT_Z0

    @property
    def orthographic(self) -> bool:
        return VARIANT_PROJECTION[self.variant] == "orthographic"

    @property
    def crop_side(self) -> float:
        """Side of the crop actually cut (pixels of the real image)."""
        return float(self.crop[2])

    def to_dict(self) -> dict:
        """JSON-ready record (for ``k<view>.chore.json``)."""
        return {"K": self.K.tolist(), "K_eff": self.K_eff.tolist(), "crop": self.crop.tolist(),
                "base_side": self.base_side, "ratio": self.ratio, "variant": self.variant, "z0": self.z0}


def fit_camera(K: np.ndarray, crop: np.ndarray, base_side: float, variant: str = DEPTH_AWARE,
               z0: float = DEFAULT_Z0, ratio: float | None = None) -> FitCamera:
    """The :class:`FitCamera` of a view cut with ``crop`` = [cx, cy, side].

    Depth-aware: r = side/base_side and ``K_eff`` the virtual intrinsics. Direct and weak: the crop must
    have the base side (no zoom) and ``ratio`` is the crop rule's r (the weak variant's depth placement
    needs it; 1 when not given).
    """
    if variant not in VARIANT_PROJECTION:
        raise ValueError(f"unknown variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    crop = np.asarray(crop, dtype=np.float64).reshape(3)
    if not (base_side > 0 and crop[2] > 0):
        raise ValueError(f"crop side {crop[2]} and base side {base_side} must be positive")
    if variant == DEPTH_AWARE:
        r = crop[2] / base_side
        if ratio is not None and not np.isclose(ratio, r, rtol=1e-6):
            raise ValueError(f"depth-aware crop side {crop[2]} / base side {base_side} != ratio {ratio}")
        return FitCamera(K, virtual_intrinsics(K, crop[:2], r), crop, float(base_side), float(r), variant, z0)
    if not np.isclose(crop[2], base_side, rtol=1e-6):
        raise ValueError(f"a {variant} view is never zoomed: crop side {crop[2]} != base side {base_side}")
    return FitCamera(K, K.copy(), crop, float(base_side), float(1.0 if ratio is None else ratio), variant, z0)


def project_uv(camera: FitCamera, points: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
    """(..., 3) fit-frame points → (..., 2) real image pixels (numpy or torch, differentiable)."""
    K = camera.K_eff
    if not isinstance(points, np.ndarray):
        K = torch.as_tensor(K, dtype=points.dtype, device=points.device)
    if camera.orthographic:
        return points[..., :2] / camera.z0 * K[[0, 1], [0, 1]] + K[[0, 1], [2, 2]]
    return project(points, K)


def map_back(camera: FitCamera, body_center_fit: np.ndarray) -> np.ndarray:
    """(3,) ``t_fix``: the translation that carries a fit whose body centre is ``body_center_fit``
    (fit frame, metres) to the real camera frame.

    Depth-aware: the centre's pixel u_c = π(K_eff·c_v) is lifted to depth c_v.z / r along the real
    ray, c_real = (c_v.z / r)·K⁻¹[u_c, 1], and t_fix = c_real − c_v. Weak: (0, 0, z0/r − z0). Direct: 0.
    """
    c = np.asarray(body_center_fit, dtype=np.float64).reshape(3)
    if camera.variant == DIRECT_PERSPECTIVE:
        return np.zeros(3)
    if camera.variant == WEAK_PERSPECTIVE:
        return np.array([0.0, 0.0, camera.z0 / camera.ratio - camera.z0])
    uv = project(c, camera.K_eff)
    return backproject(uv, c[2] / camera.ratio, camera.K) - c


def map_points_back(camera: FitCamera, points_fit: np.ndarray, t_fix: np.ndarray) -> np.ndarray:
    """(N, 3) fit-frame points → (N, 3) real-camera points, each on its own pixel's ray.

    Depth-aware: every point keeps the real pixel it projects to through ``K_eff`` and its depth moves by
    ``t_fix``'s z: the inverse of what a pixel-aligned network sees (its fields put a surface on the rays
    of the pixels showing it, at the depth relative to the body it predicts in metres). Equal to
    ``points + t_fix`` at the body centre. Off the centre's depth the rigid ``points + t_fix`` is off by
    about ``o·Δz·|1/z0 − 1/z_real|`` at image offset o (module docstring), which is small for a body but
    not for an object away from it: the fit frame shows an object 0.4–0.5 m in front of a body at
    2.7 m 0.92–0.94 times its size, its centre 3–5 cm off (synthetic train views). Direct and weak
    perspective: ``points + t_fix``.
    """
    points = np.asarray(points_fit, dtype=np.float64).reshape(-1, 3)
    t_fix = np.asarray(t_fix, dtype=np.float64).reshape(3)
    if camera.variant != DEPTH_AWARE:
        return points + t_fix
    return backproject(project(points, camera.K_eff), points[:, 2] + t_fix[2], camera.K)


def map_to_fit(camera: FitCamera, body_center_real: np.ndarray) -> np.ndarray:
    """(3,) translation carrying real-camera geometry whose body centre is ``body_center_real`` into the
    fit frame: the inverse of :func:`map_back` (``map_back(camera, c + t) = −t``)."""
    c = np.asarray(body_center_real, dtype=np.float64).reshape(3)
    if camera.variant == DIRECT_PERSPECTIVE:
        return np.zeros(3)
    if camera.variant == WEAK_PERSPECTIVE:
        return -map_back(camera, c)
    uv = project(c, camera.K)
    return backproject(uv, c[2] * camera.ratio, camera.K_eff) - c


def camera_from_view(view: PreparedView, z0: float = DEFAULT_Z0) -> FitCamera:
    """The :class:`FitCamera` of a test view made by ``chore_eval.model.inputs.prepare_test_view``."""
    return fit_camera(view.K, view.crop, view.base_side, view.variant, z0, ratio=view.ratio)
