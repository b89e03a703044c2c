"""Seeded, area-weighted sampling of points on triangle meshes."""

from __future__ import annotations

import numpy as np


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) areas of the triangles of a (V, 3) / (F, 3) mesh, in squared units of the vertices."""
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def sample_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    count: int,
    rng: np.random.Generator,
    areas: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``count`` points uniformly by area on a mesh.

    Returns (count, 3) points (same dtype as ``vertices``, float64 at least) and (count,) face ids.
    Same ``rng`` state, same points. ``areas``: the mesh's :func:`face_areas`, when the caller samples
    the same mesh several times (computing them is a third of the cost).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    areas = face_areas(vertices, faces) if areas is None else areas
    total = areas.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError("cannot sample a mesh with zero or non-finite surface area")
    face_ids = rng.choice(len(faces), size=count, p=areas / total)
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    tri = vertices[faces[face_ids]]
    weights = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)  # barycentric, uniform on the triangle
    points = np.einsum("nk,nkd->nd", weights, tri)
    return points, face_ids
