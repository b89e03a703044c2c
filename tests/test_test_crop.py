"""The test-time crop's zoom against the depth-aware training scale z0 / z_midhip (issue 15)."""

from __future__ import annotations

import numpy as np
import pytest

from chore_eval.body import body_center, load_body_model
from chore_eval.fitting.fit_config import FitQuirks
from chore_eval.geometry.camera import kinect_color_intrinsics, project
from chore_eval.model.inputs import InputError, camera_crop_side, crop_anchor_point, crop_side_at_test_time
from chore_eval.model.variants import DEFAULT_Z0, depth_aware_scale


def _seen_from_above(tilt_deg: float):
    """The free model's rest body as a Kinect looking down by ``tilt_deg`` sees it (camera frame)."""
    model = load_body_model("free", "neutral")
    pose = np.zeros(model.pose_size)
    pose[0] = np.pi + np.radians(tilt_deg)  # upside-down body model turned upright, facing the camera, tilted
    posed = model.pose_arrays(pose)
    return model, posed.vertices, posed.joints


@pytest.mark.parametrize("tilt", [0.0, 25.0])
@pytest.mark.parametrize("where", [(0.0, 0.0, 2.2), (0.3, -0.2, 2.9), (-0.25, 0.3, 3.6), (0.1, 0.1, 1.8)])
def test_mid_hip_rule_zooms_by_the_training_scale(tilt: float, where: tuple[float, float, float]) -> None:
    """A body with exact keypoints, off the optical axis at several depths: the mid-hip rule's zoom is
    chore-prep's scale z0 / z_midhip (to 1e-4); seen from above as the Kinects see it, the release's
    vertex mean at z0 zooms by ≥ 5 % more (the vertex mean lies nearer the camera than the mid-hip)."""
    model, verts, joints = _seen_from_above(tilt)
    shift = np.asarray(where) - body_center(joints)
    verts, joints = verts + shift, joints + shift
    b25 = np.asarray(model.body25(verts, joints))
    K = kinect_color_intrinsics()
    openpose = np.concatenate([project(b25, K), np.full((25, 1), 0.9)], axis=1)
    scale = depth_aware_scale(body_center(joints))
    assert scale == pytest.approx(DEFAULT_Z0 / where[2])
    base = camera_crop_side(K)
    midhip = crop_side_at_test_time(openpose, verts, b25, K, anchor="mid-hip") / base
    release = crop_side_at_test_time(openpose, verts, b25, K, anchor="vertex-mean") / base
    assert midhip == pytest.approx(scale, rel=1e-4)
    if tilt:
        assert release > 1.05 * midhip


def test_anchor_points_and_the_quirk_switch() -> None:
    model, verts, joints = _seen_from_above(25.0)
    b25 = np.asarray(model.body25(verts, joints))
    assert np.allclose(crop_anchor_point("mid-hip", verts, b25), body_center(joints))
    assert np.allclose(crop_anchor_point("vertex-mean", verts, b25), verts.mean(axis=0))
    with pytest.raises(ValueError, match="crop anchor"):
        crop_anchor_point("pelvis", verts, b25)
    assert FitQuirks().crop_anchor == "mid-hip" and FitQuirks.release().crop_anchor == "vertex-mean"
    with pytest.raises(ValueError, match="test-crop anchor"):
        FitQuirks(crop_anchor="pelvis")


def test_width_or_height() -> None:
    """A wide detected box against a tall projected one: the release's rule scales by the heights, the
    mid-hip rule by the detected box's longer side (the widths)."""
    K = kinect_color_intrinsics()
    body = np.array([[-0.1, -0.8, 2.2], [0.1, 0.8, 2.2], [0.0, 0.0, 2.2]])  # tall, 1.6 × 0.2 m
    uv = project(body, K)
    detected = uv.copy()
    detected[:, 0] = K[0, 2] + 20.0 * (uv[:, 0] - K[0, 2])  # 4 m wide: a wide box, 1.6 m tall
    body25 = np.zeros((25, 3))
    body25[:3], body25[8] = body, body[2]
    openpose = np.zeros((25, 3))  # joints 3..24 undetected
    openpose[:3] = np.concatenate([detected, np.ones((3, 1))], axis=1)
    release = crop_side_at_test_time(openpose, body, body25, K, anchor="vertex-mean")  # mean at z0
    assert release == pytest.approx(camera_crop_side(K), rel=1e-9)  # heights agree: no zoom
    midhip = crop_side_at_test_time(openpose, body25, body25, K)
    assert midhip > 15 * camera_crop_side(K)  # 20× wider: the body is taken as 20× nearer


def test_degenerate_boxes_raise_input_errors() -> None:
    K = kinect_color_intrinsics()
    body25 = np.zeros((25, 3))
    body25[:, 2] = 2.2  # every joint at one point: the projected box has no size
    detected = np.array([1000.0, 700.0]) + np.arange(25)[:, None]  # a real box
    openpose = np.concatenate([detected, np.ones((25, 1))], axis=1)
    for anchor in ("mid-hip", "vertex-mean"):
        with pytest.raises(InputError, match="degenerate"):
            crop_side_at_test_time(openpose, body25, body25, K, anchor=anchor)
