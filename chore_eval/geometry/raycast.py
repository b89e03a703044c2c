"""The toolkit's one ray caster: Open3D ``RaycastingScene`` over triangle meshes, one ray per pixel centre.

Used by ``chore-synth`` (colour, depth and masks of the synthetic views) and by the pictures of
predictions (overlays, side views). CPU only, no OpenGL context. Rays come from a pinhole camera in the
OpenCV convention (x right, y down, z forward); their directions have unit z in the camera frame, so a
hit distance *is* the depth along the optical axis (metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

#: Open3D's geometry/primitive id of a ray that hits nothing.
MISS = np.iinfo(np.uint32).max


def mesh_scene(parts: list[tuple[np.ndarray, np.ndarray]]) -> o3d.t.geometry.RaycastingScene:
    """A scene of (vertices (V, 3), faces (F, 3)) meshes; geometry id i is ``parts[i]``."""
    scene = o3d.t.geometry.RaycastingScene()
    for v, f in parts:
        scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),
                            o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)))
    return scene


_DIRECTIONS: dict[tuple, np.ndarray] = {}


def camera_directions(K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H·W, 3) float32 camera-frame ray directions (x, y, 1) through every pixel centre (cached).
    ``size`` is (W, H); pixel (u, v) has its centre at (u, v)."""
    key = (np.asarray(K, dtype=np.float64).tobytes(), tuple(size))
    if key not in _DIRECTIONS:
        w, h = size
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
        if len(_DIRECTIONS) > 2:
            _DIRECTIONS.clear()
        _DIRECTIONS[key] = d.reshape(-1, 3).astype(np.float32)
    return _DIRECTIONS[key]


def camera_rays(K: np.ndarray, size: tuple[int, int], cam_R: np.ndarray | None = None,
                cam_t: np.ndarray | None = None) -> np.ndarray:
    """(H·W, 6) float32 rays (origin, direction) in the scene frame through every pixel centre;
    directions have unit z in the camera frame. ``cam_R``, ``cam_t``: camera-to-scene transform
    (default identity: the scene is given in the camera frame)."""
    d = camera_directions(K, size)
    rays = np.empty((len(d), 6), dtype=np.float32)
    rays[:, :3] = 0.0 if cam_t is None else np.asarray(cam_t, dtype=np.float32)
    if cam_R is None:
        rays[:, 3:] = d
    else:
        # einsum, not @: numpy's matmul is very slow for (N, 3) x (3, 3) on some BLAS builds.
        rays[:, 3:] = np.einsum("nj,ij->ni", d, np.asarray(cam_R, dtype=np.float32))
    return rays


@dataclass
class PixelHits:
    """What the ray of each pixel hit, as (H, W) arrays: ``geometry`` id (:data:`MISS` on a miss),
    ``primitive`` (triangle) id, ``depth`` (metres along z; inf on a miss), ``normal`` (H, W, 3) unit face
    normal turned towards the camera (zero on a miss)."""

    geometry: np.ndarray
    primitive: np.ndarray
    depth: np.ndarray
    normal: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """(H, W) bool: the ray hit a mesh."""
        return self.geometry != MISS


def cast_pixels(scene: o3d.t.geometry.RaycastingScene, K: np.ndarray, size: tuple[int, int]) -> PixelHits:
    """Cast one ray per pixel centre of a camera at the origin of ``scene``'s frame (camera frame)."""
    w, h = size
    rays = camera_rays(K, size)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    geometry = ans["geometry_ids"].numpy()
    normal = ans["primitive_normals"].numpy()
    # Face normals towards the camera (meshes of unknown winding are shaded the same from both sides).
    normal *= np.where(np.einsum("ij,ij->i", normal, rays[:, 3:]) > 0, -1.0, 1.0).astype(np.float32)[:, None]
    return PixelHits(geometry=geometry.reshape(h, w), primitive=ans["primitive_ids"].numpy().reshape(h, w),
                     depth=ans["t_hit"].numpy().reshape(h, w), normal=normal.reshape(h, w, 3))
