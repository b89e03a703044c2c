"""The faster scoring paths give the previous values: samplers shared between metrics, barycentric
weights carried from the sampler, the tighter contact band and Z-ordered queries (issue 20)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from trimesh.triangles import points_to_barycentric

from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.procrustes import similarity_transform
from chore_eval.geometry.sampling import MeshSampler, face_areas, sample_surface
from chore_eval.metrics import Reconstruction, chamfer_distance, get_protocol, score_reconstruction
from chore_eval.metrics.contacts import contact_scores, longest_edge


def _previous_sample(vertices, faces, count, rng):
    """The sampling before issue 20's changes: np.cross areas and rng.choice at every draw."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face_ids = rng.choice(len(faces), size=count, p=areas / areas.sum())
    r1, r2 = np.sqrt(rng.random(count)), rng.random(count)
    weights = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    return np.einsum("nk,nkd->nd", weights, tri[face_ids]), face_ids


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sampler_draws_the_bits_of_the_previous_sampling(seed):
    mesh = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(mesh.vertices) * [1.0, 2.0, 0.5] + [0.3, -1.0, 2.5]
    f = np.asarray(mesh.faces)
    v[f[7]] = v[f[7, 0]]  # a zero-area face is never drawn
    rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
    sampler = MeshSampler(v, f)
    for count in (1000, 3):  # two draws from one sampler = two separate draws
        points, ids = _previous_sample(v, f, count, rng_a)
        samples = sampler.sample(count, rng_b)
        assert np.array_equal(samples.points, points) and np.array_equal(samples.face_ids, ids)
        assert 7 not in samples.face_ids
    assert rng_a.random() == rng_b.random()  # the same number of draws taken
    tri = v[f]
    previous_areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert np.array_equal(face_areas(v, f), previous_areas)
    again = sample_surface(v, f, 50, np.random.default_rng(seed))
    assert np.array_equal(again[0], sampler.sample(50, np.random.default_rng(seed)).points)


def test_sample_weights_carry_points_to_a_moved_mesh():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    v, f = np.asarray(mesh.vertices) * [1.0, 2.0, 0.5], np.asarray(mesh.faces)
    moved = v @ trimesh.transformations.random_rotation_matrix(np.random.default_rng(0).random(3))[:3, :3].T
    samples = MeshSampler(v, f).sample(2000, np.random.default_rng(1))
    np.testing.assert_allclose(samples.on(v, f), samples.points, rtol=0, atol=1e-15)
    # the previous contact code recovered the weights from the points with trimesh
    bary = points_to_barycentric(v[f[samples.face_ids]], samples.points)
    previous = np.einsum("nk,nkd->nd", bary, moved[f[samples.face_ids]])
    np.testing.assert_allclose(samples.on(moved, f), previous, rtol=0, atol=1e-12)


def test_every_point_of_a_triangle_is_within_longest_edge_over_root3_of_a_corner():
    """The bound behind the contact band: acute, right, obtuse and sliver triangles, dense points."""
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(3000, 3, 3))
    tri[:1000, 2] = tri[:1000, 0] + 0.01 * rng.normal(size=(1000, 3))  # slivers
    tri[1000] = [[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]]  # equilateral: the bound is attained
    w = rng.dirichlet([1, 1, 1], size=400)
    w = np.concatenate([w, [[1 / 3, 1 / 3, 1 / 3]], np.eye(3)])
    points = np.einsum("pk,tkd->tpd", w, tri)
    to_corner = np.linalg.norm(points[:, :, None, :] - tri[:, None, :, :], axis=3).min(axis=2).max(axis=1)
    edges = np.array([longest_edge(t, np.array([[0, 1, 2]])) for t in tri])
    ratio = to_corner / edges
    assert ratio.max() <= 1 / np.sqrt(3) + 1e-12
    assert ratio.max() > 1 / np.sqrt(3) - 1e-9  # the centroid of the equilateral one


def _plain_contacts(body_v, body_f, points):
    return MeshQuery(body_v, body_f).signed_distance(points, nsamples=5) < 0.02


