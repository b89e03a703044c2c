"""The one GT loader: a frame's fits, meshes, body centre, object pose and masks in a view's camera frame."""

from __future__ import annotations

import numpy as np
import pytest

from chore_eval.behave import BehaveFormatError, BehaveRoot, read_mesh, read_person_fit
from chore_eval.behave.groundtruth import load_view_ground_truth
from chore_eval.body import load_body_model


def _first_frame(root: BehaveRoot):
    seq = root.sequences()[0]
    return seq, seq.frames()[0]


def test_synthetic_frame_in_every_view(synth_root):
    root = BehaveRoot(synth_root)
    seq, frame = _first_frame(root)
    views = {k: load_view_ground_truth(root, seq.name, frame.name, k, body="required", check_mesh=True,
                                       require_object=True, masks=True) for k in (0, 1)}
    person_world, _ = read_mesh(frame.person_fit_paths()[1])
    fit = read_person_fit(frame.person_fit_paths()[0])
    model = load_body_model("free", seq.gender)
    vertices, joints = model.pose_arrays(fit["pose"], fit["betas"], fit["trans"])
    for k, gt in views.items():
        calib = root.calibration(seq, k)
        np.testing.assert_allclose(gt.body_vertices, calib.world_to_camera(person_world), atol=1e-12)
        np.testing.assert_allclose(gt.joints, calib.world_to_camera(joints), atol=1e-9)
        np.testing.assert_allclose(gt.body_center, 0.5 * (gt.joints[1] + gt.joints[2]), atol=1e-9)
        assert gt.body_fit_gap < 1e-4  # the GT mesh is the free model posed by the fit
        assert gt.body_model.num_vertices == len(person_world) and gt.person_fit is not None
        obj = gt.obj
        centred = obj.template.centred
        np.testing.assert_allclose(obj.vertices, centred @ obj.rotation.T + obj.translation, atol=1e-5)
        np.testing.assert_allclose(obj.rotation @ obj.rotation.T, np.eye(3), atol=1e-12)
        assert obj.fit_gap < 1e-5
        assert gt.person_mask.shape == gt.obj_mask.shape == calib.color_size[::-1]
        assert gt.person_mask.dtype == bool and gt.person_mask.any()
    # One scene seen from two views: view 0's GT moved to the world and on to view 1 is view 1's GT.
    c0, c1 = root.calibration(seq, 0), root.calibration(seq, 1)
    R0, t0 = c0.world_to_local
    to_world = (views[0].obj.vertices - t0) @ R0
    np.testing.assert_allclose(c1.world_to_camera(to_world), views[1].obj.vertices, atol=1e-9)
    assert views[1].obj.vertices[:, 2].mean() > 0.5  # in front of the camera


def test_body_modes_on_a_mesh_no_body_model_poses(behave_tree_writer):
    root = BehaveRoot(behave_tree_writer)
    seq, frame = _first_frame(root)
    mesh_only = load_view_ground_truth(root, seq.name, frame.name, 1, body="none")
    assert mesh_only.person_fit is None and mesh_only.joints is None and mesh_only.body_note == ""
    optional = load_view_ground_truth(root, seq.name, frame.name, 1)
    assert optional.person_fit["pose"].shape == (156,)
    assert optional.joints is None and "no body model with" in optional.body_note  # a capsule stand-in
    with pytest.raises(ValueError, match="person_fit.ply: no body model with"):
        load_view_ground_truth(root, seq.name, frame.name, 1, body="required")
    assert optional.obj is not None and optional.person_mask is None


def test_a_frame_without_object_files(behave_tree_writer):
    root = BehaveRoot(behave_tree_writer)
    seq, frame = _first_frame(root)
    for path in frame.object_fit_paths():
        path.unlink()
    assert load_view_ground_truth(root, seq.name, frame.name, 1, body="none").obj is None
    with pytest.raises(BehaveFormatError, match="_fit.pkl"):
        load_view_ground_truth(root, seq.name, frame.name, 1, body="none", require_object=True)


def test_object_without_its_mesh_file_is_the_posed_template(behave_tree_writer):
    root = BehaveRoot(behave_tree_writer)
    seq, frame = _first_frame(root)
    full = load_view_ground_truth(root, seq.name, frame.name, 2, body="none")
    frame.object_fit_paths()[1].unlink()
    posed = load_view_ground_truth(root, seq.name, frame.name, 2, body="none")
    np.testing.assert_allclose(posed.obj.vertices, full.obj.vertices, atol=1e-5)
    assert full.obj.fit_gap < 1e-5 and posed.obj.fit_gap is None
    np.testing.assert_array_equal(posed.obj.faces, root.template(seq.object).faces)
