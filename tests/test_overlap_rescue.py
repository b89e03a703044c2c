"""The overlap rescue (chore_eval.fitting.rescue): a fit whose object ends off its mask is fitted again
with the mask anchor and the better fit is kept, by default, in both object fitters; a fit that lands is
returned untouched and the second fit never runs."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.methods import CategoryTemplate, PhosaOptions, joint_stage
from baselines.phosa.optimise import JointConfig, optimise_scene
from chore_eval.fitting.fit_config import RESCUE_MASK_ANCHOR, fit_profile
from chore_eval.fitting.method import ChoreOptions
from chore_eval.fitting.rescue import KEPT_FIRST, KEPT_RESCUED, rescue_anchor, rescue_fit
from chore_eval.fitting.view import fit_object_rescued
from chore_eval.render.silhouette import LOW_OVERLAP_IOU, mask_overlap
from tests.test_fit_mask_anchor import off_mask  # noqa: F401  (the CHORE fixture: a field 0.5 m off)
from tests.test_fit_object import _config, _perturbed, make_scene
from tests.test_phosa_mask_anchor import K, photo  # noqa: F401  (the PHOSA fixture: a raised ball)


def _never(_weight: float):
    raise AssertionError("the second fit ran for a fit that landed")


def test_a_fit_that_lands_is_kept_and_not_fitted_again():
    kept, record = rescue_fit("first", lambda fit: 0.6, _never, anchor=10.0)
    assert kept == "first" and not record.ran and record.kept == KEPT_FIRST and record.iou_before == 0.6
    kept, record = rescue_fit("first", lambda fit: None, _never, anchor=10.0)  # no mask: not measurable
    assert kept == "first" and not record.ran


def test_a_miss_is_fitted_again_and_the_higher_overlap_wins():
    ious = {"first": 0.1, "better": 0.7, "worse": 0.05}
    kept, record = rescue_fit("first", ious.get, lambda weight: "better", anchor=10.0)
    assert kept == "better" and record.rescued and record.ran and record.to_json()["kept"] == KEPT_RESCUED
    assert (record.iou_before, record.iou_after, record.anchor) == (0.1, 0.7, 10.0)
    kept, record = rescue_fit("first", ious.get, lambda weight: "worse", anchor=10.0)
    assert kept == "first" and record.ran and not record.rescued
    assert record.to_json()["kept"] == KEPT_FIRST and record.to_json()["iou_after"] == 0.05


def test_the_rescue_is_off_when_switched_off_or_when_every_fit_is_anchored():
    assert rescue_anchor(10.0, 0.0) == (10.0, "")
    assert rescue_anchor(0.0, 0.0)[0] == 0.0
    assert rescue_anchor(10.0, 5.0) == (0.0, "the mask anchor is on for every fit")
    kept, record = rescue_fit("first", lambda fit: 0.0, _never, anchor=0.0, reason="switched off")
    assert kept == "first" and record.to_json() == {
        "enabled": False, "ran": False, "threshold": LOW_OVERLAP_IOU, "anchor": 0.0, "iou_before": None,
        "iou_after": None, "kept": KEPT_FIRST, "rescued": False, "reason": "switched off"}


def test_the_fast_profiles_rescue_and_the_release_profile_does_not():
    assert fit_profile("fast").weights.rescue_anchor == RESCUE_MASK_ANCHOR
    assert fit_profile("release").weights.rescue_anchor == 0.0
    assert ChoreOptions(rescue=0.0).fit_config().weights.rescue_anchor == 0.0
    assert ChoreOptions(profile="release", rescue=50.0).fit_config().weights.rescue_anchor == 50.0


def _chore_fit(scene, init, fields, config):
    return fit_object_rescued(fields, scene.camera, scene.human, scene.faces, scene.parts, scene.template,
                              init, scene.obj_mask, scene.person_mask, config, np.random.default_rng(0))


def _iou(scene, fit) -> float:
    return mask_overlap(fit.vertices, scene.template.faces, scene.camera.K_eff, scene.obj_mask,
                        scene.person_mask).iou


def test_the_chore_fitter_rescues_an_object_its_field_puts_off_the_mask(off_mask):  # noqa: F811
    scene, fields, init = off_mask
    config = _config(object_points=200, sil_resolution=48)
    fit = _chore_fit(scene, init, fields, config)
    assert fit.rescue.ran and fit.rescue.rescued and fit.rescue.iou_before == 0.0
    assert _iou(scene, fit) > 0.4
    off = _chore_fit(scene, init, fields, config.replace(weights={"rescue_anchor": 0.0}))
    assert not off.rescue.ran and _iou(scene, off) == 0.0  # without it: the miss the rescue repairs


def test_the_chore_fitter_leaves_a_fit_that_lands_untouched():
    scene = make_scene("monitor")
    init, config = _perturbed(scene), _config()
    rescued = _chore_fit(scene, init, scene.fields, config)
    plain = _chore_fit(scene, init, scene.fields, config.replace(weights={"rescue_anchor": 0.0}))
    assert not rescued.rescue.ran and rescued.rescue.iou_before >= LOW_OVERLAP_IOU
    np.testing.assert_array_equal(rescued.vertices, plain.vertices)


def _phosa(scene, start, rescue):  # noqa: F811
    template = CategoryTemplate("basketball", scene.centered, scene.faces, scene.obj_parts, closed=True)
    options = PhosaOptions(joint=JointConfig(steps=120), rescue=rescue)
    result, record = joint_stage(scene, template, np.eye(3), start, options)
    placed = result.obj_scale * scene.centered @ result.rotation.T + result.translation
    return result, record, mask_overlap(placed, scene.faces, K, scene.obj_mask, scene.person_mask).iou


@pytest.mark.parametrize("start", ["on", "off"])
def test_the_phosa_joint_stage_rescues_a_ball_the_contact_term_drags_off(photo, start):  # noqa: F811
    scene, truth = photo
    t0 = truth.mean(0) + ([0.0, 0.0, 0.0] if start == "on" else [0.0, 0.35, 0.0])
    _, record, iou = _phosa(scene, t0, PhosaOptions().rescue)
    assert record.ran and record.rescued and record.iou_before < LOW_OVERLAP_IOU and iou > 0.5
    plain, off, _ = _phosa(scene, t0, 0.0)
    assert not off.ran
    unrescued = optimise_scene(scene, np.eye(3), t0, JointConfig(steps=120), cull_backfaces=True)
    np.testing.assert_array_equal(plain.translation, unrescued.translation)
