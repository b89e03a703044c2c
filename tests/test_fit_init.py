"""Fitter initialisation: rotation from PCA axes, field estimates from exact fields, body and object
starts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chore_eval.behave import BehaveRoot
from chore_eval.body import body_center, load_body_model, smpl_to_smplh_pose
from chore_eval.fitting.fit_config import fit_profile
from chore_eval.fitting.human import stratified_vertices, vertex_areas
from chore_eval.fitting.oracle import oracle_view
from chore_eval.fitting.start import (
    FieldEstimates,
    FitTemplate,
    body_center_target,
    field_estimates,
    human_init,
    object_init,
    rotation_candidates,
    rotation_init,
)
from chore_eval.geometry.pca import pca_axes
from chore_eval.geometry.rotations import random_rotations, rotation_angle_deg


def _asymmetric_template(rng: np.random.Generator) -> np.ndarray:
    """A point set with three distinct variances and no mirror symmetry (a skewed blob)."""
    pts = rng.normal(size=(400, 3)) * np.array([0.4, 0.2, 0.08])
    pts[:, 0] += 0.3 * pts[:, 1] ** 2  # bend: breaks the mirror planes
    return pts - pts.mean(0)


def test_rotation_init_is_exact_from_exact_axes() -> None:
    rng = np.random.default_rng(0)
    T = _asymmetric_template(rng)
    A = pca_axes(T)
    for R in random_rotations(25, rng):
        posed = 1.1 * T @ R.T + np.array([0.3, -0.2, 2.4])
        B = pca_axes(posed)
        assert np.allclose(rotation_init(B, A), R, atol=1e-9)
        # The matrix target and the identity mode.
        assert np.allclose(rotation_init(R, A, target="matrix"), R, atol=1e-9)
        assert np.allclose(rotation_init(B, A, mode="identity"), np.eye(3))
        # Two axes flipped (the sign ambiguity): one of the four candidates is R again.
        D = np.diag([1.0, -1.0, -1.0])
        wrong = rotation_init(D @ B, A)
        assert rotation_angle_deg(wrong, R) > 90
        assert min(np.abs(c - R).max() for c in rotation_candidates(wrong, A)) < 1e-9
    # The release's SVD noise moves the result by a hair, reproducibly.
    noisy = rotation_init(B, A, noise=1e-4, rng=np.random.default_rng(1))
    assert 0 < rotation_angle_deg(noisy, R) < 0.05


def test_stratified_vertices_cover_every_part() -> None:
    model = load_body_model("free", "neutral")
    labels = np.asarray(model.part_labels)
    ids = stratified_vertices(labels, vertex_areas(model.template, model.faces), 1500, 60,
                              np.random.default_rng(0))
    assert len(ids) == 1500 and len(np.unique(ids)) == 1500
    counts = np.bincount(labels[ids], minlength=14)
    assert counts.min() >= 60
    assert np.array_equal(ids, stratified_vertices(labels, vertex_areas(model.template, model.faces), 1500,
                                                   60, np.random.default_rng(0)))
    everything = stratified_vertices(labels, np.ones(len(labels)), None, 60, np.random.default_rng(0))
    assert len(everything) == len(labels)


def test_human_init_places_the_mid_hip() -> None:
    model = load_body_model("free", "male")
    pose = np.random.default_rng(3).normal(scale=0.1, size=72)
    center = np.array([0.1, -0.05, 2.2])
    start = human_init(model, pose, np.zeros(10), center)
    with torch.no_grad():
        out = model(pose=torch.as_tensor(start.pose[None]), betas=torch.as_tensor(start.betas[None]),
                    trans=torch.as_tensor(start.trans[None]))
    assert np.allclose(body_center(out.joints[0].numpy()), center, atol=1e-6)
    assert np.allclose(start.pose, smpl_to_smplh_pose(pose))  # the toolkit's 72 → 156 mapping
    assert np.allclose(start.pose0, pose[3:66])
    release = human_init(model, pose, np.zeros(10), center, origin_at_center=True)
    assert np.allclose(release.trans, center)


def test_object_init_translation_rules() -> None:
    rng = np.random.default_rng(4)
    T = _asymmetric_template(rng)
    faces = np.array([[0, 1, 2], [0, 2, 3], [1, 2, 3], [0, 1, 3]])
    template = FitTemplate("blob", T[:4] - T[:4].mean(0), faces, pca_axes(T), closed=False)
    est = FieldEstimates(body_center=np.array([0.05, 0.1, 2.3]), object_offset=np.array([0.4, 0.1, -0.1]),
                         rotation_mean=template.axes, human_points=np.zeros((0, 3)),
                         object_points=np.zeros((0, 3)), human_parts=np.zeros(0))
    cfg = fit_profile("fast")
    h = np.array([0.05, 0.1, 2.2])
    fitted = np.array([0.0, 0.12, 2.21])
    init = object_init(est, h, fitted, 1.05, template, cfg, np.random.default_rng(0))
    assert np.allclose(1.05 * init.t, h + est.object_offset) and init.s == 1.05
    assert np.allclose(init.R, np.eye(3), atol=1e-9) and init.samples.shape == (1000, 3)
    release_t = cfg.replace(quirks={"scale_multiplies_init_t": True})
    quirky = object_init(est, h, fitted, 1.05, template, release_t, np.random.default_rng(0))
    assert np.allclose(quirky.t, h + est.object_offset)  # the release: centre s0·(ĥ + ō)
    body = object_init(est, h, fitted, 1.05, template, cfg.replace(ablation={"translation_init": "body"}),
                       np.random.default_rng(0))
    assert np.allclose(1.05 * body.t, fitted)
    four = cfg.replace(ablation={"rotation_init": "field-best4"})
    best4 = object_init(est, h, fitted, 1.05, template, four, np.random.default_rng(0))
    assert best4.candidates.shape == (4, 3, 3)


@pytest.mark.slow
def test_rays_estimates_recover_exact_fields(synth_root) -> None:
    """On exact fields, the rays init finds points on both surfaces and recovers the body centre, the
    object offset and the rotation target; the neural init agrees."""
    root = BehaveRoot(synth_root)
    seq = next(s for s in root.sequences() if s.object == "boxmedium")
    view = oracle_view(root, seq.name, seq.frames()[0].name, 1)
    cfg = fit_profile("fast")
    est = field_estimates(view.fields, view.camera, view.person_mask, view.obj_mask,
                          np.random.default_rng(0), cfg)
    f = view.fields
    assert np.allclose(est.body_center, f.body_center, atol=1e-6)
    assert np.allclose(est.object_offset, f.object_offset, atol=1e-6)
    assert np.allclose(est.rotation_mean, f.rotation, atol=1e-9)
    for points, query in ((est.human_points, f.human), (est.object_points, f.object)):
        assert len(points) >= cfg.estimates.min_points
        assert np.median(query.unsigned_distance(points)) < 0.004
    assert est.counts["human_rays"] == cfg.estimates.pixels
    assert body_center_target(est, view.camera)[2] == pytest.approx(view.camera.z0)
    neural = field_estimates(f, view.camera, view.person_mask, view.obj_mask, np.random.default_rng(0),
                             cfg.replace(init="neural", estimates={"neural_points": 300,
                                                                   "neural_initial": 3000}))
    assert neural.mode == "neural" and len(neural.object_points) > 0
    assert np.allclose(neural.object_offset, f.object_offset, atol=1e-6)
