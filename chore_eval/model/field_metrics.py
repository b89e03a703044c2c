"""Held-out evaluation of the network on prep items: losses and the field metrics of the targets.

Metrics (last stack, points drawn like training points, metres):

- ``udf_l1_human`` / ``udf_l1_object``: mean ``|min(pred, 0.1) − min(gt, 0.1)|`` per point, and the same
  for the best constant predictor (the median of the clamped targets of the evaluated points, which is
  the constant with the lowest L1 on them, so the ratio is a conservative one);
- ``part_accuracy``: argmax part = label, over points within 2 cm of the body;
- ``rotation_mse``, ``body_center_error``, ``object_offset_error`` over the loss masks.

:func:`mean_rotation_fields` gives, per item, the mean predicted rotation field over the near-object
points, from which the fitter initialises the object's rotation (``heldout`` measures that error).
"""

from __future__ import annotations

import numpy as np
import torch

from chore_eval.model.config import ChoreConfig
from chore_eval.model.data import ItemSet
from chore_eval.model.network import ChoreNet
from chore_eval.model.training_losses import LOSS_TERMS, chore_loss, outside_targets

#: The epoch index used for validation draws, far from any training epoch.
VALIDATION_EPOCH = 10**6


@torch.no_grad()
def evaluate_items(
    model: ChoreNet,
    items: ItemSet,
    indices: list[int],
    config: ChoreConfig,
    device: torch.device | str = "cpu",
    part_radius: float = 0.02,
) -> dict[str, float]:
    """Average loss terms over ``indices`` (all stacks) and field metrics (last stack)."""
    model.eval()
    clamp = config.loss.udf_clamp
    sums = {k: 0.0 for k in ("loss", *LOSS_TERMS)}
    preds, gts, part_hits, part_count = [], [], 0, 0
    center_err, offset_err = [], []
    for index in indices:
        batch = items.batch([index], VALIDATION_EPOCH).to(device)
        outputs = model(batch.image, batch.points, batch.K, batch.crop)
        total, terms = chore_loss(outputs, batch.targets, config.loss, config.model.outside_udf)
        sums["loss"] += float(total)
        for k, v in terms.items():
            sums[k] += float(v)
        last = outputs[-1]
        gt = outside_targets(batch.targets.udf, last.inside, config.model.outside_udf)
        preds.append(last.udf.clamp(max=clamp).reshape(-1, 2).cpu())
        gts.append(gt.clamp(max=clamp).reshape(-1, 2).cpu())
        near_body = batch.targets.udf[..., 0] < part_radius
        hits = (last.parts.argmax(dim=-1) == batch.targets.parts) & near_body
        part_hits += int(hits.sum())
        part_count += int(near_body.sum())
        near_h = batch.targets.udf[..., 0] < config.loss.pose_mask_distance
        near_o = batch.targets.udf[..., 1] < config.loss.pose_mask_distance
        if near_h.any():
            center_err.append(
                (
                    last.centers[..., :3][near_h]
                    - batch.targets.body_center[:, None].expand_as(last.centers[..., :3])[near_h]
                )
                .norm(dim=-1)
                .mean()
                .item()
            )
        if near_o.any():
            offset_err.append(
                (
                    last.centers[..., 3:][near_o]
                    - batch.targets.object_offset[:, None].expand_as(last.centers[..., 3:])[near_o]
                )
                .norm(dim=-1)
                .mean()
                .item()
            )
    n = max(1, len(indices))
    result = {k: v / n for k, v in sums.items()}
    pred, gt = torch.cat(preds).numpy(), torch.cat(gts).numpy()
    for channel, name in enumerate(("human", "object")):
        result[f"udf_l1_{name}"] = float(np.abs(pred[:, channel] - gt[:, channel]).mean())
        constant = np.median(gt[:, channel])
        result[f"udf_l1_{name}_constant"] = float(np.abs(constant - gt[:, channel]).mean())
    result["part_accuracy"] = part_hits / part_count if part_count else float("nan")
    result["body_center_error"] = float(np.mean(center_err)) if center_err else float("nan")
    result["object_offset_error"] = float(np.mean(offset_err)) if offset_err else float("nan")
    return result


@torch.no_grad()
def mean_rotation_fields(
    model: ChoreNet,
    items: ItemSet,
    indices: list[int],
    config: ChoreConfig,
    device: torch.device | str = "cpu",
) -> np.ndarray:
    """(n, 3, 3) mean of the last stack's rotation field (row-major 3×3: PCA axes as rows, or the
    rotation, per ``config.train.rotation_target``) over each item's points whose GT object UDF is
    below ``config.loss.pose_mask_distance`` (the rotation loss's mask; points drawn as at
    validation); NaN for an item without such points."""
    model.eval()
    out = np.full((len(indices), 3, 3), np.nan)
    for row, index in enumerate(indices):
        batch = items.batch([index], VALIDATION_EPOCH).to(device)
        last = model(batch.image, batch.points, batch.K, batch.crop)[-1]
        near = batch.targets.udf[0, :, 1] < config.loss.pose_mask_distance
        if near.any():
            out[row] = last.rotation[0][near].double().mean(dim=0).reshape(3, 3).cpu().numpy()
    return out
