"""Horizontal-flip augmentation: the mirrored sample is the same scene seen in the mirrored camera."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chore_eval.body.skeleton import PART_NAMES
from chore_eval.geometry.camera import kinect_color_intrinsics
from chore_eval.geometry.pca import pca_axes
from chore_eval.geometry.rotations import random_rotations
from chore_eval.model.augment import mirror_pca_axes, mirror_rotation, mirror_sample, part_flip_permutation
from chore_eval.model.data import ItemError, ItemSet, find_items
from chore_eval.model.pixel_features import crop_grid, sample_features
from tests.fixtures.model_items import micro_config

MIRROR = np.diag([-1.0, 1.0, 1.0])


def _sample(rng: np.random.Generator, n: int = 400) -> dict[str, torch.Tensor]:
    cloud = rng.normal(size=(500, 3)) * [0.3, 0.1, 0.05]
    return {
        "image": torch.rand(5, 48, 48, generator=torch.Generator().manual_seed(1)),
        "points": torch.as_tensor(rng.normal(size=(n, 3)) * 0.25 + [0.1, -0.05, 2.3], dtype=torch.float32),
        "K": torch.as_tensor(kinect_color_intrinsics(), dtype=torch.float32),
        "crop": torch.tensor([1100.0, 740.0, 900.0]),
        "udf": torch.rand(n, 2),
        "parts": torch.as_tensor(rng.integers(0, 14, n)),
        "rotation": torch.as_tensor(
            pca_axes(cloud @ random_rotations(1, rng)[0].T).reshape(9), dtype=torch.float32
        ),
        "body_center": torch.tensor([0.1, -0.2, 2.3]),
        "object_offset": torch.tensor([0.4, 0.1, -0.05]),
    }


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_mirrored_points_sample_the_pixels_they_sampled_before(projection: str) -> None:
    sample = _sample(np.random.default_rng(0))
    mirrored = mirror_sample(sample, "pca")
    features = []
    for s in (sample, mirrored):
        grid, inside = crop_grid(s["points"][None], s["K"][None], s["crop"][None], projection, 2.2)
        features.append(sample_features(s["image"][None], grid))
        assert inside.float().mean() > 0.5  # most points land inside the crop: the check has teeth
    torch.testing.assert_close(features[1], features[0], atol=1e-4, rtol=0)
    # The un-mirrored image at the mirrored points would not match (the image is not symmetric).
    grid, _ = crop_grid(mirrored["points"][None], sample["K"][None], mirrored["crop"][None], projection, 2.2)
    assert (sample_features(sample["image"][None], grid) - features[0]).abs().max() > 0.1


def test_mirroring_twice_is_the_identity_and_udfs_are_kept() -> None:
    sample = _sample(np.random.default_rng(1))
    once = mirror_sample(sample, "pca")
    twice = mirror_sample(once, "pca")
    assert torch.equal(once["udf"], sample["udf"])
    assert not torch.equal(once["parts"], sample["parts"])
    for key, value in sample.items():
        torch.testing.assert_close(twice[key], value, atol=1e-4, rtol=0, msg=key)


def test_part_permutation_swaps_left_and_right_names() -> None:
    permutation = part_flip_permutation(len(PART_NAMES))
    for label, name in enumerate(PART_NAMES):
        swapped = name.replace("left", "@").replace("right", "left").replace("@", "right")
        assert PART_NAMES[int(permutation[label])] == swapped
    assert torch.equal(permutation[permutation], torch.arange(len(PART_NAMES)))


def test_mirrored_pca_axes_are_the_axes_of_the_mirrored_object() -> None:
    rng = np.random.default_rng(2)
    for rotation in random_rotations(20, rng):
        cloud = rng.normal(size=(300, 3)) * [0.4, 0.15, 0.05] @ rotation.T + [0.2, 0.0, 2.0]
        expected = pca_axes(cloud @ MIRROR)
        got = mirror_pca_axes(torch.as_tensor(pca_axes(cloud)))
        np.testing.assert_allclose(got.numpy(), expected, atol=1e-9)


def test_mirrored_rotation_poses_a_mirror_symmetric_template_as_the_mirror_does() -> None:
    rng = np.random.default_rng(3)
    half = rng.normal(size=(50, 3))
    template = np.concatenate([half, half @ MIRROR])  # symmetric under its own x mirror
    rotation = random_rotations(1, rng)[0]
    mirrored = mirror_rotation(torch.as_tensor(rotation)).numpy()
    assert np.isclose(np.linalg.det(mirrored), 1.0)
    posed_then_mirrored = template @ rotation.T @ MIRROR
    posed_by_mirrored = template @ mirrored.T
    # The same point set (row order differs: the mirror maps each half onto the other).
    order = np.lexsort(posed_then_mirrored.T.round(9))
    np.testing.assert_allclose(
        posed_by_mirrored[np.lexsort(posed_by_mirrored.T.round(9))], posed_then_mirrored[order]
    )


def test_skewed_intrinsics_are_refused() -> None:
    sample = _sample(np.random.default_rng(4))
    sample["K"] = sample["K"].clone()
    sample["K"][0, 1] = 0.5
    with pytest.raises(ValueError, match="skew"):
        mirror_sample(sample, "pca")


def test_item_set_flips_only_training_draws_with_the_configured_probability(micro_prep) -> None:
    paths = find_items(micro_prep, "depth-aware", "train")
    plain = ItemSet(paths, micro_config(horizontal_flip=1.0), seed=5)
    always = ItemSet(paths, micro_config(horizontal_flip=1.0), seed=5, augment=True)
    half = ItemSet(paths, micro_config(horizontal_flip=0.5), seed=5, augment=True)
    unflipped = plain.sample(2, epoch=1)
    flipped = always.sample(2, epoch=1)
    expected = mirror_sample(unflipped, "pca")
    for key in expected:
        assert torch.equal(flipped[key], expected[key]), key
    def flips() -> list[bool]:
        draws = [(i, e) for i in range(6) for e in range(4)]
        return [bool(half.sample(i, e)["crop"][0] != plain.sample(i, e)["crop"][0]) for i, e in draws]

    outcomes = flips()
    assert 0 < sum(outcomes) < len(outcomes)
    assert flips() == outcomes  # the same draws flip every time
    with pytest.raises(ValueError, match="probability"):
        micro_config(horizontal_flip=1.5)


def test_item_set_names_the_file_when_a_flip_is_impossible(micro_prep, monkeypatch) -> None:
    paths = find_items(micro_prep, "depth-aware", "train")
    items = ItemSet(paths, micro_config(horizontal_flip=1.0), seed=0, augment=True)
    item = dict(items._item(0))
    item["K"] = item["K"].copy()
    item["K"][0, 1] = 1.0
    monkeypatch.setattr(items, "_item", lambda index: item)
    with pytest.raises(ItemError, match=str(paths[0].name)):
        items.sample(0, 0)
