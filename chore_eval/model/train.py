"""The training loop behind ``chore-train``: data, optimisation, validation, checkpoints, resume, DDP.

Run folder (RUN_DIR):
  config.json            the full configuration (model, loss, training; the resolved precision), the
                         run settings, and ``precision``: requested, chosen and why
  provenance.json        command, configuration, toolkit version, seed
  log.csv                one row per step ("train") and per validation ("val"): every loss term,
                         learning rate, steps/s, validation metrics
  learning_curve.png     total loss (train smoothed, validation) and the loss terms against step
  checkpoints/step_NNNNNNN.pt   model, optimiser, scheduler, step, configuration, toolkit version
  ranks/rank<r>.json     per-process record: steps done and a SHA-256 of the final parameters

Data parallel: under ``torchrun`` (WORLD_SIZE > 1) each process trains on its own share of every
global batch and DDP averages the gradients (gloo on CPU, nccl on CUDA); rank 0 alone writes logs
and checkpoints. Resume is exact: the data of every step is a pure function of (seed, step), the
network has no stochastic layers, and optimiser and scheduler states are restored.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from tqdm import tqdm

from chore_eval.common.atomic import write_json_atomic
from chore_eval.common.provenance import write_provenance
from chore_eval.model.checkpoint import (
    checkpoint_path,
    list_checkpoints,
    load_checkpoint,
    prune_checkpoints,
    save_checkpoint,
)
from chore_eval.model.config import ChoreConfig, config_from_dict, with_variant
from chore_eval.model.data import ItemSet, find_items, has_split, step_indices, steps_per_epoch
from chore_eval.model.evaluation import evaluate_items
from chore_eval.model.losses import LOSS_TERMS, chore_loss
from chore_eval.model.network import ChoreNet
from chore_eval.model.precision import PrecisionChoice, announce, choose_precision, precision_autocast
from chore_eval.model.runlog import TrainingLog, plot_learning_curve


class TrainingError(ValueError):
    """Bad training input (no items, a run folder in the way, an unreadable checkpoint)."""


@dataclass
class TrainOptions:
    """Everything one training run needs. ``steps`` wins over ``epochs``; neither → the config's epochs."""

    prep_root: Path
    run_dir: Path
    config: ChoreConfig
    variant: str = "depth-aware"
    steps: int | None = None
    epochs: int | None = None
    device: str = "auto"
    resume: bool = False
    seed: int = 0
    keep_checkpoints: int = 3
    cache_items: int = 256  # items kept decoded in memory per process
    progress: bool = True
    # Testing hook: return after this many global steps as a killed run would (no final checkpoint).
    stop_after: int | None = None


@dataclass
class TrainResult:
    steps: int
    total_steps: int
    checkpoint: Path | None
    run_dir: Path


