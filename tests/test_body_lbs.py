"""Torch LBS against an independent numpy LBS, on random model files written in the official layouts
(chumpy-style pickles with a sparse regressor, and .npz), plus gradients, dtypes and pose layouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from chore_eval.body import (
    evaluation_joints,
    load_body_model,
    quality,
    read_model_file,
    smpl_to_smplh_pose,
    smplh_to_smpl_pose,
)
from chore_eval.body.model import BodyModel
from tests.fixtures.body_files import random_model_arrays, write_npz, write_official_pkl


def numpy_lbs(
    arrays: dict[str, np.ndarray], pose: np.ndarray, betas: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Reference SMPL forward written with 4×4 matrices and loops (one body, float64)."""
    template = np.asarray(arrays["v_template"])
    shapedirs = np.asarray(arrays["shapedirs"])[..., : len(betas)]
    parents = np.asarray(arrays["kintree_table"])[0].astype(np.int64)
    num_j = len(parents)
    v = template + shapedirs @ betas
    joints = np.asarray(arrays["J_regressor"]) @ v
    rot = Rotation.from_rotvec(pose.reshape(num_j, 3)).as_matrix()
    if "posedirs" in arrays:
        feature = (rot[1:] - np.eye(3)).ravel()
        v = v + np.asarray(arrays["posedirs"]) @ feature
    world = []
    for j in range(num_j):
        local = np.eye(4)
        local[:3, :3] = rot[j]
        parent = parents[j] if j > 0 else -1
        local[:3, 3] = joints[j] - (joints[parent] if parent >= 0 else 0.0)
        world.append(local if parent < 0 else world[parent] @ local)
    skin = []
    for j in range(num_j):
        unbind = np.eye(4)
        unbind[:3, 3] = -joints[j]
        skin.append(world[j] @ unbind)
    skin = np.stack(skin)
    out = np.empty_like(v)
    for i in range(len(v)):
        blended = np.tensordot(arrays["weights"][i], skin, axes=1)
        out[i] = blended[:3, :3] @ v[i] + blended[:3, 3]
    return out, np.stack([w[:3, 3] for w in world])


@pytest.fixture(scope="module")
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.mark.parametrize("num_joints", [52, 24])
@pytest.mark.parametrize("protocol", [0, 2])
def test_official_pkl_posing_matches_numpy_lbs(tmp_path, num_joints, protocol):
    rng = np.random.default_rng(num_joints + protocol)
    arrays = random_model_arrays(rng, num_joints=num_joints)
    path = write_official_pkl(tmp_path / "SMPLH_male.pkl", arrays, protocol=protocol)
    data = path.read_bytes()
    assert b"chumpy" in data
    if protocol == 0:
        assert b"numpy.core.multiarray" in data and b"scipy.sparse.csc\n" in data
    model = BodyModel(read_model_file(path))
    assert model.num_joints == num_joints and model.has_pose_correctives
    # the structural quality checks hold for any loaded model
    assert quality.skinning_row_sum_error(model) < 1e-9
    assert quality.regressor_row_sum_error(model) < 1e-9
    assert quality.rest_reproduction_error(model) < 1e-6  # buffers are float32
    pose = rng.normal(scale=0.6, size=(3, 3 * num_joints))
    betas = rng.normal(size=(3, 10))
    trans = rng.normal(size=(3, 3))
    out = model(pose=torch.as_tensor(pose), betas=torch.as_tensor(betas), trans=torch.as_tensor(trans))
    assert out.vertices.dtype == torch.float64
    for b in range(3):
        ref_v, ref_j = numpy_lbs(arrays, pose[b], betas[b])
        np.testing.assert_allclose(out.vertices[b].numpy(), ref_v + trans[b], atol=1e-6)
        np.testing.assert_allclose(out.joints[b].numpy(), ref_j + trans[b], atol=1e-6)


def test_npz_layout_matches_pkl(tmp_path, rng):
    arrays = random_model_arrays(rng)
    pkl = BodyModel(read_model_file(write_official_pkl(tmp_path / "a.pkl", arrays)))
    npz = BodyModel(read_model_file(write_npz(tmp_path / "a.npz", arrays)))
    pose = torch.as_tensor(rng.normal(scale=0.5, size=(2, 156)))
    betas = torch.as_tensor(rng.normal(size=(2, 10)))
    np.testing.assert_allclose(
        npz(pose=pose, betas=betas).vertices.numpy(), pkl(pose=pose, betas=betas).vertices.numpy(), atol=1e-9
    )
    np.testing.assert_array_equal(npz.faces, pkl.faces)
    assert npz.faces.dtype == np.int64


