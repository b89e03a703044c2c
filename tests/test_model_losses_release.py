"""The ``paper`` configuration's loss equals the release's ``CHORE.get_errors`` on a fixed batch."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from chore_eval.model.config import LossConfig, config_from_dict, paper_config, tiny_config
from chore_eval.model.network import FieldOutput
from chore_eval.model.training_losses import Targets, chore_loss


def release_get_errors(preds_per_stack, df_h, df_o, parts_gt, pca_gt, body_center, obj_center, max_dist):
    """A literal transcription of xiexh20/CHORE ``model/chore.py`` ``CHORE.get_errors`` /
    ``get_df_loss`` (the release's (B, C, N) layout; ``pca_gt`` (B, 3, 3, N), ``obj_center`` (B, 3, N)
    as its data loader repeats them). Returns the stack-averaged total and the six terms."""
    loss_weights = [1.0, 1.0, 0.006, 500, 1000, 1000]

    def get_df_loss(df_gt, df_pred):
        loss_df = F.l1_loss(
            torch.clamp(df_pred, max=max_dist), torch.clamp(df_gt, max=max_dist), reduction="none"
        )
        return loss_df.sum(-1).mean()

    losses_all, error = 0.0, 0.0
    for df_pred, pca_pred, parts_pred, centers in preds_per_stack:
        loss_h = get_df_loss(df_h, df_pred[:, 0]) * loss_weights[0]
        loss_o = get_df_loss(df_o, df_pred[:, 1]) * loss_weights[1]
        loss_parts = F.cross_entropy(parts_pred, parts_gt, reduction="none") * loss_weights[2]
        loss_parts = loss_parts.sum(-1).mean()
        mask = (df_o < 0.05).unsqueeze(1).unsqueeze(1)
        loss_pca = (F.mse_loss(pca_pred, pca_gt, reduction="none") * mask) * loss_weights[3]
        loss_pca = loss_pca.mean()
        loss_obj_center = F.mse_loss(centers[:, 3:, :], obj_center, reduction="none") * mask
        loss_obj_center = loss_obj_center.mean() * loss_weights[4]
        mask = (df_h < 0.05).unsqueeze(1)
        B, _, N = mask.shape[:3]
        loss_smpl_center = (
            F.mse_loss(centers[:, :3, :], body_center.unsqueeze(-1).repeat(1, 1, N), reduction="none") * mask
        )
        loss_smpl_center = loss_smpl_center.mean() * loss_weights[5]
        error += loss_h + loss_o + loss_parts + loss_pca + loss_smpl_center + loss_obj_center
        losses_all += torch.stack([loss_h, loss_o, loss_parts, loss_pca, loss_smpl_center, loss_obj_center])
    return error / len(preds_per_stack), losses_all / len(preds_per_stack)


def _fixed_batch(B: int = 3, N: int = 64, stacks: int = 2):
    g = torch.Generator().manual_seed(0)
    udf = torch.rand(B, N, 2, generator=g) * 0.12  # a mix of points inside and outside the 5 cm masks
    targets = Targets(
        udf=udf,
        parts=torch.randint(0, 14, (B, N), generator=g),
        rotation=torch.randn(B, 9, generator=g),
        body_center=torch.randn(B, 3, generator=g),
        object_offset=torch.randn(B, 3, generator=g),
    )
    outputs = [
        FieldOutput(
            # Below the clamp, where the toolkit's UDF deviation is inactive.
            udf=torch.rand(B, N, 2, generator=g) * 0.09,
            parts=torch.randn(B, N, 14, generator=g),
            rotation=torch.randn(B, N, 9, generator=g),
            centers=torch.randn(B, N, 6, generator=g),
            inside=torch.ones(B, N, dtype=torch.bool),
        )
        for _ in range(stacks)
    ]
    return outputs, targets


def _release_terms(outputs, targets, max_dist):
    N = targets.udf.shape[1]
    preds = [
        (o.udf.transpose(1, 2), o.rotation.transpose(1, 2).reshape(-1, 3, 3, N), o.parts.transpose(1, 2),
         o.centers.transpose(1, 2))
        for o in outputs
    ]
    return release_get_errors(
        preds,
        targets.udf[..., 0],
        targets.udf[..., 1],
        targets.parts,
        targets.rotation.reshape(-1, 3, 3, 1).repeat(1, 1, 1, N),
        targets.body_center,
        targets.object_offset[:, :, None].repeat(1, 1, N),
        max_dist,
    )


def test_paper_loss_equals_the_release_formula_on_a_fixed_batch() -> None:
    outputs, targets = _fixed_batch()
    cfg = paper_config().loss
    assert cfg.pose_reduction == "release"
    total, terms = chore_loss(outputs, targets, cfg)
    release_total, release_terms = _release_terms(outputs, targets, cfg.udf_clamp)
    ours = torch.stack([terms[k] for k in ("udf_human", "udf_object", "parts", "rotation", "body_center",
                                           "object_offset")])
    torch.testing.assert_close(ours, release_terms, rtol=1e-6, atol=0)
    torch.testing.assert_close(total, release_total, rtol=1e-6, atol=0)


def test_tiny_keeps_its_masked_point_mean_a_named_deviation() -> None:
    outputs, targets = _fixed_batch()
    tiny = tiny_config().loss
    assert tiny.pose_reduction == "masked_points"
    _, terms = chore_loss(outputs, targets, LossConfig(pose_reduction="masked_points"))
    _, release = _release_terms(outputs, targets, 0.1)
    # Over the masked points and summed over components: 9/fraction (rotation) and 3/fraction (centres)
    # times the release's value for the same weight.
    near_o = (targets.udf[..., 1] < 0.05).float().mean()
    near_h = (targets.udf[..., 0] < 0.05).float().mean()
    assert terms["rotation"].item() == pytest.approx(release[3].item() * 9 / near_o.item(), rel=1e-5)
    assert terms["body_center"].item() == pytest.approx(release[4].item() * 3 / near_h.item(), rel=1e-5)


def test_saved_configurations_keep_the_reduction_they_trained_with() -> None:
    saved = paper_config().to_dict()
    del saved["loss"]["pose_reduction"]  # a run saved before the option existed
    assert config_from_dict(saved).loss.pose_reduction == "masked_points"
    assert config_from_dict(paper_config().to_dict()).loss.pose_reduction == "release"
    with pytest.raises(ValueError, match="pose_reduction"):
        LossConfig(pose_reduction="sum")
