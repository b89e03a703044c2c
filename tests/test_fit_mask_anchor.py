"""The CHORE fitter's object stage on a photo-like case: the object field (the network's estimate) puts
the ball 0.5 m below its mask, so the silhouette phase starts with no overlap and has nothing to pull
with. By default the fit ends where the field is, off its mask; with the opt-in mask anchor it is moved
onto the mask before O2 and held near it through O3."""

from __future__ import annotations

import numpy as np
import pytest

from chore_eval.fitting.fields import OracleFields
from chore_eval.geometry.pca import pca_axes
from chore_eval.render.silhouette import mask_overlap
from tests.test_fit_object import _config, _fit, _init, make_scene


@pytest.fixture(scope="module")
def off_mask():
    scene = make_scene("basketball")
    shift = np.array([0.0, 0.5, 0.0])  # the field's object: 0.5 m below the one the mask shows
    wrong = scene.obj_vertices + shift
    fields = OracleFields(scene.human.vertices, scene.faces, scene.parts, wrong, scene.template.faces,
                          scene.human.vertices.mean(0), pca_axes(wrong))
    return scene, fields, _init(scene, scene.R, scene.center + shift, 1.0, points=200)


def _overlap(scene, fit):
    return mask_overlap(fit.vertices, scene.template.faces, scene.camera.K_eff, scene.obj_mask,
                        scene.person_mask)


def test_an_object_started_off_its_mask_recovers_overlap_only_with_the_anchor(off_mask):
    scene, fields, init = off_mask
    start = mask_overlap(init.s * (scene.template.vertices @ init.R.T + init.t), scene.template.faces,
                         scene.camera.K_eff, scene.obj_mask, scene.person_mask)
    assert start.iou == 0.0
    config = _config(object_points=200, sil_resolution=48)
    plain = _fit(scene, init, config, fields=fields)
    default = _overlap(scene, plain)
    assert default.iou == 0.0 and default.centre_offset_px > 40  # the silhouette never reached it
    anchored = _fit(scene, init, config.replace(weights={"mask_anchor": 1000.0}), fields=fields)
    assert anchored.phases["O2"].losses["mask"] < 0.1 * plain.phases["O2"].losses["mask"]
    overlap = _overlap(scene, anchored)
    assert overlap.iou > 0.4 and overlap.centre_offset_px < default.centre_offset_px / 3