def test_float32_and_fewer_betas(tmp_path, rng):
    arrays = random_model_arrays(rng, posedirs=False)
    model = BodyModel(read_model_file(write_npz(tmp_path / "m.npz", arrays)))
    assert not model.has_pose_correctives
    pose = rng.normal(scale=0.5, size=(1, 156))
    betas = rng.normal(size=(1, 4))  # fewer than the model's 10: the rest count as zero
    out = model(
        pose=torch.as_tensor(pose, dtype=torch.float32), betas=torch.as_tensor(betas, dtype=torch.float32)
    )
    assert out.vertices.dtype == torch.float32
    ref_v, _ = numpy_lbs(arrays, pose[0], betas[0])
    np.testing.assert_allclose(out.vertices[0].numpy(), ref_v, atol=1e-4)


def test_gradients_match_finite_differences(tmp_path):
    rng = np.random.default_rng(7)
    arrays = random_model_arrays(rng, num_joints=24, num_vertices=30)
    model = BodyModel(read_model_file(write_npz(tmp_path / "g.npz", arrays)))
    pose = torch.tensor(rng.normal(scale=0.4, size=(1, 72)), requires_grad=True)
    betas = torch.tensor(rng.normal(size=(1, 10)), requires_grad=True)
    trans = torch.tensor(rng.normal(size=(1, 3)), requires_grad=True)

    def f(p, b, t):
        out = model(pose=p, betas=b, trans=t)
        return out.vertices.sum(dim=(1, 2)) * 0.1 + (out.joints**2).sum()

    assert torch.autograd.gradcheck(f, (pose, betas, trans), eps=1e-6, atol=1e-5)


def test_smpl_pose_on_smplh_model_and_conversions(tmp_path, rng):
    arrays = random_model_arrays(rng)
    model = BodyModel(read_model_file(write_npz(tmp_path / "h.npz", arrays)))
    pose72 = rng.normal(scale=0.5, size=(2, 72))
    pose156 = smpl_to_smplh_pose(pose72)
    assert pose156.shape == (2, 156)
    np.testing.assert_array_equal(pose156[:, :69], pose72[:, :69])
    # SMPL's right hand (joint 23) fills SMPL-H joint 37 (right index1), as the challenge does.
    np.testing.assert_array_equal(pose156[:, 111:114], pose72[:, 69:72])
    assert not pose156[:, 69:111].any() and not pose156[:, 114:].any()
    np.testing.assert_array_equal(smplh_to_smpl_pose(pose156), pose72)
    t72 = torch.as_tensor(pose72)
    np.testing.assert_allclose(
        model(pose=t72).vertices.numpy(), model(pose=torch.as_tensor(pose156)).vertices.numpy()
    )
    assert torch.equal(smplh_to_smpl_pose(smpl_to_smplh_pose(t72)), t72)


def test_evaluation_joints_pick_0_to_22_and_37():
    joints = np.arange(52 * 3, dtype=float).reshape(52, 3)
    ev = evaluation_joints(joints)
    assert ev.shape == (24, 3)
    np.testing.assert_array_equal(ev[:23], joints[:23])
    np.testing.assert_array_equal(ev[23], joints[37])
    with pytest.raises(ValueError, match="52"):
        evaluation_joints(np.zeros((30, 3)))


def test_bad_inputs_raise_clear_errors():
    model = load_body_model("free")
    with pytest.raises(ValueError, match="pose must be"):
        model(pose=torch.zeros(1, 100))
    with pytest.raises(ValueError, match="betas"):
        model(pose=torch.zeros(1, 156), betas=torch.zeros(1, 11))
    with pytest.raises(ValueError, match="batch"):
        model(pose=torch.zeros(2, 156), betas=torch.zeros(3, 10))
    with pytest.raises(TypeError, match="floating point"):
        model(pose=torch.zeros(1, 156, dtype=torch.int64))
