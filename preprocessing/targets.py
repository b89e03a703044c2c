"""Assemble one item's training targets for one variant from its view-frame geometry (pure)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from chore_eval.geometry.pca import pca_axes
from chore_eval.model.variants import DEFAULT_Z0, apply_transform, variant_transform
from preprocessing.labels import object_offset, point_targets
from preprocessing.queries import (
    DEFAULT_BOX,
    DEFAULT_COUNTS,
    DEFAULT_SIGMAS,
    DEFAULT_UNIFORM_FRACTION,
    concatenate_meshes,
    sample_query_points,
)


@dataclass(frozen=True)
class ViewGeometry:
    """Ground truth of one item in its view's colour camera frame (metres).

    human_vertices (V, 3), human_faces (F, 3), part_labels (V,) 0..13, object_vertices (W, 3),
    object_faces (G, 3), body_center (3,) mid-hip point, object_rotation (3, 3) template rotation.
    """

    human_vertices: np.ndarray
    human_faces: np.ndarray
    part_labels: np.ndarray
    object_vertices: np.ndarray
    object_faces: np.ndarray
    body_center: np.ndarray
    object_rotation: np.ndarray


@dataclass(frozen=True)
class QuerySettings:
    """How query points are drawn (defaults: the CHORE release's sigmas, counts and box)."""

    counts: tuple[int, ...] = DEFAULT_COUNTS
    sigmas: tuple[float, ...] = DEFAULT_SIGMAS
    box: tuple[tuple[float, float], ...] = DEFAULT_BOX
    uniform_fraction: float = DEFAULT_UNIFORM_FRACTION


def transformed_meshes(
    geometry: ViewGeometry, variant: str, z0: float = DEFAULT_Z0
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """(scale, shift, human vertices, object vertices) of ``variant``, vertices mapped v ↦ scale·v + shift."""
    scale, shift = variant_transform(variant, geometry.body_center, z0)
    return (
        scale,
        shift,
        apply_transform(geometry.human_vertices, scale, shift),
        apply_transform(geometry.object_vertices, scale, shift),
    )


def variant_targets(
    geometry: ViewGeometry,
    variant: str,
    rng: np.random.Generator,
    z0: float = DEFAULT_Z0,
    queries: QuerySettings = QuerySettings(),  # noqa: B008 (frozen dataclass, immutable default)
) -> dict[str, np.ndarray]:
    """The point and pose targets of one item in ``variant``'s frame (item keys except crop/image/K).

    Query points: on the union of both meshes, drawn with ``rng`` (pass a fresh per-item Generator for
    each variant so that every variant sees the same random stream). UDFs are exact point-to-triangle
    distances; ``parts`` is the label of the nearest body vertex.
    """
    scale, shift, human, obj = transformed_meshes(geometry, variant, z0)
    view_vertices, faces = concatenate_meshes(
        [(geometry.human_vertices, geometry.human_faces), (geometry.object_vertices, geometry.object_faces)]
    )
    points, point_set = sample_query_points(
        view_vertices,
        faces,
        rng,
        counts=queries.counts,
        sigmas=queries.sigmas,
        box=queries.box,
        uniform_fraction=queries.uniform_fraction,
        scale=scale,
        shift=shift,
    )
    points = points.astype(np.float32)  # targets are computed for exactly the stored coordinates
    body_center = scale * np.asarray(geometry.body_center, dtype=np.float64) + shift
    return {
        "points": points,
        **point_targets(
            points, human, geometry.human_faces, geometry.part_labels, obj, geometry.object_faces
        ),
        "point_set": point_set,
        "sigmas": np.asarray(queries.sigmas, dtype=np.float64),
        "scale": np.float64(scale),
        "shift": shift,
        "body_center": body_center,
        "object_offset": object_offset(obj, body_center),
        "object_rotation": np.asarray(geometry.object_rotation, dtype=np.float64),
        "pca_axes": pca_axes(obj),
    }


def parse_counts(text: str | Sequence[int]) -> tuple[int, ...]:
    """``"10000,49000,50000"`` → (10000, 49000, 50000); each count a non-negative integer."""
    parts = text.split(",") if isinstance(text, str) else list(text)
    try:
        counts = tuple(int(str(p).strip()) for p in parts)
    except ValueError:
        raise ValueError(f"point counts must be comma-separated integers, got {text!r}") from None
    if not counts or any(c < 0 for c in counts) or sum(counts) == 0:
        raise ValueError(f"point counts must be non-negative with a positive total, got {text!r}")
    return counts
