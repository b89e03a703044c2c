"""Field queries: the network's selective heads, the exact oracle fields, the query counter."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from chore_eval.fitting.fields import CountingFields, OracleFields, predictor_fields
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
    # Parts: the label of the nearest vertex wins by the margin; centres and rotation are constant.
    at_vertices = oracle(torch.as_tensor(hv), ("parts", "centers", "rotation"))
    assert np.array_equal(at_vertices.part_logits.argmax(dim=1).numpy(), labels)
    assert at_vertices.udf_human is None
    assert np.allclose(at_vertices.object_offset[0].numpy(), ov.mean(0) - center)
    assert np.allclose(at_vertices.rotation[3].numpy(), axes)
    counts = oracle.snapshot()
    assert counts["calls"] == 2 and counts["udf"] == 300 and counts["parts"] == 300 + len(hv)
    assert counts["points"] == 300 * 4 + len(hv) * 3
