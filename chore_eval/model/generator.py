"""Neural reconstruction (the CHORE release's generator): surface points from the UDF fields by iterative
projection.

Start from uniform points in a box around depth z0, move each point ``steps`` times by
p ← p − f·∇f/‖∇f‖ (f clamped at 2 m), keep points with f < 0.004 m, then resample around the kept
points with Gaussian noise and project again until ``count`` points are collected; separately for
the human and the object. The object rotation and offset are the means of the pose fields over the
object points (the rotation projected to SO(3) by SVD), the body centre the mean of its field over
the human points. All in the view's camera frame, metres.

Two versions. :func:`surface_points` (the toolkit's): the filter on f after the last step, every round
collected, 5 cm resampling noise around the kept (projected) points, exactly ``count`` points, the
fields then read at those points. :func:`release_surface_points` (the release's ``recon/generator.py``,
as read from its code): the filter on f read *before* the last step, and the other fields read there
too, while the points stored are the ones after it; round 0 never collected; 20 000 new seeds drawn
around the kept points' *start* positions with noise of std clamp/3 (0.67 m); every collected point
kept (at least ``count``), so the means run over all of them.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass

import numpy as np
import torch

from chore_eval.geometry.rotations import project_to_so3
from chore_eval.model.predictor import ChorePredictor, EncodedView, PointFields

UdfFunction = Callable[[torch.Tensor], torch.Tensor]  # (N, 3) points → (N,) unsigned distances

#: The release's initial box: x ∈ [−3, 3], y ∈ [−2.5, 2.5], z ∈ [1.95, 2.45] metres (around z0).
DEFAULT_BOX = ((-3.0, -2.5, 1.95), (3.0, 2.5, 2.45))


def project_to_zero_level(
    udf: UdfFunction, points: torch.Tensor, steps: int = 10, clamp: float = 2.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Move (N, 3) points ``steps`` times along −∇f by f; returns the points and their final f (N,)."""
    p = points.detach().clone()
    for _ in range(steps):
        p.requires_grad_(True)
        p = _move(p, udf(p).clamp(max=clamp))
    p = p.detach()
    with torch.no_grad():
        f = udf(p)
    return p, f


