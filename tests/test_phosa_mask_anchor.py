"""A held object on a photo whose mocap arm is far from the object's mask: the contact term drags the
object off its mask (the cause found on the release's example photo), and the mask anchor keeps it on."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from baselines.phosa.heuristics import derive_parts, load_heuristics
from baselines.phosa.optimise import JointConfig, Scene, optimise_scene
from chore_eval.body import PART_NAMES
from chore_eval.geometry.camera import intrinsics_matrix
from chore_eval.render.silhouette import RenderBox, exact_mask, mask_overlap
from chore_eval.synth.procedural import build_template

K = intrinsics_matrix(500.0, 500.0, 256.0, 192.0)
W, H = 512, 384


def _image_mask(vertices, faces):
    return exact_mask(vertices, faces, K, RenderBox(0, 0, W, H, W, H))


def _box(extents, centre):
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


@pytest.fixture(scope="module")
def photo():
    """A torso and, beside it, a hanging forearm (the mocap arm), and a ball raised 0.8 m above the arm:
    the photo's situation, where the body's arm is nowhere near the ball's mask."""
    ball = build_template("basketball")
    centred = ball.vertices - ball.vertices.mean(0)
    truth = centred + [0.3, -0.55, 2.5]
    torso = _box((0.35, 0.7, 0.25), (-0.15, 0.1, 2.5))
    arms = [_box((0.1, 0.4, 0.1), (0.3, 0.5, 2.5)), _box((0.1, 0.4, 0.1), (-0.45, 0.5, 2.5))]
    body = trimesh.util.concatenate([torso, *arms])
    vertices, faces = np.asarray(body.vertices), np.asarray(body.faces)
    parts = np.full(len(vertices), PART_NAMES.index("torso"))
    parts[8:16], parts[16:24] = PART_NAMES.index("left_forearm"), PART_NAMES.index("right_forearm")
    heuristics = load_heuristics()["basketball"]
    person_mask = _image_mask(vertices, faces)
    obj_mask = _image_mask(truth, ball.faces) & ~person_mask
    scene = Scene(centered=centred, faces=ball.faces, obj_parts=derive_parts(heuristics, centred, ball.faces),
                  body_vertices=vertices, body_faces=faces, body_parts=parts, K=K, obj_mask=obj_mask,
                  person_mask=person_mask, heuristics=heuristics)
    return scene, truth


@pytest.mark.parametrize("start", ["on", "off"])
def test_the_mask_anchor_keeps_or_brings_a_held_object_onto_its_mask(photo, start):
    scene, truth = photo
    t0 = truth.mean(0) + ([0.0, 0.0, 0.0] if start == "on" else [0.0, 0.35, 0.0])  # off: 70 px lower
    start_iou = mask_overlap(scene.centered + t0, scene.faces, K, scene.obj_mask, scene.person_mask).iou
    assert (start_iou > 0.8) if start == "on" else (start_iou == 0.0)
    results = {}
    for anchor in (0.0, 10.0):
        fit = optimise_scene(scene, np.eye(3), t0, JointConfig(steps=120, w_mask_anchor=anchor))
        placed = fit.obj_scale * scene.centered @ fit.rotation.T + fit.translation
        results[anchor] = mask_overlap(placed, scene.faces, K, scene.obj_mask, scene.person_mask)
    assert results[0.0].iou < 0.3  # today's default: the contact term wins, the ball ends off its mask
    assert results[10.0].iou > 0.5 and results[10.0].centre_offset_px < 10.0