def _distributed_env() -> tuple[int, int, int]:
    return (
        int(os.environ.get("WORLD_SIZE", "1")),
        int(os.environ.get("RANK", "0")),
        int(os.environ.get("LOCAL_RANK", "0")),
    )


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` → CUDA when available, else CPU; ``cuda`` without a GPU is an error."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise TrainingError("--device cuda requested but no CUDA device is available")
        return torch.device("cuda", local_rank)
    if name != "cpu":
        raise TrainingError(f"unknown device {name!r} (auto, cpu or cuda)")
    return torch.device("cpu")


def split_items(prep_root: Path, variant: str) -> tuple[list[Path], list[Path], str]:
    """(train items, validation items, where validation comes from).

    Training uses the ``train`` split of ``PREP_ROOT/split.json`` and validation its ``test`` split;
    without test items, every 10th train item (sorted by sequence and frame) is held out; without a
    split file, the same rule over all items.
    """
    if has_split(prep_root, "train"):
        train, val = find_items(prep_root, variant, "train"), find_items(prep_root, variant, "test")
    else:
        train, val = find_items(prep_root, variant, None), []
    if not train and not val:
        raise TrainingError(f"{prep_root}: no {variant} prep items found (run chore-prep first)")
    if val:
        return train, val, "test split"
    if len(train) < 2:
        raise TrainingError(f"{prep_root}: need at least 2 {variant} items to hold one out for validation")
    held = train[9::10] or train[-1:]
    held_set = set(held)
    return [p for p in train if p not in held_set], held, "every 10th train item (no test items)"


def lr_factor(step: int, total_steps: int, decay_at: tuple[float, ...], gamma: float) -> float:
    """Step decay: × gamma at each fraction of the run in ``decay_at``."""
    return gamma ** sum(step >= round(f * total_steps) for f in decay_at)


def parameter_digest(model: torch.nn.Module) -> str:
    """SHA-256 over the parameters' bytes (identical digests ⇔ bit-identical weights)."""
    h = hashlib.sha256()
    for name, p in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(p.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _settings(
    options: TrainOptions,
    config: ChoreConfig,
    total_steps: int,
    world_size: int,
    num_train: int,
    val_source: str,
    precision: PrecisionChoice,
) -> dict[str, Any]:
    return {
        "config": config.to_dict(),
        "precision": precision.to_dict(),
        "variant": options.variant,
        "seed": options.seed,
        "total_steps": total_steps,
        "world_size": world_size,
        "global_batch": config.train.batch_size * world_size,
        "train_items": num_train,
        "validation": val_source,
        "prep_root": str(options.prep_root),
    }


def train(options: TrainOptions) -> TrainResult:
    """Run (or resume) training as described in the module docstring."""
    world_size, rank, local_rank = _distributed_env()
    device = resolve_device(options.device, local_rank)
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    try:
        return _train(options, world_size, rank, device)
    finally:
        if world_size > 1 and dist.is_initialized():
            dist.destroy_process_group()


def _train(options: TrainOptions, world_size: int, rank: int, device: torch.device) -> TrainResult:
    run_dir = Path(options.run_dir)
    ckpt_dir = run_dir / "checkpoints"
    existing = list_checkpoints(ckpt_dir)
    state = None
    if options.resume:
        if not existing:
            raise TrainingError(f"{run_dir}: --resume given but there is no checkpoint in {ckpt_dir}")
        state = load_checkpoint(existing[-1][1], map_location=device)
        config = config_from_dict(state["config"])
        variant, seed = state["variant"], int(state["seed"])
    else:
        if existing:
            raise TrainingError(f"{run_dir}: already holds checkpoints; pass --resume or choose a new folder")
        config, variant, seed = with_variant(options.config, options.variant), options.variant, options.seed
    options = TrainOptions(**{**options.__dict__, "variant": variant, "seed": seed})
    # The checkpoints and config.json hold the resolved precision, so a resumed run keeps it.
    precision = choose_precision(config.train.precision, device)
    config = config.replace(train={"precision": precision.precision})
    if rank == 0:
        announce(precision)

    train_paths, val_paths, val_source = split_items(Path(options.prep_root), variant)
    if not train_paths:
        raise TrainingError(f"{options.prep_root}: no {variant} training items")
    tc = config.train
    per_epoch = steps_per_epoch(len(train_paths), tc.batch_size, world_size)
    if options.steps is not None:
        total_steps = options.steps
    elif options.epochs is not None:
        total_steps = options.epochs * per_epoch
    elif state is not None:
        total_steps = int(state["total_steps"])
    else:
        total_steps = tc.epochs * per_epoch
    if total_steps < 1:
        raise TrainingError("the run needs at least one step")

    torch.manual_seed(seed)
    model = ChoreNet(config.model).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=tc.lr)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, total_steps, tc.lr_decay_at, tc.lr_gamma)
    )
    start_step = 0
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start_step = int(state["step"])
    net: torch.nn.Module = model
    if world_size > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )

    train_items = ItemSet(train_paths, config, seed, options.cache_items, augment=True)
    val_items = ItemSet(val_paths or train_paths, config, seed, min(options.cache_items, tc.val_items))
    val_indices = list(range(min(tc.val_items, len(val_items))))
    settings = _settings(options, config, total_steps, world_size, len(train_paths), val_source, precision)
    log = TrainingLog(run_dir / "log.csv")
    if rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(run_dir / "config.json", settings)
        write_provenance(run_dir, settings, {"seed": seed})
        if state is not None:
            log.resume(start_step)

    def checkpoint(step: int) -> Path:
        path = checkpoint_path(ckpt_dir, step)
        save_checkpoint(
            path,
            {
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "step": step,
                "total_steps": total_steps,
                "config": config.to_dict(),
                "variant": variant,
                "seed": seed,
                "world_size": world_size,
            },
        )
        prune_checkpoints(ckpt_dir, options.keep_checkpoints)
        return path

    def validate(step: int) -> None:
        metrics = evaluate_items(model, val_items, val_indices, config, device)
        model.train()
        log.add(
            {
                "step": step,
                "epoch": step // per_epoch,
                "split": "val",
                "lr": optimizer.param_groups[0]["lr"],
                **metrics,
            }
        )

    def flush(plot: bool) -> None:
        log.write()
        if plot:  # a figure costs about a second: only at validations and at the end
            title = f"CHORE {config.name}, {variant}, seed {seed}"
            plot_learning_curve(log.frame(), run_dir / "learning_curve.png", title)

    bar = tqdm(
        total=total_steps,
        initial=start_step,
        desc="chore-train",
        unit="step",
        disable=not options.progress or rank != 0,
        dynamic_ncols=True,
    )
    model.train()
    autocast = precision_autocast(tc.precision, device)
    last_ckpt: Path | None = None
    step = start_step
    tick = time.perf_counter()
    try:
        while step < total_steps:
            if options.stop_after is not None and step >= options.stop_after:
                return TrainResult(step, total_steps, last_ckpt, run_dir)
            epoch, indices = step_indices(step, len(train_items), tc.batch_size, seed, world_size, rank)
            batch = train_items.batch(indices, epoch).to(device)
            with autocast:
                outputs = net(batch.image, batch.points, batch.K, batch.crop)
            loss, terms = chore_loss(outputs, batch.targets, config.loss, config.model.outside_udf)
            if not torch.isfinite(loss):
                raise TrainingError(f"loss became {float(loss)} at step {step}; lower the learning rate")
            lr = optimizer.param_groups[0]["lr"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            step += 1
            values = torch.stack([loss.detach(), *(terms[k].detach() for k in LOSS_TERMS)])
            if world_size > 1:
                dist.all_reduce(values)
                values /= world_size
            now = time.perf_counter()
            rate = 1.0 / max(now - tick, 1e-9)
            tick = now
            if rank == 0:
                log.add(
                    {
                        "step": step,
                        "epoch": epoch,
                        "split": "train",
                        "lr": lr,
                        "loss": float(values[0]),
                        **{k: float(v) for k, v in zip(LOSS_TERMS, values[1:], strict=True)},
                        "steps_per_s": rate,
                    }
                )
                bar.set_postfix(loss=f"{float(values[0]):.4g}", refresh=False)
                bar.update(1)
                is_last = step == total_steps
                validating = step % tc.val_every == 0 or is_last
                checkpointing = step % tc.checkpoint_every == 0 or is_last
                if validating:
                    validate(step)
                if validating or checkpointing or step % tc.log_every == 0:
                    flush(plot=validating)  # the log never lags behind a checkpoint
                if checkpointing:
                    last_ckpt = checkpoint(step)
                tick = time.perf_counter()  # validation and writing are not training time
    finally:
        bar.close()
    if rank == 0 and step == start_step and start_step == total_steps:
        last_ckpt = existing[-1][1] if existing else None  # resumed a finished run: nothing to do
    record = {
        "rank": rank,
        "world_size": world_size,
        "steps": step,
        "parameters_sha256": parameter_digest(model),
    }
    write_json_atomic(run_dir / "ranks" / f"rank{rank}.json", record)
    if world_size > 1:
        dist.barrier()
    return TrainResult(step, total_steps, last_ckpt, run_dir)
