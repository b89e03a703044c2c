"""Seeded, area-weighted sampling of points on triangle meshes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) areas of the triangles of a (V, 3) / (F, 3) mesh, in squared units of the vertices."""
    # The cross product and its norm written out on contiguous coordinate columns: np.cross's arithmetic
    # in the same order (same bits), without its generic axis handling or strided (F, 3, 3) corners
    # (about 2x cheaper on a 27 000-face body than on the gathered corners).
    x, y, z = np.asarray(vertices, dtype=np.float64).T.copy()
    i, j, k = np.asarray(faces).T.copy()
    e1x, e1y, e1z = x[j] - x[i], y[j] - y[i], z[j] - z[i]
    e2x, e2y, e2z = x[k] - x[i], y[k] - y[i], z[k] - z[i]
    cx = e1y * e2z - e1z * e2y
    cy = e1z * e2x - e1x * e2z
    cz = e1x * e2y - e1y * e2x
    return 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


#: Entries of ``_guide_table`` per CDF entry, at least (a power of two in all).
GUIDE_PER_ENTRY = 2
#: Steps of ``_search_right``'s linear walk before the stragglers are binary-searched.
GUIDE_STEPS = 8


def _guide_table(cdf: np.ndarray) -> np.ndarray:
    """(M,) ``guide[b] = cdf.searchsorted(b / M, side="right")`` for the non-decreasing (F,) ``cdf``, M a
    power of two ≥ ``GUIDE_PER_ENTRY``·F: ``cdf[i] <= b / M`` ⇔ ``ceil(cdf[i]·M) <= b``, exact because
    scaling by a power of two is, so a count of those ceilings gives the table in one pass."""
    size = 1 << max(10, int(np.ceil(np.log2(GUIDE_PER_ENTRY * len(cdf)))))
    counts = np.bincount(np.ceil(cdf * size).astype(np.int64), minlength=size + 1)
    return np.cumsum(counts[:size])


def _search_right(cdf: np.ndarray, guide: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``cdf.searchsorted(values, side="right")`` for (N,) ``values`` in [0, 1) and ``cdf[-1] == 1``, the
    same indices: start at the guide table's entry for each value's bucket (a lower bound, since the
    bucket starts at or below the value) and step past the CDF entries ≤ the value, rarely more than one
    or two; the few values still walking after ``GUIDE_STEPS`` steps (runs of zero-area faces) are
    binary-searched. About 5x cheaper than ``searchsorted`` over a 27 000-face body's CDF."""
    index = guide[(values * len(guide)).astype(np.int64)]
    walking = np.flatnonzero(cdf[index] <= values)
    for _ in range(GUIDE_STEPS):
        if not walking.size:
            return index
        index[walking] += 1
        walking = walking[cdf[index[walking]] <= values[walking]]
    index[walking] = cdf.searchsorted(values[walking], side="right")
    return index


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
        self._guide = _guide_table(self._cdf)

    def sample(self, count: int, rng: np.random.Generator) -> SurfaceSamples:
        """``count`` points uniform by area (see the class docstring for the random draws)."""
        face_ids = _search_right(self._cdf, self._guide, rng.random(count))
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
