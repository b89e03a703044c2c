"""CHORE training losses (as the CHORE release trains), each a pure function on tensors.

Reductions: point-wise terms (UDF L1, part cross-entropy) are summed over the points of an item and
averaged over the batch, as the release's ``CHORE.get_errors``. The pose terms (rotation, object
offset, body centre) follow ``LossConfig.pose_reduction`` (``config.POSE_REDUCTIONS``):

- ``release`` (the ``paper`` configuration): exactly ``get_errors``: the squared error times the mask,
  averaged over all B·D·N entries, masked-out zeros included (D = 9 rotation, 3 per centre). The
  release's object-offset term multiplies its (B, 3, N) error by the rotation term's (B, 1, 1, N)
  mask, which broadcasts to (B, B, 3, N): item b's error at point n is weighted by the fraction of the
  batch's items whose n-th point is near the object, not by its own mask (an oddity of the release,
  reproduced because the paper's network was trained with it; it vanishes at batch 1).
- ``masked_points`` (the ``tiny`` configuration, a deviation): squared errors summed over their
  components and averaged over the masked points of the batch. Its effective weights are 3–90× the
  release's for the same nominal weight; ``tiny``'s weights were tuned under it on the CPU (the
  reference runs of reports/training), and it was never compared with ``release`` at scale.

The total is averaged over the stacks (intermediate supervision).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from chore_eval.model.config import LossConfig
from chore_eval.model.network import FieldOutput

#: The loss terms of one stack, in log order.
LOSS_TERMS = ("udf_human", "udf_object", "parts", "rotation", "object_offset", "body_center")


@dataclass
class Targets:
    """Training targets for a batch of B items with N points (camera frame, metres).

    udf (B, N, 2) unclamped [human, object]; parts (B, N) int64 (−1 = ignore); rotation (B, 9);
    body_center (B, 3); object_offset (B, 3).
    """

    udf: torch.Tensor
    parts: torch.Tensor
    rotation: torch.Tensor
    body_center: torch.Tensor
    object_offset: torch.Tensor

    def to(self, device: torch.device | str) -> Targets:
        return Targets(
            *(
                getattr(self, k).to(device)
                for k in ("udf", "parts", "rotation", "body_center", "object_offset")
            )
        )


def clamped_l1(pred: torch.Tensor, target: torch.Tensor, clamp: float) -> torch.Tensor:
    """Σ over points of ``|min(pred, c) − min(target, c)|`` for (B, N) inputs, averaged over B → scalar.

    The value is the release's clamped L1 except where the prediction exceeds the clamp and the
    target does not: there the unclamped ``|pred − min(target, c)|`` (≥ the clamped value) is used, because
    the clamped form has zero gradient in that case and a head whose outputs drift above c for all
    points never recovers (we saw exactly that in short CPU runs). Points with both ≥ c cost nothing.
    """
    target = target.clamp(max=clamp)
    both_far = (pred >= clamp) & (target >= clamp)
    err = torch.where(both_far, torch.zeros_like(pred), (pred - target).abs())
    return err.sum(dim=1).mean()


def part_cross_entropy(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Σ over points of the cross-entropy of (B, N, P) logits vs (B, N) labels (−1 ignored), mean over B."""
    ce = F.cross_entropy(logits.flatten(0, 1), labels.flatten(), ignore_index=-1, reduction="none")
    return ce.view(labels.shape).sum(dim=1).mean()


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over masked points of Σ_d (pred − target)²; (B, N, D) pred, (B, D) target, (B, N) mask.

    Zero (with a gradient path) when no point is masked.
    """
    err = ((pred - target[:, None, :]) ** 2).sum(dim=-1)
    weight = mask.to(err.dtype)
    return (err * weight).sum() / weight.sum().clamp(min=1.0)


def release_masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over all B·N·D entries of mask·(pred − target)², masked-out zeros included (the release's
    rotation and body-centre terms); (B, N, D) pred, (B, D) target, (B, N) mask."""
    err = (pred - target[:, None, :]) ** 2
    return (err * mask.to(err.dtype)[..., None]).mean()


def release_offset_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The release's object-offset term: mean over all B·N·D entries of m̄[n]·(pred − target)², m̄ (N,)
    the batch mean of the (B, N) mask (its (B, 1, 1, N) × (B, 3, N) broadcast, see the module
    docstring); (B, N, D) pred, (B, D) target."""
    err = (pred - target[:, None, :]) ** 2
    return (err * mask.to(err.dtype).mean(dim=0)[None, :, None]).mean()


def outside_targets(udf: torch.Tensor, inside: torch.Tensor, outside_udf: float) -> torch.Tensor:
    """(B, N, 2) UDF targets with points outside the crop set to ``outside_udf``."""
    return torch.where(inside[..., None], udf, torch.full_like(udf, outside_udf))


def stack_loss(
    out: FieldOutput, targets: Targets, cfg: LossConfig, outside_udf: float = 5.0
) -> dict[str, torch.Tensor]:
    """Weighted loss terms of one stack (dict of scalars keyed by :data:`LOSS_TERMS`)."""
    udf_gt = outside_targets(targets.udf, out.inside, outside_udf)
    near_object = targets.udf[..., 1] < cfg.pose_mask_distance
    near_human = targets.udf[..., 0] < cfg.pose_mask_distance
    parts = targets.parts
    if cfg.parts_mask_distance is not None:
        parts = torch.where(targets.udf[..., 0] < cfg.parts_mask_distance, parts, torch.full_like(parts, -1))
    if cfg.pose_reduction == "release":
        pose_mse, offset_mse = release_masked_mse, release_offset_mse
    else:
        pose_mse = offset_mse = masked_mse
    return {
        "udf_human": cfg.w_udf_human * clamped_l1(out.udf[..., 0], udf_gt[..., 0], cfg.udf_clamp),
        "udf_object": cfg.w_udf_object * clamped_l1(out.udf[..., 1], udf_gt[..., 1], cfg.udf_clamp),
        "parts": cfg.w_parts * part_cross_entropy(out.parts, parts),
        "rotation": cfg.w_rotation * pose_mse(out.rotation, targets.rotation, near_object),
        "object_offset": cfg.w_object_offset
        * offset_mse(out.centers[..., 3:], targets.object_offset, near_object),
        "body_center": cfg.w_body_center * pose_mse(out.centers[..., :3], targets.body_center, near_human),
    }


def chore_loss(
    outputs: list[FieldOutput], targets: Targets, cfg: LossConfig, outside_udf: float = 5.0
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Total loss (scalar) and each weighted term, both averaged over the stacks in ``outputs``."""
    per_stack = [stack_loss(out, targets, cfg, outside_udf) for out in outputs]
    terms = {k: torch.stack([s[k] for s in per_stack]).mean() for k in LOSS_TERMS}
    return torch.stack(list(terms.values())).sum(), terms
