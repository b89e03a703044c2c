"""Field queries: the network's selective heads, the exact oracle fields, the query counter."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from chore_eval.fitting.energy import part_term
from chore_eval.fitting.fields import (
    CountingFields,
    OracleFields,
    PartDistances,
    face_part_labels,
    predictor_fields,
)
from chore_eval.geometry.distances import MeshQuery
from chore_eval.model.network import ChoreNet
from chore_eval.model.predictor import ChorePredictor
from tests.fixtures.model_items import make_item, micro_config


@pytest.fixture(scope="module")
def encoded():
    torch.manual_seed(0)
    cfg = micro_config()
    predictor = ChorePredictor(ChoreNet(cfg.model), cfg)
    item = make_item(np.random.default_rng(1), resolution=64)
    return predictor, predictor.encode(item["image"], item["K"], item["crop"]), item


def test_selective_heads_give_the_same_values_and_skip_the_rest(encoded) -> None:
    predictor, view, item = encoded
    pts = torch.as_tensor(item["points"][:50]).requires_grad_(True)
    full = predictor.query(view, pts)
    udf_only = predictor.query(view, pts, heads=("udf",))
    assert torch.equal(udf_only.udf_human, full.udf_human)
    assert torch.equal(udf_only.udf_object, full.udf_object)
    assert udf_only.part_logits is None and udf_only.rotation is None and udf_only.body_center is None
    parts = predictor.query(view, pts, heads=["centers", "parts"])
    assert parts.udf_human is None and torch.equal(parts.part_logits, full.part_logits)
    assert torch.equal(parts.object_offset, full.object_offset)
    udf_only.udf_human.sum().backward()
    assert pts.grad is not None and torch.isfinite(pts.grad).all()
    with pytest.raises(ValueError, match="unknown decoder heads"):
        predictor.query(view, pts, heads=("udf", "normals"))
    # predictor_fields passes heads through, or evaluates all of them for the release's cost.
    assert predictor_fields(predictor, view)(pts.detach(), ("udf",)).part_logits is None
    assert predictor_fields(predictor, view, all_heads=True)(pts.detach(), ("udf",)).part_logits is not None


def _box(center, size):
    mesh = trimesh.creation.box(extents=size)
    return np.asarray(mesh.vertices) + center, np.asarray(mesh.faces)


def test_oracle_fields_are_exact() -> None:
    hv, hf = _box(np.array([0.0, 0.0, 2.2]), (0.4, 1.6, 0.3))
    ov, of = _box(np.array([0.5, 0.2, 2.1]), (0.3, 0.3, 0.3))
    labels = (hv[:, 1] > 2.2 - 2.2).astype(np.int64) * 11  # two parts: 0 below y = 0, 11 above
    center = np.array([0.0, 0.0, 2.2])
    axes = np.eye(3)[[1, 0, 2]]
    oracle = CountingFields(OracleFields(hv, hf, labels, ov, of, center, axes))
    rng = np.random.default_rng(0)
    pts = torch.as_tensor(rng.uniform([-0.6, -1.0, 1.7], [0.8, 1.0, 2.6], (300, 3))).requires_grad_(True)
    f = oracle(pts)
    exact = MeshQuery(hv, hf).unsigned_distance(pts.detach().numpy())
    assert np.allclose(f.udf_human.detach().numpy(), exact, atol=1e-5)
    exact_o = MeshQuery(ov, of).unsigned_distance(pts.detach().numpy())
    assert np.allclose(f.udf_object.detach().numpy(), exact_o, atol=1e-5)
    # The gradient is the unit direction away from the surface: a step along it grows the UDF by the step.
    (grad,) = torch.autograd.grad(f.udf_human.sum(), pts)
    assert np.allclose(grad.norm(dim=1).numpy(), 1.0, atol=1e-4)
    step = pts.detach() + 1e-3 * grad
    moved = MeshQuery(hv, hf).unsigned_distance(step.numpy())
    assert np.allclose(moved - exact, 1e-3, atol=2e-4)
    # Centres and rotation are constant (the parts have their own tests below: on this 8-vertex box
    # every vertex lies on a part boundary, where the nearest part is a tie).
    at_vertices = oracle(torch.as_tensor(hv), ("parts", "centers", "rotation"))
    assert at_vertices.part_logits.shape == (len(hv), 14) and at_vertices.udf_human is None
    assert np.allclose(at_vertices.object_offset[0].numpy(), ov.mean(0) - center)
    assert np.allclose(at_vertices.rotation[3].numpy(), axes)
    counts = oracle.snapshot()
    assert counts["calls"] == 2 and counts["udf"] == 300 and counts["parts"] == 300 + len(hv)
    assert counts["points"] == 300 * 4 + len(hv) * 3


def _capsule_body():
    """A capsule 'body' 1.52 m tall at 2.2 m (edges <= 4 cm) with three of the 14 parts: 0 below
    y = -0.45, 7 on the right (x > 0.06), 11 elsewhere."""
    body = trimesh.creation.capsule(height=1.2, radius=0.16, count=[16, 16]).subdivide_to_size(0.04)
    vertices = np.asarray(body.vertices)[:, [0, 2, 1]] + [0.0, 0.0, 2.2]
    faces = np.asarray(body.faces)[:, [0, 2, 1]]
    labels = np.where(vertices[:, 1] < -0.45, 0, np.where(vertices[:, 0] > 0.06, 7, 11))
    return vertices, faces, labels


def _brute_force_part_distances(vertices, faces, labels, points):
    """(N, 14) distance to each part's faces by trimesh's point-triangle closest point on every pair."""
    face_labels = face_part_labels(faces, labels)
    out = np.full((len(points), 14), np.inf)
    for part in np.unique(labels):
        triangles = vertices[faces[face_labels == part]]
        pairs = np.repeat(points, len(triangles), axis=0)
        closest = trimesh.triangles.closest_point(np.tile(triangles, (len(points), 1, 1)), pairs)
        out[:, part] = np.linalg.norm(closest - pairs, axis=1).reshape(len(points), -1).min(axis=1)
    return out


def test_face_part_labels_take_the_majority_corner() -> None:
    faces = np.array([[0, 1, 2], [0, 1, 3], [1, 3, 4], [0, 2, 4]])
    labels = np.array([5, 5, 2, 2, 9])
    assert face_part_labels(faces, labels).tolist() == [5, 5, 5, 5]
    assert face_part_labels(np.array([[2, 3, 4], [3, 2, 0]]), labels).tolist() == [2, 2]


def test_oracle_part_logits_are_minus_the_part_distance_over_the_width() -> None:
    vertices, faces, labels = _capsule_body()
    width = 0.02
    oracle = OracleFields(vertices, faces, labels, vertices[:4], faces[:2], vertices.mean(0), np.eye(3),
                          part_width=width)
    rng = np.random.default_rng(3)
    surface, _ = trimesh.sample.sample_surface(trimesh.Trimesh(vertices, faces, process=False), 400, seed=3)
    points = np.asarray(surface) + rng.normal(scale=0.03, size=(400, 3))
    logits = oracle(torch.as_tensor(points), ("parts",)).part_logits.numpy()
    expected = -_brute_force_part_distances(vertices, faces, labels, points[:60]) / width
    assert np.allclose(logits[:60], expected, atol=2e-5 / width)
    assert np.isneginf(logits[:, [1, 2, 3, 4, 5, 6, 8, 9, 10, 12, 13]]).all()  # parts the body lacks
    # Away from part boundaries (the nearest other-part vertex farther than the nearest vertex by more
    # than an edge) the argmax is the nearest vertex's label, the network's training target.
    edge = 0.04
    d_vertex = np.linalg.norm(points[:, None] - vertices[None], axis=2)
    nearest = labels[d_vertex.argmin(1)]
    other = np.where(labels[None] != nearest[:, None], d_vertex, np.inf).min(1)
    clear = other - d_vertex.min(1) > edge
    assert clear.sum() > 200
    assert np.array_equal(logits[clear].argmax(1), nearest[clear])
    # The cross-entropy of the fitter's part term stays finite with the absent parts at -inf.
    value = part_term(torch.as_tensor(logits), torch.as_tensor(nearest))
    assert torch.isfinite(value)


def test_oracle_part_gradient_matches_finite_differences() -> None:
    vertices, faces, labels = _capsule_body()
    vertices = vertices - [0.0, 0.0, 2.2]  # at the origin: Open3D's float32 closest points err less
    parts = PartDistances(vertices, faces, labels)
    rng = np.random.default_rng(4)
    surface, _ = trimesh.sample.sample_surface(trimesh.Trimesh(vertices, faces, process=False), 100, seed=4)
    points = torch.as_tensor(np.asarray(surface) + rng.normal(scale=0.04, size=(100, 3))).requires_grad_(True)
    weights = torch.as_tensor(rng.uniform(0.5, 1.5, size=3))
    present = [0, 7, 11]

    def objective(p: torch.Tensor) -> torch.Tensor:
        return (parts(p)[:, present] * weights).sum(dim=1)

    (grad,) = torch.autograd.grad(objective(points).sum(), points)
    eps = 1e-4
    at = points.detach()
    fd = torch.stack([(objective(at + eps * e) - objective(at - eps * e)) / (2 * eps)
                      for e in torch.eye(3, dtype=points.dtype)], dim=1)
    agree = (grad - fd).norm(dim=1) < 5e-3 * weights.sum()
    # The rest lie within eps of a ridge (a point equidistant from two faces of a piece, e.g. inside the
    # polygonal tube, or on the surface), where the distance has a kink.
    assert agree.float().mean() >= 0.97


def test_oracle_part_term_moves_a_displaced_vertex_to_its_part() -> None:
    """Right-side (part 7) vertices pushed 7 cm to the left sit nearest part 11; gradient descent on the
    fitter's part term alone brings every one of them back onto part 7."""
    vertices, faces, labels = _capsule_body()
    oracle = OracleFields(vertices, faces, labels, vertices[:4], faces[:2], vertices.mean(0), np.eye(3),
                          part_width=0.02)
    pick = (labels == 7) & (vertices[:, 0] < 0.09) & (np.abs(vertices[:, 1]) < 0.3)
    start = vertices[pick] - [0.07, 0.0, 0.0]
    target = torch.full((len(start),), 7)
    assert (oracle(torch.as_tensor(start), ("parts",)).part_logits.argmax(1) != 7).all()
    p = torch.as_tensor(start).requires_grad_(True)
    d7_start = oracle.parts(p.detach())[:, 7]
    for _ in range(150):
        loss = part_term(oracle(p, ("parts",)).part_logits, target, reference_count=len(start))  # Σ CE
        (grad,) = torch.autograd.grad(loss, p)
        with torch.no_grad():
            p -= 1e-4 * grad  # at most 2/τ = 100 per metre: steps of at most 1 cm
    end = oracle(p.detach(), ("parts",)).part_logits
    assert (end.argmax(1) == 7).all()
    assert (oracle.parts(p.detach())[:, 7] < d7_start).all()
