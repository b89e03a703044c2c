"""The fitter's object-stage terms: contact term against brute force (and its fallbacks), the small
terms' values and gradients, and the collision term shared with the PHOSA-style baseline."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from chore_eval.fitting.energy import (
    clamped_udf,
    collision_loss,
    contact_term,
    object_center_term,
    scale_prior,
    translation_anchor,
)
from chore_eval.geometry.distances import MeshQuery


def brute_force_contact(body, body_labels, body_contact, obj, obj_labels, obj_contact):
    """pytorch3d-style part-grouped chamfer by all-pairs distances, with the release's fallbacks."""
    if not body_contact.any() and not obj_contact.any():
        return None
    hb = body_contact if body_contact.any() else np.ones_like(body_contact)
    ob = obj_contact if obj_contact.any() else np.ones_like(obj_contact)
    values = []
    for j in range(14):
        H = body[torch.as_tensor(hb & (body_labels == j))]
        O = obj[torch.as_tensor(ob & (obj_labels == j))]
        if len(H) == 0 or len(O) == 0:
            continue
        d2 = ((O[:, None] - H[None]) ** 2).sum(-1)
        values.append(d2.min(1).values.mean() + d2.min(0).values.mean())
    return torch.stack(values).mean() if values else None


def _scene(rng, nb=300, no=200):
    body = torch.as_tensor(rng.normal(size=(nb, 3)) * 0.3, dtype=torch.float64)
    obj = torch.as_tensor(rng.normal(size=(no, 3)) * 0.3 + 0.1, dtype=torch.float64).requires_grad_(True)
    return body, rng.integers(0, 14, nb), obj, rng.integers(0, 14, no)


@pytest.mark.parametrize("case", ["both", "no_body_contacts", "no_object_contacts"])
def test_contact_term_equals_brute_force_part_grouped_chamfer(case):
    rng = np.random.default_rng(3)
    body, lb, obj, lo = _scene(rng)
    body = body.clone().requires_grad_(True)
    mb, mo = rng.random(len(body)) < 0.3, rng.random(len(obj)) < 0.4
    if case == "no_body_contacts":
        mb[:] = False
    if case == "no_object_contacts":
        mo[:] = False
    got, info = contact_term(body, lb, mb, obj, lo, mo)
    grads = torch.autograd.grad(got, [body, obj])
    want = brute_force_contact(body, lb, mb, obj, lo, mo)
    want_grads = torch.autograd.grad(want, [body, obj])
    assert got.item() == pytest.approx(want.item(), rel=1e-10)
    for g, w in zip(grads, want_grads, strict=True):
        assert torch.allclose(g, w, atol=1e-12)
    assert info.body_contacts == mb.sum() and info.object_contacts == mo.sum()
    assert info.fallback == {"both": None, "no_body_contacts": "body", "no_object_contacts": "object"}[case]
    # The fallback uses the whole other set: every part of the labels is paired.
    if case != "both":
        assert len(info.parts) >= 10


def test_contact_term_is_the_mean_over_pairs_not_the_sum():
    body = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    obj = torch.tensor([[0.0, 0.1, 0.0], [1.0, 0.3, 0.0]], dtype=torch.float64)
    got, info = contact_term(body, [2, 7], [True, True], obj, [2, 7], [True, True])
    # Pair 2: 0.1² both ways; pair 7: 0.3² both ways; mean over the two pairs.
    assert got.item() == pytest.approx((2 * 0.01 + 2 * 0.09) / 2)
    assert info.parts == [2, 7] and info.as_dict()["pairs"] == 2


