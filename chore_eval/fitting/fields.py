"""Field queries for the fitter: one protocol, with the network or exact GT fields behind it.

A :class:`FieldQuery` maps (N, 3) fit-frame points (torch, metres) and the names of the decoder heads a
term needs (``udf``, ``parts``, ``rotation``, ``centers``) to a :class:`PointFields` record (the
predictor's: UDFs, part logits, rotation field, body centre and object offset, None for a head not
asked for), differentiable in the points. Two implementations:

- :func:`predictor_fields`: the trained network on one encoded view (what ``--method chore`` uses);
- :class:`OracleFields`: fields computed exactly from GT meshes already in the fit frame (Open3D BVH
  closest points for the UDFs, nearest body vertex for the parts, the GT centres and rotation target
  everywhere), to test and benchmark the optimiser without a trained network.

:class:`CountingFields` wraps either and counts the point queries per head (``bench_fit``, the
``chore.json`` record).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from chore_eval.body.skeleton import NUM_PARTS
from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.nearest import nearest_vertex
from chore_eval.model.decoders import ALL_HEADS, check_heads
from chore_eval.model.predictor import ChorePredictor, EncodedView, PointFields

__all__ = ["ALL_HEADS", "CountingFields", "FieldQuery", "OracleFields", "PointFields", "predictor_fields"]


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


class OracleFields:
    """Exact fields from GT meshes in the fit frame (metres).

    ``human_vertices`` (V, 3) / ``human_faces`` with ``part_labels`` (V,) 0..13; ``object_vertices`` /
    ``object_faces``; ``body_center`` (3,) and ``rotation`` (3, 3) are what the network learnt to
    predict at every point (the body-centre target and the object's rotation target, e.g. the PCA axes
    of the posed object). UDFs are exact point-to-triangle distances whose gradient is the unit vector
    from the closest surface point (exact almost everywhere); part logits are ``part_margin`` at the
    label of the nearest body vertex and 0 elsewhere; the offset field is the object vertex mean minus
    the body centre. Rotation, centres and parts have no gradient with respect to the points.
    """

    def __init__(self, human_vertices: np.ndarray, human_faces: np.ndarray, part_labels: np.ndarray,
                 object_vertices: np.ndarray, object_faces: np.ndarray, body_center: np.ndarray,
                 rotation: np.ndarray, num_parts: int = NUM_PARTS, part_margin: float = 20.0) -> None:
        self.human_vertices = np.asarray(human_vertices, dtype=np.float64)
        self.part_labels = np.asarray(part_labels, dtype=np.int64)
        if self.part_labels.shape != (len(self.human_vertices),):
            raise ValueError(f"{self.part_labels.shape} part labels for {len(self.human_vertices)} vertices")
        self.object_vertices = np.asarray(object_vertices, dtype=np.float64)
        self.human = MeshQuery(self.human_vertices, human_faces)
        self.object = MeshQuery(self.object_vertices, object_faces)
        self.body_center = np.asarray(body_center, dtype=np.float64).reshape(3)
        self.object_offset = self.object_vertices.mean(axis=0) - self.body_center
        self.rotation = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        self.num_parts = num_parts
        self.part_margin = part_margin

    @staticmethod
    def _udf(query: MeshQuery, points: torch.Tensor, flat: np.ndarray) -> torch.Tensor:
        closest, _ = query.closest_points(flat)
        diff = points - torch.as_tensor(closest, dtype=points.dtype, device=points.device)
        return (diff * diff).sum(dim=-1).clamp_min(1e-18).sqrt()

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
            out["udf_human"] = self._udf(self.human, points, flat)
            out["udf_object"] = self._udf(self.object, points, flat)
        if "parts" in names:
            labels = self.part_labels[nearest_vertex(flat, self.human_vertices)]
            logits = torch.zeros(n, self.num_parts, **like)
            logits[torch.arange(n), torch.as_tensor(labels)] = self.part_margin
            out["part_logits"] = logits
        if "rotation" in names:
            out["rotation"] = torch.as_tensor(self.rotation, **like).expand(n, 3, 3)
        if "centers" in names:
            out["body_center"] = torch.as_tensor(self.body_center, **like).expand(n, 3)
            out["object_offset"] = torch.as_tensor(self.object_offset, **like).expand(n, 3)
        return PointFields(**out, inside=torch.ones(n, dtype=torch.bool, device=points.device))
