"""Seeded, area-weighted sampling of points on triangle meshes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) areas of the triangles of a (V, 3) / (F, 3) mesh, in squared units of the vertices."""
    tri = vertices[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    # The cross product and its norm written out: np.cross's arithmetic in the same order (same bits),
    # without its generic axis handling (1.4x cheaper on a 27 000-face body).
    cx = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    cy = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    cz = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    return 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


@dataclass(frozen=True)
class SurfaceSamples:
    """``count`` points drawn on a mesh: (count, 3) ``points``, (count,) ``face_ids`` and (count, 3)
    barycentric ``weights`` (points = weights · the face's corners)."""

    points: np.ndarray
    face_ids: np.ndarray
    weights: np.ndarray

    def on(self, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
        """(count, 3) points with the same faces and barycentric weights on another (V, 3) vertex set of
        the same topology ``faces``."""
        corners = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)[self.face_ids]]
        return np.einsum("nk,nkd->nd", self.weights, corners)


class MeshSampler:
    """Area-weighted sampling of one (V, 3) / (F, 3) mesh, for many draws: the face areas and their
    cumulative distribution are computed once (a third of a draw's cost on a body mesh).

    A draw takes 3·count uniforms from ``rng`` (one per face choice, two per barycentric pair), whatever
    the mesh, and gives the bits of ``rng.choice(F, count, p=areas / areas.sum())`` followed by the
    barycentric draws: the same ``rng`` state, the same points.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, areas: np.ndarray | None = None) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        areas = face_areas(self.vertices, self.faces) if areas is None else areas
        total = areas.sum()
        if not np.isfinite(total) or total <= 0:
            raise ValueError("cannot sample a mesh with zero or non-finite surface area")
        # numpy's Generator.choice with p, step by step (its checks done once, not per draw)
        self._cdf = (areas / total).cumsum()
        self._cdf /= self._cdf[-1]

    def sample(self, count: int, rng: np.random.Generator) -> SurfaceSamples:
        """``count`` points uniform by area (see the class docstring for the random draws)."""
        face_ids = self._cdf.searchsorted(rng.random(count), side="right")
        r1 = np.sqrt(rng.random(count))
        r2 = rng.random(count)
        tri = self.vertices[self.faces[face_ids]]
        weights = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)  # barycentric, uniform on the triangle
        return SurfaceSamples(np.einsum("nk,nkd->nd", weights, tri), face_ids, weights)


def sample_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    count: int,
    rng: np.random.Generator,
    areas: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``count`` points uniformly by area on a mesh.

    Returns (count, 3) float64 points and (count,) face ids. Same ``rng`` state, same points.
    ``areas``: the mesh's :func:`face_areas`, when the caller samples the same mesh several times
    (computing them is a third of the cost); :class:`MeshSampler` keeps them, and returns the weights too.
    """
    samples = MeshSampler(vertices, faces, areas).sample(count, rng)
    return samples.points, samples.face_ids
