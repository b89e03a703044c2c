"""Field queries for the fitter: one protocol, with the network or exact GT fields behind it.

A :class:`FieldQuery` maps (N, 3) fit-frame points (torch, metres) and the names of the decoder heads a
term needs (``udf``, ``parts``, ``rotation``, ``centers``) to a :class:`PointFields` record (the
predictor's: UDFs, part logits, rotation field, body centre and object offset, None for a head not
asked for), differentiable in the points. Two implementations:

- :func:`predictor_fields`: the trained network on one encoded view (what ``--method chore`` uses);
- :class:`OracleFields`: fields computed exactly from GT meshes already in the fit frame (Open3D BVH
  closest points for the UDFs and for the distance to each body part, the GT centres and rotation target
  everywhere), to test and benchmark the optimiser without a trained network.

:class:`CountingFields` wraps either and counts the point queries per head (``bench_fit``, the
``chore.json`` record).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from chore_eval.body.skeleton import NUM_PARTS
from chore_eval.geometry.distances import MeshQuery
from chore_eval.model.decoders import ALL_HEADS, check_heads
from chore_eval.model.predictor import ChorePredictor, EncodedView, PointFields

__all__ = ["ALL_HEADS", "ORACLE_PART_WIDTH", "CountingFields", "FieldQuery", "OracleFields", "PartDistances",
           "PointFields", "face_part_labels", "predictor_fields"]


class FieldQuery(Protocol):
    """Fields at (N, 3) fit-frame points; only ``heads`` are evaluated (the others are None)."""

    def __call__(self, points: torch.Tensor, heads: Collection[str] = ALL_HEADS) -> PointFields: ...


@dataclass
class _PredictorFields:
    predictor: ChorePredictor
    view: EncodedView
    all_heads: bool = False

    def __call__(self, points: torch.Tensor, heads: Collection[str] = ALL_HEADS) -> PointFields:
        out = self.predictor.query(self.view, points, heads=None if self.all_heads else heads)
        if out.inside.device == points.device:
            return out
        return PointFields(**{f.name: None if getattr(out, f.name) is None else getattr(out, f.name).to(
            points.device) for f in dataclasses.fields(out)})


def predictor_fields(predictor: ChorePredictor, view: EncodedView, all_heads: bool = False) -> FieldQuery:
    """The network's fields on an encoded view, returned on the device of the query points (the fit
    runs on the CPU, the network wherever the predictor is; gradients cross). ``all_heads`` evaluates
    all four decoders on every query (the release's cost; ``FitQuirks.all_heads``) and returns them."""
    return _PredictorFields(predictor, view, all_heads)


@dataclass
class CountingFields:
    """A :class:`FieldQuery` that counts what it is asked: ``points[head]`` points queried per head and
    ``calls`` queries, through to ``inner``."""

    inner: FieldQuery
    points: dict[str, int] = field(default_factory=lambda: {name: 0 for name in ALL_HEADS})
    calls: int = 0

    def __call__(self, points: torch.Tensor, heads: Collection[str] = ALL_HEADS) -> PointFields:
        out = self.inner(points, heads)
        self.calls += 1
        for name, value in (("udf", out.udf_human), ("parts", out.part_logits), ("rotation", out.rotation),
                            ("centers", out.body_center)):
            if value is not None:
                self.points[name] += int(points.shape[0])
        return out

    def snapshot(self) -> dict[str, int]:
        """Counts so far: per head, plus ``calls`` and ``points`` (points × heads evaluated)."""
        return {**self.points, "calls": self.calls, "points": sum(self.points.values())}


#: τ (metres) of the oracle's part logits −d_k/τ: the width over which the reference depth-aware
#: network's part probabilities change across a part boundary, fitted on its TRAIN views
#: (``reports/chore_fitter/oracle_part_width.py``, ``oracle_part_width.md``): the τ whose softmax is
#: nearest (cross-entropy) to the network's part probabilities at the points within the fitter's UDF
#: clamp (10 cm) of the body. A network cannot draw a sharper boundary than its features resolve.
ORACLE_PART_WIDTH = 0.0134


def face_part_labels(faces: np.ndarray, vertex_labels: np.ndarray) -> np.ndarray:
    """(F,) part of each triangle of (F, 3) ``faces``: the label two or three of its corners carry, the
    first corner's when all three differ (the parts' pieces then tile the surface without overlap)."""
    corners = np.asarray(vertex_labels)[np.asarray(faces)]
    return np.where(corners[:, 1] == corners[:, 2], corners[:, 1], corners[:, 0])


def _distances(points: torch.Tensor, closest: np.ndarray) -> torch.Tensor:
    """‖points − closest‖ over the last axis (closest held fixed): the exact distance to a surface whose
    closest points these are, with its gradient, the unit vector from the closest point."""
    diff = points - torch.as_tensor(closest, dtype=points.dtype, device=points.device)
    return (diff * diff).sum(dim=-1).clamp_min(1e-18).sqrt()


class PartDistances:
    """Exact distances (metres) from points to each part's piece of a labelled triangle mesh.

    ``vertices`` (V, 3), ``faces`` (F, 3), ``vertex_labels`` (V,) in 0..num_parts−1. Part k's piece is
    the faces :func:`face_part_labels` gives k (a part whose vertices win no face gets every face
    touching them); one Open3D BVH per piece. Calling it on (N, 3) torch points gives (N, num_parts)
    distances, differentiable in the points (exact almost everywhere), ``inf`` for a part without
    vertices. The nearest piece is the nearest vertex's part except within about half an edge of a
    part boundary.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, vertex_labels: np.ndarray,
                 num_parts: int = NUM_PARTS) -> None:
        labels = np.asarray(vertex_labels, dtype=np.int64)
        faces = np.asarray(faces, dtype=np.int64)
        if labels.shape != (len(vertices),):
            raise ValueError(f"{labels.shape} part labels for {len(vertices)} vertices")
        if labels.size and (labels.min() < 0 or labels.max() >= num_parts):
            raise ValueError(f"part labels must lie in 0..{num_parts - 1}, got "
                             f"{labels.min()}..{labels.max()}")
        face_labels = face_part_labels(faces, labels)
        self.num_parts = num_parts
        self.queries: dict[int, MeshQuery] = {}
        for part in np.unique(labels):
            piece = faces[face_labels == part]
            if len(piece) == 0:
                piece = faces[(labels[faces] == part).any(axis=1)]
            if len(piece):
                self.queries[int(part)] = MeshQuery(vertices, piece)

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        flat = points.detach().cpu().numpy()
        out = torch.full((len(flat), self.num_parts), math.inf, dtype=points.dtype, device=points.device)
        if len(flat) == 0 or not self.queries:
            return out
        closest = np.stack([query.closest_points(flat)[0] for query in self.queries.values()], axis=1)
        present = torch.as_tensor(list(self.queries), device=points.device)
        return out.index_copy(1, present, _distances(points[:, None, :], closest))


class OracleFields:
    """Exact fields from GT meshes in the fit frame (metres).

    ``human_vertices`` (V, 3) / ``human_faces`` with ``part_labels`` (V,) 0..13; ``object_vertices`` /
    ``object_faces``; ``body_center`` (3,) and ``rotation`` (3, 3) are what the network learnt to
    predict at every point (the body-centre target and the object's rotation target, e.g. the PCA axes
    of the posed object). UDFs are exact point-to-triangle distances whose gradient is the unit vector
    from the closest surface point (exact almost everywhere). Part logits are −d_k/``part_width`` with
    d_k the exact distance to part k's piece of the body surface (:class:`PartDistances`): their argmax
    is the nearest part (the nearest vertex's label away from part boundaries, the network's training
    target), and like a trained network's they are smooth in the point, so the part term pulls a vertex
    toward its own part. The offset field is the object vertex mean minus the body centre; rotation and
    centres have no gradient with respect to the points.
    """

    def __init__(self, human_vertices: np.ndarray, human_faces: np.ndarray, part_labels: np.ndarray,
                 object_vertices: np.ndarray, object_faces: np.ndarray, body_center: np.ndarray,
                 rotation: np.ndarray, num_parts: int = NUM_PARTS, part_width: float = ORACLE_PART_WIDTH
                 ) -> None:
        if not part_width > 0:
            raise ValueError(f"part_width must be positive (metres), got {part_width}")
        self.human_vertices = np.asarray(human_vertices, dtype=np.float64)
        self.part_labels = np.asarray(part_labels, dtype=np.int64)
        self.object_vertices = np.asarray(object_vertices, dtype=np.float64)
        self.human = MeshQuery(self.human_vertices, human_faces)
        self.object = MeshQuery(self.object_vertices, object_faces)
        self.parts = PartDistances(self.human_vertices, human_faces, self.part_labels, num_parts)
        self.body_center = np.asarray(body_center, dtype=np.float64).reshape(3)
        self.object_offset = self.object_vertices.mean(axis=0) - self.body_center
        self.rotation = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        self.num_parts = num_parts
        self.part_width = part_width

    def __call__(self, points: torch.Tensor, heads: Collection[str] = ALL_HEADS) -> PointFields:
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {tuple(points.shape)}")
        names = check_heads(heads)
        flat = points.detach().cpu().numpy().astype(np.float64)
        n = len(flat)
        like = dict(dtype=points.dtype, device=points.device)
        out = dict.fromkeys(("udf_human", "udf_object", "part_logits", "rotation", "body_center",
                             "object_offset"))
        if "udf" in names:
            out["udf_human"] = _distances(points, self.human.closest_points(flat)[0])
            out["udf_object"] = _distances(points, self.object.closest_points(flat)[0])
        if "parts" in names:
            out["part_logits"] = -self.parts(points) / self.part_width
        if "rotation" in names:
            out["rotation"] = torch.as_tensor(self.rotation, **like).expand(n, 3, 3)
        if "centers" in names:
            out["body_center"] = torch.as_tensor(self.body_center, **like).expand(n, 3)
            out["object_offset"] = torch.as_tensor(self.object_offset, **like).expand(n, 3)
        return PointFields(**out, inside=torch.ones(n, dtype=torch.bool, device=points.device))
