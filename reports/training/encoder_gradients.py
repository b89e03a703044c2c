"""Norm of each weighted loss term's gradient on the encoder, for one training batch of a checkpoint.

Usage: python reports/training/encoder_gradients.py CHECKPOINT PREP_ROOT
(batch: train items 0, 10, 20, 30 of the depth-aware variant, epoch 0 draw, averaged over stacks).
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from chore_eval.model.checkpoint import load_checkpoint
from chore_eval.model.config import config_from_dict
from chore_eval.model.data import ItemSet
from chore_eval.model.network import ChoreNet
from chore_eval.model.training import split_items
from chore_eval.model.training_losses import LOSS_TERMS, stack_loss


def main(checkpoint: str, prep_root: str) -> None:
    torch.set_num_threads(1)
    state = load_checkpoint(checkpoint)
    cfg = config_from_dict(state["config"])
    model = ChoreNet(cfg.model)
    model.load_state_dict(state["model"])
    model.train()
    train_paths, _, _ = split_items(Path(prep_root), "depth-aware")
    batch = ItemSet(train_paths, cfg, 0).batch([0, 10, 20, 30], 0)
    outputs = model(batch.image, batch.points, batch.K, batch.crop)
    encoder = [p for name, p in model.named_parameters() if name.startswith("encoder")]
    per_stack = [stack_loss(o, batch.targets, cfg.loss, cfg.model.outside_udf) for o in outputs]
    for term in LOSS_TERMS:
        value = torch.stack([s[term] for s in per_stack]).mean()
        grads = torch.autograd.grad(value, encoder, retain_graph=True, allow_unused=True)
        norm = torch.sqrt(sum((g**2).sum() for g in grads if g is not None))
        print(f"{term:14s} weighted loss {value.item():8.2f}  |grad encoder| {norm.item():8.3f}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
