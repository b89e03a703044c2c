"""Query points for CHORE training items, as the CHORE release samples them.

Points are drawn on the concatenated human + object surface (area weighted), displaced by isotropic
Gaussian noise of one of three standard deviations, and each of the three sets also receives 1 % extra
points drawn uniformly in a fixed box of the item's frame. All coordinates are metres in the frame of
the meshes passed in (the variant's frame).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from chore_eval.geometry.sampling import MeshSampler

DEFAULT_SIGMAS: tuple[float, float, float] = (0.08, 0.02, 0.003)
DEFAULT_COUNTS: tuple[int, int, int] = (10_000, 49_000, 50_000)
#: (min, max) per axis, metres, in the variant's camera frame.
DEFAULT_BOX: tuple[tuple[float, float], ...] = ((-3.0, 3.0), (-0.9, 1.8), (0.2, 4.0))
DEFAULT_UNIFORM_FRACTION = 0.01


def concatenate_meshes(
    meshes: Sequence[tuple[np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray]:
    """Join (V_i, 3) / (F_i, 3) meshes into one (ΣV, 3) float64 / (ΣF, 3) int64 mesh."""
    vertices, faces, offset = [], [], 0
    for v, f in meshes:
        vertices.append(np.asarray(v, dtype=np.float64))
        faces.append(np.asarray(f, dtype=np.int64) + offset)
        offset += len(v)
    return np.concatenate(vertices), np.concatenate(faces)


def uniform_count(count: int, fraction: float = DEFAULT_UNIFORM_FRACTION) -> int:
    """Number of extra uniform box points a set of ``count`` noisy points receives."""
    return int(round(count * fraction))


def sample_query_points(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    counts: Sequence[int] = DEFAULT_COUNTS,
    sigmas: Sequence[float] = DEFAULT_SIGMAS,
    box: Sequence[Sequence[float]] = DEFAULT_BOX,
    uniform_fraction: float = DEFAULT_UNIFORM_FRACTION,
    scale: float = 1.0,
    shift: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Sample the query points of one item.

    For set i: ``counts[i]`` surface points + N(0, sigmas[i]²·I) noise, then ``round(uniform_fraction ·
    counts[i])`` points uniform in ``box`` ((3, 2) min/max per axis). Surface points are drawn on the
    given mesh and mapped by v ↦ scale·v + shift before the noise is added (so the same ``rng`` state
    gives corresponding points in every variant); noise and box are in the mapped frame.
    Returns (N, 3) float64 points and (N,) uint8 set indices, sets in order, N = Σ counts[i] + uniform.
    """
    if len(counts) != len(sigmas):
        raise ValueError(f"{len(counts)} point counts but {len(sigmas)} sigmas")
    if any(int(c) < 0 for c in counts) or any(float(s) < 0 for s in sigmas):
        raise ValueError("point counts and sigmas must be non-negative")
    box_array = np.asarray(box, dtype=np.float64).reshape(3, 2)
    low, high = box_array[:, 0], box_array[:, 1]
    chunks, labels = [], []
    sampler = MeshSampler(vertices, faces)  # face areas and their CDF once for the three sets
    for index, (count, sigma) in enumerate(zip(counts, sigmas, strict=True)):
        count = int(count)
        surface = sampler.sample(count, rng).points
        surface = scale * surface + (0.0 if shift is None else np.asarray(shift, dtype=np.float64))
        noisy = surface + rng.normal(scale=float(sigma), size=(count, 3))
        uniform = low + (high - low) * rng.random((uniform_count(count, uniform_fraction), 3))
        chunks += [noisy, uniform]
        labels.append(np.full(len(noisy) + len(uniform), index, dtype=np.uint8))
    return np.concatenate(chunks), np.concatenate(labels)
