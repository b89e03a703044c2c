"""Predictor (encode once, query with gradients), test-time crop, neural reconstruction."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from chore_eval.behave.demo_layout import mask_union_center
from chore_eval.geometry.camera import (
    behave_resize_scale,
    chore_image_intrinsics,
    kinect_color_intrinsics,
    project,
)
from chore_eval.geometry.rotations import random_rotations
from chore_eval.model.checkpoint import CheckpointError, save_checkpoint
from chore_eval.model.generator import neural_reconstruction, project_to_zero_level, surface_points
from chore_eval.model.inputs import (
    InputError,
    base_crop_side,
    camera_crop_side,
    crop_side_at_test_time,
    prepare_test_view,
)
from chore_eval.model.network import ChoreNet
from chore_eval.model.predictor import ChorePredictor, PointFields
from tests.fixtures.model_items import make_item, micro_config


@pytest.fixture(scope="module")
def predictor() -> ChorePredictor:
    torch.manual_seed(0)
    cfg = micro_config()
    return ChorePredictor(ChoreNet(cfg.model), cfg)


def _view(predictor: ChorePredictor):
    item = make_item(np.random.default_rng(1), resolution=64)
    return predictor.encode(item["image"], item["K"], item["crop"]), item


def test_query_has_gradients_wrt_points_only(predictor) -> None:
    view, item = _view(predictor)
    pts = torch.as_tensor(item["points"][:100]).requires_grad_(True)
    fields = predictor.query(view, pts)
    assert fields.udf_human.shape == (100,) and fields.part_logits.shape == (100, 14)
    assert fields.rotation.shape == (100, 3, 3) and fields.body_center.shape == (100, 3)
    (fields.udf_human.clamp(max=0.1).mean() + fields.object_offset.sum()).backward()
    assert pts.grad is not None and pts.grad[fields.inside].abs().sum() > 0
    assert all(p.grad is None for p in predictor.model.parameters())
    # Chunked queries give the same fields; points off the crop get the outside UDF.
    chunked = predictor.query(view, pts.detach(), chunk=7)
    assert torch.allclose(chunked.udf_object, fields.udf_object.detach(), atol=1e-6)
    off = predictor.query(view, torch.tensor([[50.0, 0.0, 2.2]]))
    assert not off.inside[0] and off.udf_human.item() == 5.0 and off.udf_object.item() == 5.0
    with pytest.raises(ValueError, match=r"points must be \(N, 3\)"):
        predictor.query(view, torch.zeros(4, 2))


def test_checkpoint_round_trip_gives_the_same_fields(predictor, tmp_path) -> None:
    path = save_checkpoint(
        tmp_path / "m.pt", {"model": predictor.model.state_dict(), "config": predictor.config.to_dict()}
    )
    loaded = ChorePredictor.from_checkpoint(path, device="cpu")
    view_a, item = _view(predictor)
    view_b, _ = _view(loaded)
    pts = torch.as_tensor(item["points"][:64])
    assert torch.equal(predictor.query(view_a, pts).udf_human, loaded.query(view_b, pts).udf_human)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt"):
        ChorePredictor.from_checkpoint(tmp_path / "bad.pt", device="cpu")


def test_test_time_crop_scales_with_apparent_size() -> None:
    K = kinect_color_intrinsics()
    rng = np.random.default_rng(0)
    joints = rng.uniform([-0.3, -0.8, -0.1], [0.3, 0.8, 0.1], size=(25, 3))  # tall: 1.6 m × 0.6 m
    for depth in (1.1, 2.2, 4.4):
        seen = joints + np.array([0.0, 0.0, depth])
        openpose = np.concatenate([project(seen, K), np.ones((25, 1))], axis=1)
        side = crop_side_at_test_time(openpose, seen, seen, K)  # exact keypoints: z0 / z_midhip exactly
        assert side == pytest.approx(1200 * 2.2 / seen[8, 2], rel=1e-5)
        release = crop_side_at_test_time(openpose, seen, seen, K, anchor="vertex-mean")
        assert release == pytest.approx(1200 * 2.2 / depth, rel=0.03)
    low = openpose.copy()
    low[:, 2] = 0.1
    with pytest.raises(InputError, match="OpenPose joints above confidence"):
        crop_side_at_test_time(low, seen, seen, K)


def test_prepare_test_view_centres_on_the_masks() -> None:
    K = kinect_color_intrinsics(0.25)
    color = np.full((384, 512, 3), 90, np.uint8)
    person = np.zeros((384, 512), bool)
    person[100:300, 200:260] = True
    obj = np.zeros_like(person)
    obj[250:300, 260:330] = True
    joints = np.random.default_rng(2).uniform([-0.3, -0.8, 2.1], [0.3, 0.8, 2.3], size=(25, 3))
    openpose = np.concatenate([project(joints, K), np.ones((25, 1))], axis=1)
    view = prepare_test_view(color, person, obj, K, openpose, joints, joints, resolution=64)
    image, crop = view.image, view.crop
    assert image.shape == (5, 64, 64) and image.dtype == np.uint8
    assert crop[:2] == pytest.approx([(200 + 329) / 2, (100 + 299) / 2])
    assert crop[2] == pytest.approx(300 * 2.2 / joints.mean(0)[2], rel=0.05)
    assert image[3].any() and image[4].any()
    with pytest.raises(InputError, match="empty"):
        prepare_test_view(color, person & False, obj & False, K, openpose, joints, joints, resolution=64)


@pytest.mark.parametrize("size", [(2048, 1536), (1024, 768), (1920, 1080), (223, 616), (1080, 1920),
                                  (600, 600)])
@pytest.mark.parametrize("camera", ["chore-rule", "user"])
def test_a_photo_of_any_shape_shows_the_person_as_the_training_crop_does(size, camera) -> None:
    """Under CHORE's camera of a photo (any size or shape) or the user's intrinsics, a body at z0 fills
    the test crop as it fills the 1200-pixel crop of BEHAVE's 2048 × 1536 colour space; under the rule
    the crop is the release's 1200/s (portrait photos: s by their height)."""
    w, h = size
    rng = np.random.default_rng(3)
    joints = rng.uniform([-0.3, -0.8, 2.1], [0.3, 0.8, 2.3], size=(25, 3))
    person = np.zeros((h, w), bool)
    person[h // 4: 3 * h // 4, w // 3: 2 * w // 3] = True
    if camera == "chore-rule":
        K = chore_image_intrinsics(size, mask_union_center(person, person))
    else:  # a phone-like camera: focal length 0.8 of the longer side
        K = np.array([[0.8 * max(size), 0, w / 2], [0, 0.8 * max(size), h / 2], [0, 0, 1.0]])
    openpose = np.concatenate([project(joints, K), np.ones((25, 1))], axis=1)
    view = prepare_test_view(np.zeros((h, w, 3), np.uint8), person, person, K, openpose, joints, joints,
                             resolution=64)
    in_behave = np.ptp(project(joints, kinect_color_intrinsics())[:, 1]) / 1200
    assert np.ptp(openpose[:, 1]) / view.crop[2] == pytest.approx(in_behave, rel=0.05)
    if camera == "chore-rule":
        assert view.base_side == pytest.approx(1200 / behave_resize_scale(size))
    if size[0] * 3 == size[1] * 4:  # BEHAVE-shaped Kinect 1 views: the training crop's side
        assert camera_crop_side(kinect_color_intrinsics(w / 2048)) == pytest.approx(base_crop_side(w))


def _sphere(center: np.ndarray, radius: float, clamp: float = 0.1):
    c = torch.as_tensor(center, dtype=torch.float32)
    return lambda p: ((p - c).norm(dim=-1) - radius).abs().clamp(max=clamp)


def test_projection_reaches_the_zero_level_of_a_sphere() -> None:
    center, radius = np.array([0.1, -0.05, 2.2]), 0.3
    start = torch.as_tensor(
        center + np.random.default_rng(0).normal(scale=0.2, size=(500, 3)), dtype=torch.float32
    )
    moved, f = project_to_zero_level(_sphere(center, radius, clamp=2.0), start, steps=3)
    assert f.max().item() < 1e-4
    assert np.abs(np.linalg.norm(moved.numpy() - center, axis=1) - radius).max() < 1e-4


def test_surface_points_recover_a_sphere_within_a_millimetre() -> None:
    center, radius = np.array([0.1, -0.05, 2.2]), 0.3
    rng = np.random.default_rng(0)
    pts = surface_points(_sphere(center, radius), rng, count=3000, initial=6000)
    assert pts.shape == (3000, 3)
    dist = np.abs(np.linalg.norm(pts - center, axis=1) - radius)
    assert dist.max() < 1e-3

    # Complete: GT points are about as close to the reconstruction as to a uniform sample of its size.
    def on_sphere(n: int) -> np.ndarray:
        dirs = rng.normal(size=(n, 3))
        return center + radius * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)

    gt = on_sphere(2000)
    nearest = lambda a: np.sqrt(((gt[:, None] - a[None]) ** 2).sum(-1)).min(axis=1)  # noqa: E731
    assert nearest(pts).mean() < 1.6 * nearest(on_sphere(len(pts))).mean()
    assert nearest(pts).max() < 0.12  # no large hole
    # A field with no zero level in the box yields nothing rather than looping forever.
    far = surface_points(_sphere(np.array([0, 0, 20.0]), 0.1), rng, count=100, initial=500, max_rounds=2)
    assert far.shape == (0, 3)