def _move(p: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """One projection step p − f·∇f/‖∇f‖ of (N, 3) points ``p`` (requiring grad) by their (N,) values
    ``f`` (∇f zero where f is clamped: those points stay)."""
    (grad,) = torch.autograd.grad(f.sum(), p)
    with torch.no_grad():
        norm = grad.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        return p - f.detach()[:, None] * grad / norm


def surface_points(
    udf: UdfFunction,
    rng: np.random.Generator,
    count: int = 5000,
    initial: int = 30000,
    box: tuple[tuple[float, ...], tuple[float, ...]] = DEFAULT_BOX,
    threshold: float = 0.004,
    noise: float = 0.05,
    steps: int = 10,
    clamp: float = 2.0,
    max_rounds: int = 30,
    device: str | torch.device = "cpu",
) -> np.ndarray:
    """(M, 3) points with f < ``threshold``; M = ``count`` unless the field has no zero level in reach
    (then M < count, possibly 0, after ``max_rounds`` resampling rounds)."""
    lo, hi = np.asarray(box[0]), np.asarray(box[1])
    start = rng.uniform(lo, hi, size=(initial, 3))
    collected: list[np.ndarray] = []
    total = 0
    for _ in range(max_rounds):
        p, f = project_to_zero_level(
            udf, torch.as_tensor(start, dtype=torch.float32, device=device), steps, clamp
        )
        kept = p[f < threshold].cpu().numpy().astype(np.float64)
        collected.append(kept)
        total += len(kept)
        if total >= count:
            break
        pool = np.concatenate(collected)
        if not len(pool):  # nothing near the surface yet: try fresh uniform points
            start = rng.uniform(lo, hi, size=(initial, 3))
            continue
        seeds = pool[rng.integers(0, len(pool), size=max(count - total, count // 2))]
        start = seeds + rng.normal(scale=noise, size=seeds.shape)
    pool = np.concatenate(collected) if collected else np.zeros((0, 3))
    if len(pool) > count:
        pool = pool[np.sort(rng.choice(len(pool), size=count, replace=False))]
    return pool


FieldFunction = Callable[[torch.Tensor, Collection[str]], PointFields]  # (N, 3) points, heads → fields

#: The release generator's seeds per round after the first, and its fallback noise (metres) around
#: uniform seeds when a round keeps fewer than two points.
RELEASE_RESAMPLE, RELEASE_FALLBACK_NOISE, RELEASE_MAX_ROUNDS = 20000, 0.5, 100
#: The per-point fields the release generator keeps (read before the last step).
RELEASE_FIELDS = ("part_logits", "rotation", "body_center", "object_offset")


@dataclass
class GeneratedSurface:
    """The release generator's output for one UDF: ``points`` (M, 3) float64 after the last step;
    ``fields`` per point (float32 ``part_logits`` (M, 14), ``rotation`` (M, 3, 3), ``body_center`` and
    ``object_offset`` (M, 3)) read before it; ``rounds`` projection rounds run, round 0 included."""

    points: np.ndarray
    fields: dict[str, np.ndarray]
    rounds: int


def _release_round(query: FieldFunction, channel: str, start: torch.Tensor, steps: int, clamp: float
                   ) -> tuple[torch.Tensor, torch.Tensor, PointFields]:
    """One round: ``steps`` moves p ← p − min(f, clamp)·∇f/‖∇f‖; returns the end points, the clamped f
    and every field read at the positions before the last move."""
    p, f, out = start, None, None
    for step in range(steps):
        p = p.detach().requires_grad_(True)
        last = step == steps - 1
        out = query(p, ("udf", "parts", "rotation", "centers") if last else ("udf",))
        f = getattr(out, channel).clamp(max=clamp)
        p = _move(p, f)
    return p.detach(), f.detach(), out


def release_surface_points(
    query: FieldFunction,
    channel: str,
    rng: np.random.Generator,
    count: int = 5000,
    initial: int = 30000,
    box: tuple[tuple[float, ...], tuple[float, ...]] = DEFAULT_BOX,
    threshold: float = 0.004,
    steps: int = 10,
    clamp: float = 2.0,
    resample: int = RELEASE_RESAMPLE,
    max_rounds: int = RELEASE_MAX_ROUNDS,
) -> GeneratedSurface:
    """The release's generator on the UDF ``channel`` (``udf_human`` or ``udf_object``) of ``query``
    (see the module docstring). Stops once at least ``count`` points are collected, or after
    ``max_rounds`` rounds with fewer (the release raises there; the caller decides)."""
    if steps < 1:
        raise ValueError("the release generator needs at least one projection step")
    lo, hi = np.asarray(box[0]), np.asarray(box[1])
    first = rng.uniform(lo, hi, size=(initial, 3))
    start = first
    points: list[np.ndarray] = []
    fields: dict[str, list[np.ndarray]] = {name: [] for name in RELEASE_FIELDS}
    total, rounds = 0, 0
    while total < count and rounds < max_rounds:
        end, f, out = _release_round(query, channel, torch.as_tensor(start, dtype=torch.float32), steps,
                                     clamp)
        kept = (f < threshold).cpu().numpy()
        if rounds > 0:
            points.append(end[kept].cpu().numpy().astype(np.float64))
            for name in RELEASE_FIELDS:
                fields[name].append(getattr(out, name).detach()[kept].cpu().numpy())
            total += int(kept.sum())
        good = start[kept]
        if len(good) > 1:
            start = good[rng.integers(0, len(good), size=resample)] + rng.normal(
                scale=clamp / 3.0, size=(resample, 3))
        else:
            start = first[rng.integers(0, initial, size=resample)] + rng.normal(
                scale=RELEASE_FALLBACK_NOISE, size=(resample, 3))
        rounds += 1
    empty = {"part_logits": (0, 0), "rotation": (0, 3, 3), "body_center": (0, 3), "object_offset": (0, 3)}
    return GeneratedSurface(
        points=np.concatenate(points) if points else np.zeros((0, 3)),
        fields={name: np.concatenate(v) if v else np.zeros(empty[name], np.float32)
                for name, v in fields.items()},
        rounds=rounds)


@dataclass
class NeuralReconstruction:
    """Surface points and pose estimates of one view (camera frame, metres).

    human_points (M, 3) with human_parts (M,) argmax part labels; object_points (K, 3);
    rotation (3, 3) in SO(3) and rotation_mean (3, 3) the raw mean of the rotation field (for the PCA
    target the fitter works from the raw mean); body_center (3,); object_offset (3,);
    object_center (3,) = body_center + object_offset.
    """

    human_points: np.ndarray
    human_parts: np.ndarray
    object_points: np.ndarray
    rotation: np.ndarray
    rotation_mean: np.ndarray
    body_center: np.ndarray
    object_offset: np.ndarray
    object_center: np.ndarray


def neural_reconstruction(
    predictor: ChorePredictor,
    view: EncodedView,
    rng: np.random.Generator,
    count: int = 5000,
    initial: int = 30000,
    box: tuple[tuple[float, ...], tuple[float, ...]] = DEFAULT_BOX,
    threshold: float = 0.004,
    steps: int = 10,
) -> NeuralReconstruction:
    """Run the reconstruction on an encoded view (see the module docstring)."""

    def field(channel: str) -> UdfFunction:
        return lambda p: getattr(predictor.query(view, p, heads=("udf",)), channel)

    kw = dict(
        count=count, initial=initial, box=box, threshold=threshold, steps=steps, device=predictor.device
    )
    human = surface_points(field("udf_human"), rng, **kw)
    obj = surface_points(field("udf_object"), rng, **kw)
    with torch.no_grad():
        h = predictor.query(view, human) if len(human) else None
        o = predictor.query(view, obj) if len(obj) else None
    nan3 = np.full(3, np.nan)
    parts = h.part_logits.argmax(dim=-1).cpu().numpy() if h is not None else np.zeros(0, dtype=np.int64)
    body_center = h.body_center.mean(dim=0).cpu().numpy().astype(np.float64) if h is not None else nan3
    if o is not None:
        rotation_mean = o.rotation.mean(dim=0).cpu().numpy().astype(np.float64)
        offset = o.object_offset.mean(dim=0).cpu().numpy().astype(np.float64)
        rotation = project_to_so3(rotation_mean)
    else:
        rotation_mean = rotation = np.full((3, 3), np.nan)
        offset = nan3
    return NeuralReconstruction(
        human_points=human,
        human_parts=parts,
        object_points=obj,
        rotation=rotation,
        rotation_mean=rotation_mean,
        body_center=body_center,
        object_offset=offset,
        object_center=body_center + offset,
    )