def test_contact_hinge_pulls_only_beyond_the_margin():
    body = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    obj = torch.tensor([[0.0, 0.05, 0.0], [1.0, 0.3, 0.0]], dtype=torch.float64, requires_grad=True)
    got, _ = contact_term(body, [2, 7], [True, True], obj, [2, 7], [True, True], margin=0.08)
    # Pair 2 (5 cm apart) is within the margin: nothing; pair 7 (30 cm): (0.30 - 0.08)² both ways.
    assert got.item() == pytest.approx(2 * 0.22**2 / 2)
    (grad,) = torch.autograd.grad(got, [obj])
    assert grad[0].abs().max().item() == 0.0 and grad[1, 1].item() > 0
    # margin 0 is the release's squared chamfer
    release, _ = contact_term(body, [2, 7], [True, True], obj, [2, 7], [True, True], margin=0.0)
    assert release.item() == pytest.approx((2 * 0.05**2 + 2 * 0.3**2) / 2)


def test_contact_term_absent_without_contacts_or_without_a_shared_part():
    body = torch.zeros(4, 3)
    obj = torch.ones(3, 3)
    none, info = contact_term(body, [0, 0, 1, 1], [False] * 4, obj, [0, 1, 2], [False] * 3)
    assert none is None and info.fallback == "none"
    # Contacts on both sides, but the body touches with part 0 and the object points say part 5.
    none, info = contact_term(body, [0, 0, 1, 1], [True, False, False, False], obj, [5, 5, 5],
                              [True, True, False])
    assert none is None and info.parts == [] and info.body_contacts == 1
    with pytest.raises(ValueError, match="3 object points"):
        contact_term(body, [0] * 4, [True] * 4, obj, [0, 1], [True] * 3)


def test_small_terms_values_and_gradients():
    udf = torch.tensor([0.05, 0.5, 2.0], requires_grad=True)
    assert clamped_udf(udf, 0.8).item() == pytest.approx((0.05 + 0.5 + 0.8) / 3)
    clamped_udf(udf, 0.8).backward()
    assert udf.grad.tolist() == pytest.approx([1 / 3, 1 / 3, 0.0])  # no pull beyond the clamp

    s = torch.tensor(1.2, requires_grad=True)
    assert scale_prior(s).item() == pytest.approx(0.04)

    c = torch.tensor([0.1, 0.2, 2.0], requires_grad=True)
    offsets = torch.tensor([[0.0, 0.1, 0.0], [0.2, 0.1, 0.0]], requires_grad=True)
    h = torch.tensor([0.0, 0.0, 2.1])
    # Target h + mean offsets = (0.1, 0.1, 2.1): residual (0, 0.1, −0.1), summed over xyz.
    value = object_center_term(c, offsets, h)
    assert value.item() == pytest.approx(0.02)
    value.backward()
    assert c.grad.tolist() == pytest.approx([0.0, 0.2, -0.2])
    assert torch.allclose(offsets.grad, torch.tensor([[0.0, -0.1, 0.1]] * 2))  # the field gradient is kept

    t = torch.tensor([0.1, 0.0, 2.0])
    assert translation_anchor(t, torch.tensor([0.0, 0.0, 2.3])).item() == pytest.approx((0.01 + 0.09) / 3)


def test_collision_pushes_object_points_out_of_the_body():
    body = trimesh.creation.box(extents=(0.4, 1.0, 0.3))
    query = MeshQuery(body.vertices, body.faces)
    obj = torch.tensor([[0.15, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.3, 0.1]], requires_grad=True)
    loss = collision_loss(obj, query, torch.ones(()))
    # Depths inside: 0.05 (x face) and 0.05 (z face) → (0.05² + 0.05²) / 3.
    assert loss.item() == pytest.approx((0.05 ** 2 + 0.05 ** 2) / 3, rel=1e-3)
    loss.backward()
    assert obj.grad[0, 0] < 0 and obj.grad[2, 2] < 0 and obj.grad[1].abs().sum() == 0
    assert collision_loss(torch.tensor([[1.0, 0.0, 0.0]]), query).item() == 0.0
    # The body scaled ×2 about the camera centre: the point at x = 0.3 is inside by 0.1.
    scaled = collision_loss(torch.tensor([[0.3, 0.0, 0.0]]), query, 2.0)
    assert scaled.item() == pytest.approx(0.1 ** 2, rel=1e-3)