def _previous_scores(pred: Reconstruction, gt: Reconstruction, protocol, rng) -> dict[str, float]:
    """Chamfers, v2v and contacts as the previous code drew them: one sampling call at a time."""
    align = similarity_transform(np.concatenate([pred.body_vertices, pred.object_vertices]),
                                 np.concatenate([gt.body_vertices, gt.object_vertices]))
    body_only = similarity_transform(pred.body_vertices, gt.body_vertices)
    n = protocol.samples

    def chamfer(v_pred, f_pred, v_gt, f_gt):
        a = _previous_sample(v_pred, f_pred, n, rng)[0]
        return chamfer_distance(a, _previous_sample(v_gt, f_gt, n, rng)[0])

    out = {"chamfer_human": chamfer(align(pred.body_vertices), pred.body_faces, gt.body_vertices,
                                    gt.body_faces),
           "chamfer_object": chamfer(align(pred.object_vertices), pred.object_faces, gt.object_vertices,
                                     gt.object_faces)}
    gt_points, ids = _previous_sample(gt.object_vertices, gt.object_faces, 10_000, rng)
    bary = points_to_barycentric(gt.object_vertices[gt.object_faces[ids]], gt_points)
    pred_points = np.einsum("nk,nkd->nd", bary, pred.object_vertices[gt.object_faces[ids]])
    contacts = contact_scores(_plain_contacts(pred.body_vertices, pred.body_faces, pred_points),
                              _plain_contacts(gt.body_vertices, gt.body_faces, gt_points))
    out.update(contact_precision=contacts["precision"], contact_recall=contacts["recall"],
               contact_f1=contacts["f1"])
    out["chamfer_human_body"] = chamfer(body_only(pred.body_vertices), pred.body_faces, gt.body_vertices,
                                        gt.body_faces)
    return out


def test_score_reconstruction_equals_the_previous_draws_on_posed_bodies():
    from chore_eval.body import load_body_model

    model = load_body_model("free", "female")
    rng = np.random.default_rng(3)
    with torch.no_grad():
        bodies = model(pose=torch.as_tensor(rng.normal(0, 0.15, (2, 156)))).vertices.numpy()
    faces = np.asarray(model.faces, dtype=np.int64)
    box = trimesh.creation.box(extents=[0.5, 0.3, 0.4])
    box = box.subdivide().subdivide()
    obj_v, obj_f = np.asarray(box.vertices), np.asarray(box.faces, dtype=np.int64)
    gt_obj = obj_v + bodies[0].mean(0) + [0.25, 0.0, 0.05]  # overlapping the GT body: contacts
    gt = Reconstruction(bodies[0], faces, object_vertices=gt_obj, object_faces=obj_f)
    pred = Reconstruction(bodies[1] + [0.02, 0.01, 0.0], faces, object_vertices=gt_obj + [0.03, -0.02, 0.0],
                          object_faces=obj_f)
    protocol = get_protocol("chore-paper", seed=5)
    ours = score_reconstruction(pred, gt, protocol, protocol.frame_rng("f"))
    previous = _previous_scores(pred, gt, protocol, protocol.frame_rng("f"))
    assert ours["contact_recall"] > 0 and ours["contact_precision"] > 0
    for key, value in previous.items():
        assert abs(ours[key] - value) <= 1e-12, key


def test_guide_table_search_equals_searchsorted_on_runs_of_empty_faces_and_exact_boundaries():
    """The sampler's face lookup (guide table, then a short walk, then binary search for stragglers) gives
    ``searchsorted(side="right")``'s indices: long runs of equal CDF entries (zero-area faces), values
    equal to CDF entries and to the table's bucket edges."""
    from chore_eval.geometry.sampling import _guide_table, _search_right

    rng = np.random.default_rng(4)
    areas = rng.random(3000) ** 4
    areas[100:160] = 0.0  # 60 zero-area faces in a row: a run longer than the walk
    areas[-5:] = 0.0  # and at the end
    cdf = (areas / areas.sum()).cumsum()
    cdf /= cdf[-1]
    guide = _guide_table(cdf)
    edges = np.arange(len(guide)) / len(guide)
    values = np.concatenate([rng.random(20_000), cdf, edges, np.nextafter(edges[1:], 0), [0.0]])
    values = values[values < 1.0]  # rng.random's range
    assert np.array_equal(_search_right(cdf, guide, values), cdf.searchsorted(values, side="right"))
    assert np.array_equal(guide, cdf.searchsorted(edges, side="right"))
