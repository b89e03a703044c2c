"""Exact point-to-mesh queries on the CPU: FCPW's BVH for distances, Open3D's ``RaycastingScene`` for
the rest.

One :class:`MeshQuery` per mesh; build it once, query many point batches. Unsigned distances come from
FCPW (``fcpw``, MIT licence; a vectorised wide BVH, single-threaded): measured 1.5x (near the surface) to
2.6x (0.2-1 m away) cheaper per point than Open3D's ``compute_distance`` on chore-prep's points, same
values to float32 rounding (2.4e-7 m apart at most). Where no fcpw wheel exists (Linux aarch64) Open3D
answers. Open3D's queries (signed distance, inside test, closest points, ray casts) use as many threads
as ``OMP_NUM_THREADS`` says (all cores when it is unset): the process pool sets it to 1 in its workers,
where Open3D's default of every core per worker would oversubscribe the machine. Distances are exact
point-to-triangle distances in the mesh's units (metres here), computed in float32 (errors up to about
1e-5 m at metre-scale coordinates).
"""

from __future__ import annotations

import importlib.util
import operator
import os
from functools import cached_property

import numpy as np
import open3d as o3d

#: Whether FCPW is installed (it is a dependency wherever a wheel exists).
HAVE_FCPW = importlib.util.find_spec("fcpw") is not None
#: The cheapest engine for unsigned distances here (chore-prep's UDF targets use it). Everything else
#: keeps Open3D by default, so decisions at a threshold (contacts, chore-synth placement) keep their
#: exact float32 values.
FASTEST_ENGINE = "fcpw" if HAVE_FCPW else "open3d"
_DISTANCE = operator.attrgetter("d")  # FCPW returns a list of hit objects; this reads them at C speed
_NOT_FOUND = np.finfo(np.float32).max  # FCPW's distance where nothing lies within the search radius


def _threads() -> int:
    """Open3D thread count for a query: ``OMP_NUM_THREADS`` when set, else 0 (all cores)."""
    try:
        return max(0, int(os.environ.get("OMP_NUM_THREADS", "0")))
    except ValueError:
        return 0


class MeshQuery:
    """BVH over one triangle mesh: unsigned/signed distance, inside test, closest points, ray casts.

    ``engine`` answers :meth:`unsigned_distance`: ``"open3d"`` (default) or ``"fcpw"`` (see
    :data:`FASTEST_ENGINE`); the other queries are Open3D's. Each engine's BVH is built on first use.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, engine: str = "open3d") -> None:
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(faces, dtype=np.uint32)
        if engine not in ("fcpw", "open3d"):
            raise ValueError(f"unknown engine {engine!r}; choose fcpw or open3d")
        if engine == "fcpw" and not HAVE_FCPW:
            raise ValueError("engine 'fcpw' asked for but the fcpw package is not installed")
        self.engine = engine

    @cached_property
    def scene(self) -> o3d.t.geometry.RaycastingScene:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(self.vertices), o3d.core.Tensor(self.faces))
        return scene

    @cached_property
    def _fcpw_scene(self):  # noqa: ANN202 - fcpw.scene_3D, imported lazily (about 0.1 s)
        import fcpw

        scene = fcpw.scene_3D()
        scene.set_object_count(1)
        scene.set_object_vertices(np.asfortranarray(self.vertices), 0)
        scene.set_object_triangles(np.asfortranarray(self.faces.astype(np.int32)), 0)
        scene.build(fcpw.aggregate_type.bvh_surface_area, True)
        return scene

    @staticmethod
    def _tensor(points: np.ndarray) -> o3d.core.Tensor:
        return o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))

    def unsigned_distance(self, points: np.ndarray, upper_bound: np.ndarray | None = None) -> np.ndarray:
        """(N,) float32 exact distances from (N, 3) points to the surface.

        ``upper_bound`` (N,), optional: a distance no point's answer exceeds (e.g. its distance to one
        vertex). FCPW then prunes what lies beyond it (about 15 % cheaper on a body with nearest-vertex
        bounds); the values are the same, and a point whose bound proves wrong is searched again
        without one. Open3D ignores it.
        """
        if self.engine == "open3d":
            return self.scene.compute_distance(self._tensor(points), nthreads=_threads()).numpy()
        query = np.asfortranarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        radii = None
        if upper_bound is not None:
            # Slack for the float32 mesh and arithmetic (about 1e-7 of the coordinates), with room to spare.
            slack = 1e-4 * (1.0 + float(np.abs(self.vertices).max()))
            radii = np.square(np.asarray(upper_bound, dtype=np.float64).reshape(-1) * (1 + 1e-4) + slack)
        distances = self._fcpw_distances(query, radii)
        missed = ~(distances < _NOT_FOUND)
        if radii is not None and missed.any():  # nothing within a (wrong) bound: search those again
            distances[missed] = self._fcpw_distances(np.asfortranarray(query[missed]), None)
            missed = ~(distances < _NOT_FOUND)
        if missed.any():  # e.g. a mesh without a single triangle
            raise ValueError("fcpw returned non-finite distances (empty or broken mesh?)")
        return distances

    def _fcpw_distances(self, query: np.ndarray, squared_radii: np.ndarray | None) -> np.ndarray:
        """FCPW's distances for (N, 3) float32 Fortran-order points, within optional squared radii
        (:data:`_NOT_FOUND` or inf where nothing lies within)."""
        import fcpw

        if squared_radii is None:
            squared_radii = np.full(len(query), np.inf, np.float32)
        hits = fcpw.interaction_3D_list()
        self._fcpw_scene.find_closest_points(query, np.asarray(squared_radii, dtype=np.float32), hits)
        return np.fromiter(map(_DISTANCE, hits), dtype=np.float32, count=len(query))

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
