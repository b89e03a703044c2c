"""The CHORE network: configurations, shapes, gradients, projection convention, losses, data draws."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from chore_eval.geometry.camera import kinect_color_intrinsics
from chore_eval.model.config import config_from_dict, named_config, paper_config, tiny_config, with_variant
from chore_eval.model.data import ItemSet, draw_counts, draw_point_indices, find_items, step_indices
from chore_eval.model.decoders import HEAD_SIZES
from chore_eval.model.network import ChoreNet
from chore_eval.model.pixel_features import crop_grid, project_points, sample_features
from chore_eval.model.training_losses import Targets, chore_loss, clamped_l1, masked_mse, part_cross_entropy
from tests.fixtures.model_items import micro_config, write_prep_root


def test_paper_config_matches_design() -> None:
    cfg = paper_config()
    assert (cfg.model.resolution, cfg.model.num_stacks, cfg.model.channels) == (512, 5, 256)
    assert cfg.model.point_feature_size == 323
    assert cfg.train.points_per_image == 20000 and cfg.train.batch_size == 15
    assert draw_counts(20000, cfg.train.sigma_fractions) == [200, 9800, 10000]
    assert cfg.loss.w_parts == 0.006 and cfg.loss.w_rotation == 500 and cfg.loss.w_body_center == 1000
    assert [round(f * cfg.train.epochs) for f in cfg.train.lr_decay_at] == [15, 25]


def test_config_json_round_trip_and_errors() -> None:
    for name in ("paper", "tiny"):
        cfg = named_config(name)
        assert config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="unknown configuration"):
        named_config("huge")
    with pytest.raises(ValueError, match="unknown ModelConfig keys"):
        config_from_dict({"model": {"stacks": 3}})
    assert with_variant(tiny_config(), "weak-perspective").model.projection == "orthographic"


def test_shapes_and_gradients() -> None:
    cfg = micro_config()
    torch.manual_seed(0)
    net = ChoreNet(cfg.model)
    image = torch.rand(2, 5, 64, 64)
    K = torch.as_tensor(kinect_color_intrinsics(), dtype=torch.float32).expand(2, 3, 3)
    crop = torch.tensor([[1018.0, 779.0, 1200.0], [1000.0, 700.0, 1000.0]])
    points = (torch.randn(2, 50, 3) * 0.1 + torch.tensor([0, 0, 2.2])).requires_grad_(True)
    outputs = net(image, points, K, crop)
    assert len(outputs) == cfg.model.num_stacks
    for out in outputs:
        assert out.udf.shape == (2, 50, HEAD_SIZES["udf"])
        assert out.parts.shape == (2, 50, 14)
        assert out.rotation.shape == (2, 50, 9)
        assert out.centers.shape == (2, 50, 6)
        assert out.inside.shape == (2, 50) and out.inside.all()
    enc = net.encode(image)
    assert enc.skip.shape == (2, cfg.model.stem_channels, 32, 32) and not enc.skip.requires_grad
    assert all(s.shape == (2, cfg.model.channels, 16, 16) for s in enc.stacks)
    total = sum(o.udf.sum() + o.parts.sum() + o.rotation.sum() + o.centers.sum() for o in outputs)
    total.backward()
    assert points.grad is not None and torch.isfinite(points.grad).all() and points.grad.abs().sum() > 0
    assert all(p.grad is not None for p in net.parameters()), "every parameter must receive a gradient"
    with pytest.raises(ValueError, match="expected image of shape"):
        net.encode(torch.rand(1, 5, 32, 32))


def _hot_pixel_setup(R: int, i: int, j: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, np.ndarray]:
    K = kinect_color_intrinsics()
    crop = np.array([1010.3, 770.8, 1200.0])
    fmap = torch.zeros(1, 1, R, R, dtype=torch.float64)
    fmap[0, 0, i, j] = 1.0  # row i (v), column j (u)
    # The centre of crop pixel (i, j) in original-image pixels, back-projected to depth 2.3 m.
    u = crop[0] - crop[2] / 2 + (j + 0.5) * crop[2] / R
    v = crop[1] - crop[2] / 2 + (i + 0.5) * crop[2] / R
    z = 2.3
    p = np.array([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
    return fmap, torch.as_tensor(K)[None], torch.as_tensor(crop)[None], p


def test_single_hot_pixel_is_sampled_where_the_point_projects() -> None:
    R, i, j = 16, 5, 11
    fmap, K, crop, p = _hot_pixel_setup(R, i, j)
    grid, inside = crop_grid(torch.as_tensor(p)[None, None], K, crop)
    assert inside.item()
    assert sample_features(fmap, grid).item() == pytest.approx(1.0, abs=1e-9)
    # Half a crop pixel to the right lies half-way to the neighbour: bilinear weight 0.5.
    step = crop[0, 2].item() / R / K[0, 0, 0].item() * p[2]
    half = p + np.array([step / 2, 0, 0])
    grid_half, _ = crop_grid(torch.as_tensor(half)[None, None], K, crop)
    assert sample_features(fmap, grid_half).item() == pytest.approx(0.5, abs=1e-9)
    # One pixel down (v + 1 crop pixel) is the zero neighbour.
    down = p + np.array([0, crop[0, 2].item() / R / K[0, 1, 1].item() * p[2], 0])
    grid_down, _ = crop_grid(torch.as_tensor(down)[None, None], K, crop)
    assert sample_features(fmap, grid_down).item() == pytest.approx(0.0, abs=1e-9)


def test_projection_scale_invariance_and_orthographic_variant() -> None:
    K = torch.as_tensor(kinect_color_intrinsics())[None]
    p = torch.tensor([[[0.3, -0.2, 2.0]]], dtype=torch.float64)
    # Depth-aware scaling about the camera centre leaves the projection unchanged.
    assert torch.allclose(project_points(p, K), project_points(p * 1.37, K))
    ortho = project_points(p, K, "orthographic", z0=2.2)
    assert ortho[0, 0, 0].item() == pytest.approx(K[0, 0, 0].item() * 0.3 / 2.2 + K[0, 0, 2].item())
    assert torch.allclose(ortho, project_points(p * torch.tensor([1, 1, 3.0]), K, "orthographic", z0=2.2))
    crop = torch.tensor([[1018.0, 779.0, 1200.0]], dtype=torch.float64)
    behind = torch.tensor([[[0.0, 0.0, -2.0], [5.0, 0.0, 2.2], [0.0, 0.0, 2.2]]], dtype=torch.float64)
    _, inside = crop_grid(behind, K, crop)
    assert inside.tolist() == [[False, False, True]]


def test_losses_are_the_design_terms() -> None:
    pred = torch.tensor([[0.05, 0.3, 0.0]])
    gt = torch.tensor([[0.02, 0.5, 0.01]])
    # Clamped at 0.1: |0.05-0.02| + |0.1-0.1| + |0-0.01| summed over points.
    assert clamped_l1(pred, gt, 0.1).item() == pytest.approx(0.04)
    # A prediction above the clamp for a near point still has a gradient (and costs its full error).
    high = torch.tensor([[0.3, 0.3]], requires_grad=True)
    loss = clamped_l1(high, torch.tensor([[0.02, 0.5]]), 0.1)
    loss.backward()
    assert loss.item() == pytest.approx(0.28) and high.grad.tolist() == [[1.0, 0.0]]
    logits = torch.tensor([[[10.0, 0.0], [0.0, 10.0]]])
    assert part_cross_entropy(logits, torch.tensor([[0, 1]])).item() < 1e-3
    assert part_cross_entropy(logits, torch.tensor([[1, -1]])).item() == pytest.approx(10.0, abs=1e-3)
    p = torch.zeros(1, 3, 2)
    mask = torch.tensor([[True, False, True]])
    assert masked_mse(p, torch.tensor([[1.0, 2.0]]), mask).item() == pytest.approx(5.0)
    assert masked_mse(p, torch.tensor([[1.0, 2.0]]), mask & False).item() == 0.0


def test_total_loss_masks_pose_terms_and_outside_points() -> None:
    cfg = micro_config()
    net = ChoreNet(cfg.model)
    B, N = 1, 4
    points = torch.tensor([[[0, 0, 2.2], [0.01, 0, 2.2], [9.0, 0, 2.2], [0, 0.02, 2.2]]])
    K = torch.as_tensor(kinect_color_intrinsics(), dtype=torch.float32)[None]
    crop = torch.tensor([[1018.95, 779.5, 1200.0]])
    far = torch.full((B, N, 2), 1.0)  # every point far from both surfaces: no pose terms
    targets = Targets(
        udf=far,
        parts=torch.zeros(B, N, dtype=torch.long),
        rotation=torch.zeros(B, 9),
        body_center=torch.zeros(B, 3),
        object_offset=torch.zeros(B, 3),
    )
    outputs = net(torch.rand(1, 5, 64, 64), points, K, crop)
    assert outputs[0].inside.tolist() == [[True, True, False, True]]
    total, terms = chore_loss(outputs, targets, cfg.loss)
    assert terms["rotation"].item() == 0 and terms["body_center"].item() == 0
    assert total.item() == pytest.approx(sum(v.item() for v in terms.values()), rel=1e-6)
    near = targets.udf.clone()
    near[..., 0] = 0.01
    _, terms_near = chore_loss(
        outputs,
        Targets(near, *[getattr(targets, k) for k in ("parts", "rotation", "body_center", "object_offset")]),
        cfg.loss,
    )
    assert terms_near["body_center"].item() > 0
    # parts_mask_distance: the part term counts only points that close to the body
    masked = dataclasses.replace(cfg.loss, parts_mask_distance=0.05)
    every_point = dataclasses.replace(cfg.loss, parts_mask_distance=None)
    assert chore_loss(outputs, targets, masked)[1]["parts"].item() == 0
    assert chore_loss(outputs, targets, every_point)[1]["parts"].item() > 0
    near_targets = Targets(
        near, *[getattr(targets, k) for k in ("parts", "rotation", "body_center", "object_offset")]
    )
    assert chore_loss(outputs, near_targets, masked)[1]["parts"].item() == pytest.approx(
        chore_loss(outputs, near_targets, every_point)[1]["parts"].item(), rel=1e-6
    )


def test_bfloat16_autocast_keeps_metre_layers_in_float32() -> None:
    cfg = micro_config()
    torch.manual_seed(0)
    net = ChoreNet(cfg.model)
    image = torch.rand(1, 5, 64, 64)
    K = torch.as_tensor(kinect_color_intrinsics(), dtype=torch.float32)[None]
    crop = torch.tensor([[1018.0, 779.0, 1200.0]])
    points = torch.randn(1, 200, 3) * 0.1 + torch.tensor([0, 0, 2.2])
    reference = net(image, points, K, crop)[-1]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert net.encode(image).stacks[-1].dtype == torch.bfloat16
        fast = net(image, points, K, crop)[-1]
    assert fast.udf.dtype == fast.centers.dtype == torch.float32
    # the body-centre z output sits near 2 m, where rounding to bfloat16 alone moves it by up to 8 mm;
    # with the float32 output layer only the hidden features' rounding remains (about 1 mm here)
    assert (fast.centers[..., 2] - reference.centers[..., 2]).abs().max() < 0.003
    torch.testing.assert_close(fast.udf, reference.udf, atol=0.02, rtol=0.05)
    with pytest.raises(ValueError, match="unknown precision"):
        micro_config(precision="float8")


def test_item_draws_follow_sigma_fractions_and_are_deterministic(micro_prep) -> None:
    paths = find_items(micro_prep, "depth-aware", "train")
    assert len(paths) == 6 and len(find_items(micro_prep, "depth-aware", "test")) == 2
    assert find_items(micro_prep, "weak-perspective", "train") == []
    cfg = micro_config(points_per_image=300, sigma_fractions=(0.01, 0.49, 0.5))
    items = ItemSet(paths, cfg, seed=3)
    a, b = items.sample(1, epoch=2), items.sample(1, epoch=2)
    assert torch.equal(a["points"], b["points"])
    assert not torch.equal(a["points"], items.sample(1, epoch=3)["points"])
    point_set = np.array([0] * 10 + [1] * 100 + [2] * 100)
    idx = draw_point_indices(
        point_set, np.array([0.003, 0.08, 0.02]), 100, (0.01, 0.49, 0.5), np.random.default_rng(0)
    )
    # Largest sigma (set 1) gets 1 %, then set 2 (0.02) 49 %, then set 0 (0.003) 50 %.
    assert np.bincount(point_set[idx], minlength=3).tolist() == [50, 1, 49]
    assert a["image"].shape == (5, 64, 64) and a["image"].max() <= 1.0


def test_images_are_resized_to_the_configured_resolution(tmp_path) -> None:
    root = write_prep_root(tmp_path, num_train=2, num_test=0, resolution=32)
    items = ItemSet(find_items(root, "depth-aware", "train"), micro_config(), seed=0)
    assert items.sample(0, 0)["image"].shape == (5, 64, 64)


def test_step_indices_partition_a_global_batch_across_ranks() -> None:
    epoch, single = step_indices(5, num_items=10, batch_size=2, seed=1, world_size=1)
    assert epoch == 1 and len(single) == 2
    e0, r0 = step_indices(3, num_items=10, batch_size=2, seed=1, world_size=2, rank=0)
    e1, r1 = step_indices(3, num_items=10, batch_size=2, seed=1, world_size=2, rank=1)
    assert e0 == e1 == 1 and len(r0) == len(r1) == 2 and not set(r0) & set(r1)
