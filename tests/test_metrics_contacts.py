"""Contacts from reconstructions: the 2 cm signed-distance rule and precision / recall / F1."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from chore_eval.geometry.distances import MeshQuery
from chore_eval.metrics import contact_mask, contact_scores, corresponding_samples, reconstruction_contacts
from chore_eval.metrics.contacts import longest_edge


def _box(center, size):
    mesh = trimesh.creation.box(extents=[size] * 3)
    return np.asarray(mesh.vertices) + center, np.asarray(mesh.faces)


def test_contact_mask_two_centimetre_rule_inside_counts():
    body_v, body_f = _box([0.0, 0.0, 0.0], 1.0)  # faces at ±0.5
    points = np.array([[0.0, 0.0, 0.0],  # deep inside: contact
                       [0.51, 0.0, 0.0],  # 1 cm outside: contact
                       [0.53, 0.0, 0.0],  # 3 cm outside: no contact
                       [0.0, 0.0, -2.0]])  # far: no contact
    np.testing.assert_array_equal(contact_mask(body_v, body_f, points), [True, True, False, False])


def test_contact_scores_hand_computed():
    pred = np.array([True, True, False, False, True])
    gt = np.array([True, False, False, True, True])
    s = contact_scores(pred, gt)
    assert s["precision"] == pytest.approx(2 / 3)
    assert s["recall"] == pytest.approx(2 / 3)
    assert s["f1"] == pytest.approx(2 / 3)
    empty = contact_scores(np.zeros(3, bool), np.array([True, False, False]))
    assert np.isnan(empty["precision"]) and empty["recall"] == 0.0 and np.isnan(empty["f1"])


def test_corresponding_samples_follow_the_mesh():
    v, f = _box([0.0, 0.0, 0.0], 1.0)
    rng = np.random.default_rng(0)
    a, b = corresponding_samples(v, v * 2.0 + 1.0, f, 500, rng)
    np.testing.assert_allclose(b, a * 2.0 + 1.0, atol=1e-12)


def test_reconstruction_contacts_touching_and_apart():
    body = _box([0.0, 0.0, 0.0], 1.0)
    obj_v, obj_f = _box([0.0, 0.0, 0.0], 0.2)
    touching = obj_v + [0.6, 0.0, 0.0]  # its near face lies 0 cm from the body
    apart = obj_v + [1.5, 0.0, 0.0]
    rng = np.random.default_rng(1)
    same = reconstruction_contacts(body, touching, body, touching, obj_f, rng, count=2000)
    assert same["precision"] == 1.0 and same["recall"] == 1.0 and same["n_gt"] > 0
    missed = reconstruction_contacts(body, apart, body, touching, obj_f, rng, count=2000)
    assert missed["recall"] == 0.0 and missed["n_pred"] == 0


def test_contact_mask_equals_the_plain_signed_distance_rule():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    v, f = np.asarray(mesh.vertices) * [1.0, 2.0, 0.7], np.asarray(mesh.faces)
    rng = np.random.default_rng(2)
    points = rng.uniform(-0.8, 0.8, (4000, 3))
    plain = MeshQuery(v, f).signed_distance(points, nsamples=5) < 0.02
    np.testing.assert_array_equal(contact_mask(v, f, points), plain)
    assert 0 < plain.sum() < len(points)


def test_contact_mask_on_a_posed_body_equals_the_plain_rule_in_every_branch():
    """The vertex-distance bounds decide most points; the answer must stay the plain rule's (the
    previous implementation), including points in the band the exact query settles, points just
    around 2 cm, and points inside the body."""
    import torch

    from chore_eval.body import load_body_model

    model = load_body_model("free", "female")
    rng = np.random.default_rng(4)
    with torch.no_grad():
        v = model(pose=torch.as_tensor(rng.normal(0, 0.2, (1, 156)))).vertices[0].numpy()
    f = model.faces
    near_surface = v[rng.integers(0, len(v), 6000)] + rng.normal(0, 0.04, (6000, 3))
    shell = v[rng.integers(0, len(v), 2000)]
    shell += rng.normal(0, 1e-6, (2000, 3))  # within micrometres of the surface
    normals = trimesh.Trimesh(v, f, process=False).vertex_normals[rng.integers(0, len(v), 2000)]
    at_threshold = v[rng.integers(0, len(v), 2000)] + normals * rng.uniform(0.0199, 0.0201, (2000, 1))
    box = rng.uniform(v.min(0) - 0.1, v.max(0) + 0.1, (6000, 3))  # inside the body too
    points = np.concatenate([near_surface, shell, at_threshold, box])
    query = MeshQuery(v, f)
    plain = query.signed_distance(points, nsamples=5) < 0.02
    np.testing.assert_array_equal(contact_mask(v, f, points), plain)
    inside = query.inside(points, nsamples=5)
    assert inside.any() and (plain & ~inside).any() and (~plain).any()
    # past the vertex query's cutoff (threshold + L/sqrt(3)) the inside test alone decides: both answers
    beyond = cKDTree(v).query(points)[0] > 0.02 + longest_edge(v, f) / np.sqrt(3) + 1e-4
    assert (beyond & plain).any() and (beyond & ~plain).any()
    off_surface = query.unsigned_distance(points) > 1e-4  # on the surface the signed distance is 0
    signed = query.signed_distance(points, nsamples=5)
    np.testing.assert_array_equal(inside[off_surface], signed[off_surface] < 0)
