"""Training data: prep items → batches of images, query points and targets.

Each item file (``chore-prep`` output) stores ~110 000 points in three sigma sets. Per draw we take
``sigma_fractions`` of ``points_per_image`` from the sets ordered by decreasing sigma (0.08, 0.02,
0.003 m: 1 %, 49 %, 50 %). Every draw is a pure function of (seed, epoch, item index), and the item
order of an epoch is a pure function of (seed, epoch), so any step of any run can be rebuilt exactly,
which is what makes ``--resume`` and multi-process training reproducible.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from chore_eval.common.rng import keyed_rng
from chore_eval.model.augment import mirror_sample
from chore_eval.model.config import ChoreConfig
from chore_eval.model.items import ItemFormatError, list_items, load_item, read_splits
from chore_eval.model.training_losses import Targets


class ItemError(ValueError):
    """A prep item that cannot be used for training; the message names the file."""


def find_items(prep_root: str | Path, variant: str, split: str | None = None) -> list[Path]:
    """Item files of ``variant`` (sorted by sequence, frame, view), of ``split`` when given.

    Thin wrapper over ``chore_eval.model.items.list_items`` (splits from ``PREP_ROOT/split.json``);
    [] when the variant folder or the split does not exist.
    """
    try:
        return [ref.path for ref in list_items(prep_root, variant, split)]
    except ItemFormatError:
        return []


def has_split(prep_root: str | Path, split: str) -> bool:
    """Whether ``PREP_ROOT/split.json`` names ``split``."""
    return split in read_splits(prep_root)


def network_tensor(image: np.ndarray | torch.Tensor, resolution: int) -> torch.Tensor:
    """(5, R', R') uint8 (0..255) or float (0..1) image → (5, R, R) float32 in [0, 1] at ``resolution``
    (antialiased bilinear resize when R' ≠ R; the crop square is the same, so projections still hold)."""
    img = torch.as_tensor(np.asarray(image) if not isinstance(image, torch.Tensor) else image)
    img = img.float() / 255.0 if img.dtype == torch.uint8 else img.float()
    if img.shape[-2:] != (resolution, resolution):
        img = F.interpolate(
            img[None], size=(resolution, resolution), mode="bilinear", align_corners=False, antialias=True
        )[0]
    return img


@dataclass
class Batch:
    """A collated batch: image (B, 5, R, R) float in [0, 1], points (B, N, 3), K (B, 3, 3), crop (B, 3)."""

    image: torch.Tensor
    points: torch.Tensor
    K: torch.Tensor
    crop: torch.Tensor
    targets: Targets

    def to(self, device: torch.device | str) -> Batch:
        return Batch(
            self.image.to(device),
            self.points.to(device),
            self.K.to(device),
            self.crop.to(device),
            self.targets.to(device),
        )


def draw_counts(total: int, fractions: tuple[float, ...]) -> list[int]:
    """Integer counts per set summing to ``total`` (largest remainders)."""
    raw = np.asarray(fractions, dtype=np.float64) / np.sum(fractions) * total
    counts = np.floor(raw).astype(int)
    counts[np.argsort(-(raw - counts))[: total - counts.sum()]] += 1
    return counts.tolist()


def draw_point_indices(
    point_set: np.ndarray,
    sigmas: np.ndarray,
    total: int,
    fractions: tuple[float, ...],
    rng: np.random.Generator,
) -> np.ndarray:
    """(total,) indices: ``fractions`` from the sets ordered by decreasing sigma (with replacement only
    when a set is smaller than its count)."""
    order = np.argsort(-np.asarray(sigmas, dtype=np.float64), kind="stable")
    chosen = []
    for set_id, count in zip(order, draw_counts(total, fractions), strict=True):
        pool = np.flatnonzero(point_set == set_id)
        if count == 0:
            continue
        if len(pool) == 0:
            raise ItemError(f"point set {set_id} (sigma {sigmas[set_id]}) is empty")
        chosen.append(rng.choice(pool, size=count, replace=count > len(pool)))
    return np.concatenate(chosen)


#: The stream id of an epoch's item order (the draws of item i of an epoch are the stream (epoch, i)).
ORDER_STREAM = 0x5EED


def epoch_order(num_items: int, seed: int, epoch: int) -> np.ndarray:
    """The item permutation of ``epoch``."""
    return keyed_rng(seed, epoch, ORDER_STREAM).permutation(num_items)


class ItemSet:
    """Prep items with deterministic per-(epoch, item) point draws; optional in-memory cache.

    ``augment`` (training sets) mirrors a draw with probability ``config.train.horizontal_flip``,
    decided by the same per-(epoch, item) generator, so augmented runs stay reproducible.
    """

    def __init__(
        self,
        paths: list[Path],
        config: ChoreConfig,
        seed: int = 0,
        cache_items: int = 0,
        augment: bool = False,
    ):
        if not paths:
            raise ItemError("no prep items")
        self.paths = list(paths)
        self.config = config
        self.seed = seed
        self.cache_items = cache_items
        self.augment = augment
        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()

    def __len__(self) -> int:
        return len(self.paths)

    def _item(self, index: int) -> dict[str, np.ndarray]:
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        try:
            item = load_item(self.paths[index])
        except ItemFormatError as exc:
            raise ItemError(str(exc)) from None
        if self.cache_items:
            self._cache[index] = item
            while len(self._cache) > self.cache_items:
                self._cache.popitem(last=False)
        return item

    def sample(self, index: int, epoch: int) -> dict[str, torch.Tensor]:
        """One item's tensors for ``epoch`` (image resized to the configured resolution)."""
        train, model = self.config.train, self.config.model
        item = self._item(index)
        rng = keyed_rng(self.seed, epoch, index)
        try:
            idx = draw_point_indices(
                item["point_set"], item["sigmas"], train.points_per_image, train.sigma_fractions, rng
            )
        except ItemError as exc:
            raise ItemError(f"{self.paths[index]}: {exc}") from None
        image = network_tensor(item["image"], model.resolution)
        rotation = item["pca_axes"] if train.rotation_target == "pca" else item["object_rotation"]
        udf = np.stack([item["udf_human"][idx], item["udf_object"][idx]], axis=-1)
        as_f32 = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32))  # noqa: E731
        sample = {
            "image": image,
            "points": as_f32(item["points"][idx]),
            "K": as_f32(item["K"]),
            "crop": as_f32(item["crop"]),
            "udf": as_f32(udf),
            "parts": torch.as_tensor(np.asarray(item["parts"][idx], dtype=np.int64)),
            "rotation": as_f32(np.asarray(rotation).reshape(9)),
            "body_center": as_f32(item["body_center"]),
            "object_offset": as_f32(item["object_offset"]),
        }
        # Drawn after the points, and only when augmenting, so unaugmented draws are unchanged.
        if self.augment and train.horizontal_flip > 0 and rng.random() < train.horizontal_flip:
            try:
                sample = mirror_sample(sample, train.rotation_target, model.num_parts)
            except ValueError as exc:
                raise ItemError(f"{self.paths[index]}: {exc}") from None
        return sample

    def batch(self, indices: list[int], epoch: int) -> Batch:
        """Collate the samples of ``indices`` for ``epoch``."""
        samples = [self.sample(i, epoch) for i in indices]
        stack = lambda key: torch.stack([s[key] for s in samples])  # noqa: E731
        targets = Targets(
            udf=stack("udf"),
            parts=stack("parts"),
            rotation=stack("rotation"),
            body_center=stack("body_center"),
            object_offset=stack("object_offset"),
        )
        return Batch(
            image=stack("image"), points=stack("points"), K=stack("K"), crop=stack("crop"), targets=targets
        )


def steps_per_epoch(num_items: int, batch_size: int, world_size: int = 1) -> int:
    """Full global batches per epoch (the remainder is dropped; at least one step)."""
    return max(1, num_items // (batch_size * world_size))


def step_indices(
    step: int, num_items: int, batch_size: int, seed: int, world_size: int = 1, rank: int = 0
) -> tuple[int, list[int]]:
    """(epoch, item indices) this rank trains on at global ``step``.

    Global batch g of an epoch takes permutation entries [g·B·W, (g+1)·B·W); rank r takes every W-th
    of them. With fewer items than one global batch the permutation repeats.
    """
    per_epoch = steps_per_epoch(num_items, batch_size, world_size)
    epoch, position = divmod(step, per_epoch)
    order = epoch_order(num_items, seed, epoch)
    span = batch_size * world_size
    picks = np.arange(position * span, (position + 1) * span) % num_items
    return epoch, order[picks][rank::world_size].tolist()
