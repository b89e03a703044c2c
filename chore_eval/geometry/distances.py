"""Exact point-to-mesh queries on the CPU through Open3D's ``RaycastingScene`` (a BVH).

One :class:`MeshQuery` per mesh; build it once, query many point batches. Queries use as many threads
as ``OMP_NUM_THREADS`` says (all cores when it is unset): the process pool sets it to 1 in its workers,
where Open3D's default of every core per worker would oversubscribe the machine. Distances are exact
point-to-triangle distances in the mesh's units (metres here), computed in float32 (errors up to about 1e-5 m
at metre-scale coordinates).
"""

from __future__ import annotations

import os

import numpy as np
import open3d as o3d


def _threads() -> int:
    """Open3D thread count for a query: ``OMP_NUM_THREADS`` when set, else 0 (all cores)."""
    try:
        return max(0, int(os.environ.get("OMP_NUM_THREADS", "0")))
    except ValueError:
        return 0


class MeshQuery:
    """BVH over one triangle mesh: unsigned/signed distance, closest points, ray casts."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(faces, dtype=np.uint32)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(self.vertices), o3d.core.Tensor(self.faces))

    @staticmethod
    def _tensor(points: np.ndarray) -> o3d.core.Tensor:
        return o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))

    def unsigned_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) float32 exact distances from (N, 3) points to the surface."""
        return self.scene.compute_distance(self._tensor(points), nthreads=_threads()).numpy()

    def signed_distance(self, points: np.ndarray, nsamples: int = 1) -> np.ndarray:
        """(N,) float32 distances, negative inside (needs a closed mesh; parity of ray crossings, majority
        vote over ``nsamples`` rays, an odd number)."""
        return self.scene.compute_signed_distance(
            self._tensor(points), nthreads=_threads(), nsamples=nsamples
        ).numpy()

    def inside(self, points: np.ndarray, nsamples: int = 1) -> np.ndarray:
        """(N,) bool: inside the mesh by the parity of ray crossings, majority vote over ``nsamples`` rays
        (an odd number): the sign :meth:`signed_distance` gives (negative ⇔ inside), without its
        distances (about 5x cheaper)."""
        occupancy = self.scene.compute_occupancy(self._tensor(points), nthreads=_threads(), nsamples=nsamples)
        return occupancy.numpy() > 0.5

    def closest_points(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) float32 closest surface points and (N,) int64 triangle ids."""
        ans = self.scene.compute_closest_points(self._tensor(points), nthreads=_threads())
        return ans["points"].numpy(), ans["primitive_ids"].numpy().astype(np.int64)

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray casts: (N,) hit distance along the (unnormalised) direction (inf on a miss), (N,) triangle id
        (−1 on a miss)."""
        rays = np.concatenate([np.reshape(origins, (-1, 3)), np.reshape(directions, (-1, 3))], axis=1)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)), nthreads=_threads())
        ids = ans["primitive_ids"].numpy().astype(np.int64)
        ids[ids == np.iinfo(np.uint32).max] = -1
        return ans["t_hit"].numpy(), ids


def nearest_vertex_on_face(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, face_ids: np.ndarray
) -> np.ndarray:
    """(N,) index of the vertex of face ``face_ids[i]`` nearest to ``points[i]``."""
    corners = faces[face_ids]  # (N, 3)
    d = np.linalg.norm(vertices[corners] - points[:, None, :], axis=2)
    return corners[np.arange(len(points)), d.argmin(axis=1)]