class _AnalyticPredictor:
    """A stand-in predictor with exact fields: a sphere human, a sphere object, fixed pose fields."""

    device = torch.device("cpu")

    def __init__(self, R: np.ndarray):
        self.human = _sphere(np.array([0.0, 0.0, 2.2]), 0.25)
        self.obj = _sphere(np.array([0.5, 0.1, 2.2]), 0.15)
        self.R = torch.as_tensor(R, dtype=torch.float32)

    def query(self, view: object, points: torch.Tensor, heads: object = None) -> PointFields:
        p = torch.as_tensor(points, dtype=torch.float32)
        n = len(p)
        parts = torch.nn.functional.one_hot((p[:, 0] > 0).long(), 14).float()
        noise = 0.05 * torch.sin(37 * p[:, :1, None])  # a rotation field scattered around R
        return PointFields(
            udf_human=self.human(p),
            udf_object=self.obj(p),
            part_logits=parts,
            rotation=self.R.expand(n, 3, 3) + noise,
            body_center=torch.tensor([0.0, 0.0, 2.2]).expand(n, 3),
            object_offset=torch.tensor([0.5, 0.1, 0.0]).expand(n, 3),
            inside=torch.ones(n, dtype=torch.bool),
        )


def test_neural_reconstruction_with_exact_fields() -> None:
    R = random_rotations(1, np.random.default_rng(5))[0]
    rec = neural_reconstruction(
        _AnalyticPredictor(R), SimpleNamespace(), np.random.default_rng(0), count=800, initial=4000
    )
    assert rec.human_points.shape == (800, 3) and rec.object_points.shape == (800, 3)
    assert np.abs(np.linalg.norm(rec.human_points - [0, 0, 2.2], axis=1) - 0.25).max() < 1e-3
    assert np.abs(np.linalg.norm(rec.object_points - [0.5, 0.1, 2.2], axis=1) - 0.15).max() < 1e-3
    assert set(np.unique(rec.human_parts)) == {0, 1}
    assert (rec.human_parts == (rec.human_points[:, 0] > 0)).all()
    assert (
        np.allclose(rec.rotation @ rec.rotation.T, np.eye(3), atol=1e-9) and np.linalg.det(rec.rotation) > 0
    )
    assert np.degrees(np.arccos(np.clip((np.trace(rec.rotation.T @ R) - 1) / 2, -1, 1))) < 3
    assert rec.object_center == pytest.approx([0.5, 0.1, 2.2], abs=1e-6)


def test_icp_similarity_recovers_a_known_transform() -> None:
    from chore_eval.geometry.procrustes import icp_similarity

    rng = np.random.default_rng(7)
    target = rng.uniform(-0.5, 0.5, size=(800, 3)) * [1.0, 2.0, 0.5]
    R = random_rotations(1, rng)[0]
    small = np.eye(3) + 0.05 * (R - R.T)  # a small rotation, within ICP's basin
    u, _, vt = np.linalg.svd(small)
    small = u @ vt
    source = (1 / 1.05) * (target - [0.03, -0.02, 0.01]) @ small  # inverse of x ↦ 1.05·small·x + t
    t = icp_similarity(source, target)
    assert np.abs(t(source) - target).max() < 1e-6
