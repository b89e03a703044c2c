"""The training loop behind ``chore-train``: data, optimisation, validation, checkpoints, resume, DDP.

Run folder (RUN_DIR)::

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

Fine-tuning (``init``): a new run whose weights start from another network's file (checkpoint or
exported reference) instead of the seeded initialisation; Adam and the schedule start afresh at step 0,
so the step decay falls at the fractions of the new run. ``config.json`` records the file and its
SHA-256; a resumed fine-tuning run reads its weights from its own checkpoints.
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
from chore_eval.common.provenance import file_sha256, write_provenance
from chore_eval.model.checkpoint import (
    Checkpoint,
    checkpoint_file,
    checkpoint_path,
    list_checkpoints,
    prune_checkpoints,
    read_checkpoint,
    save_checkpoint,
)
from chore_eval.model.config import ChoreConfig, with_variant
from chore_eval.model.data import ItemSet, find_items, has_split, step_indices, steps_per_epoch
from chore_eval.model.field_metrics import evaluate_items
from chore_eval.model.network import ChoreNet
from chore_eval.model.precision import PrecisionChoice, announce, choose_precision, precision_autocast
from chore_eval.model.runlog import TrainingLog, plot_learning_curve
from chore_eval.model.training_losses import LOSS_TERMS, chore_loss
from chore_eval.model.variants import DEPTH_AWARE


class TrainingError(ValueError):
    """Bad training input (no items, a run folder in the way, an unreadable checkpoint)."""


@dataclass
class TrainOptions:
    """Everything one training run needs. ``steps`` wins over ``epochs``; neither → the config's epochs."""

    prep_root: Path
    run_dir: Path
    config: ChoreConfig
    variant: str = DEPTH_AWARE
    steps: int | None = None
    epochs: int | None = None
    device: str = "auto"
    resume: bool = False
    init: Path | None = None  # network file whose weights start a new run (fine-tuning)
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


def _init_record(path: Path) -> dict[str, str]:
    """The fine-tuning start as ``config.json`` records it: the file read and its SHA-256."""
    file = checkpoint_file(path)
    return {"file": str(file), "sha256": file_sha256(file)}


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
        "init": None if options.init is None else _init_record(Path(options.init)),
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


def _start(options: TrainOptions, run_dir: Path, device: torch.device):
    """(options with the run's variant and seed, configuration, the checkpoint resumed from or None,
    existing checkpoints): a fresh run, or the newest checkpoint's run when resuming."""
    ckpt_dir = run_dir / "checkpoints"
    existing = list_checkpoints(ckpt_dir)
    if options.resume and options.init is not None:
        raise TrainingError(f"{run_dir}: --init starts a new run; a resumed run reads its own checkpoints")
    if options.resume:
        if not existing:
            raise TrainingError(f"{run_dir}: --resume given but there is no checkpoint in {ckpt_dir}")
        resumed = read_checkpoint(existing[-1][1], map_location=device)
        if resumed.seed is None or resumed.step is None:
            raise TrainingError(f"{resumed.path}: records no seed or step, so the run cannot resume")
        config, variant, seed = resumed.config, resumed.variant, resumed.seed
    else:
        if existing:
            raise TrainingError(f"{run_dir}: already holds checkpoints; pass --resume or choose a new folder")
        resumed = None
        config, variant, seed = with_variant(options.config, options.variant), options.variant, options.seed
    return TrainOptions(**{**options.__dict__, "variant": variant, "seed": seed}), config, resumed, existing


def _total_steps(options: TrainOptions, epochs: int, per_epoch: int, resumed: Checkpoint | None) -> int:
    """The run's length: ``--steps``, else ``--epochs``, else the resumed run's, else the configuration's."""
    if options.steps is not None:
        total = options.steps
    elif options.epochs is not None:
        total = options.epochs * per_epoch
    elif resumed is not None:
        total = int(resumed.state["total_steps"])
    else:
        total = epochs * per_epoch
    if total < 1:
        raise TrainingError("the run needs at least one step")
    return total


class _Run:
    """One process's training run: model, optimiser, scheduler, data and log, and its steps."""

    def __init__(self, options: TrainOptions, world_size: int, rank: int, device: torch.device) -> None:
        self.run_dir = Path(options.run_dir)
        self.world_size, self.rank, self.device = world_size, rank, device
        options, config, resumed, self.existing = _start(options, self.run_dir, device)
        self.options, self.variant, self.seed = options, options.variant, options.seed
        # The checkpoints and config.json hold the resolved precision, so a resumed run keeps it.
        self.precision = choose_precision(config.train.precision, device)
        self.config = config = config.replace(train={"precision": self.precision.precision})
        if rank == 0:
            announce(self.precision)

        train_paths, val_paths, val_source = split_items(Path(options.prep_root), self.variant)
        if not train_paths:
            raise TrainingError(f"{options.prep_root}: no {self.variant} training items")
        tc = self.tc = config.train
        self.per_epoch = steps_per_epoch(len(train_paths), tc.batch_size, world_size)
        self.total_steps = total = _total_steps(options, tc.epochs, self.per_epoch, resumed)
        self._build_model(resumed)
        self.train_items = ItemSet(train_paths, config, self.seed, options.cache_items, augment=True)
        self.val_items = ItemSet(val_paths or train_paths, config, self.seed,
                                 min(options.cache_items, tc.val_items))
        self.val_indices = list(range(min(tc.val_items, len(self.val_items))))
        settings = _settings(options, config, total, world_size, len(train_paths), val_source, self.precision)
        self.log = TrainingLog(self.run_dir / "log.csv")
        if rank == 0:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            write_json_atomic(self.run_dir / "config.json", settings)
            write_provenance(self.run_dir, settings, {"seed": self.seed})
            if resumed is not None:
                self.log.resume(self.start_step)

    def _build_model(self, resumed: Checkpoint | None) -> None:
        """Network (seeded), Adam and the step-decay schedule, restored from ``resumed`` when resuming."""
        tc, total = self.tc, self.total_steps
        torch.manual_seed(self.seed)
        self.model = ChoreNet(self.config.model).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=tc.lr)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: lr_factor(s, total, tc.lr_decay_at, tc.lr_gamma)
        )
        self.start_step = 0
        if resumed is not None:
            state = resumed.state
            self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.start_step = resumed.step
        elif self.options.init is not None:
            self._load_init(Path(self.options.init))
        self.net: torch.nn.Module = self.model
        if self.world_size > 1:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None
            )

    def _load_init(self, path: Path) -> None:
        """The weights of the network file ``path`` (same model configuration, strict) into the model."""
        network = read_checkpoint(checkpoint_file(path), map_location=self.device)
        if network.config.model != self.config.model:
            raise TrainingError(f"{path}: its network's model configuration differs from the run's")
        self.model.load_state_dict(network.network(self.device).state_dict())

    def checkpoint(self, step: int) -> Path:
        ckpt_dir = self.run_dir / "checkpoints"
        path = checkpoint_path(ckpt_dir, step)
        save_checkpoint(
            path,
            {
                "model": self.model.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "step": step,
                "total_steps": self.total_steps,
                "config": self.config.to_dict(),
                "variant": self.variant,
                "seed": self.seed,
                "world_size": self.world_size,
            },
        )
        prune_checkpoints(ckpt_dir, self.options.keep_checkpoints)
        return path

    def validate(self, step: int) -> None:
        metrics = evaluate_items(self.model, self.val_items, self.val_indices, self.config, self.device)
        self.model.train()
        self.log.add(
            {
                "step": step,
                "epoch": step // self.per_epoch,
                "split": "val",
                "lr": self.optimizer.param_groups[0]["lr"],
                **metrics,
            }
        )

    def flush(self, plot: bool) -> None:
        self.log.write()
        if plot:  # a figure costs about a second: only at validations and at the end
            title = f"CHORE {self.config.name}, {self.variant}, seed {self.seed}"
            plot_learning_curve(self.log.frame(), self.run_dir / "learning_curve.png", title)

    def step(self, step: int, autocast) -> tuple[int, float, torch.Tensor]:
        """One optimisation step from ``step``: (epoch, learning rate used, the losses averaged over the
        processes: total first, then :data:`LOSS_TERMS`)."""
        tc = self.tc
        epoch, indices = step_indices(step, len(self.train_items), tc.batch_size, self.seed, self.world_size,
                                      self.rank)
        batch = self.train_items.batch(indices, epoch).to(self.device)
        with autocast:
            outputs = self.net(batch.image, batch.points, batch.K, batch.crop)
        loss, terms = chore_loss(outputs, batch.targets, self.config.loss, self.config.model.outside_udf)
        if not torch.isfinite(loss):
            raise TrainingError(f"loss became {float(loss)} at step {step}; lower the learning rate")
        lr = self.optimizer.param_groups[0]["lr"]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.scheduler.step()
        values = torch.stack([loss.detach(), *(terms[k].detach() for k in LOSS_TERMS)])
        if self.world_size > 1:
            dist.all_reduce(values)
            values /= self.world_size
        return epoch, lr, values

    def after_step(self, step: int, epoch: int, lr: float, values: torch.Tensor, rate: float,
                   bar: tqdm) -> Path | None:
        """Rank 0's log row, progress, validation and checkpoint after ``step``; the checkpoint written."""
        tc = self.tc
        self.log.add(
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
        is_last = step == self.total_steps
        validating = step % tc.val_every == 0 or is_last
        checkpointing = step % tc.checkpoint_every == 0 or is_last
        if validating:
            self.validate(step)
        if validating or checkpointing or step % tc.log_every == 0:
            self.flush(plot=validating)  # the log never lags behind a checkpoint
        return self.checkpoint(step) if checkpointing else None

    def loop(self) -> TrainResult:
        """Train from the start step to the end (or ``stop_after``), then write this rank's record."""
        total, start = self.total_steps, self.start_step
        bar = tqdm(total=total, initial=start, desc="chore-train", unit="step",
                   disable=not self.options.progress or self.rank != 0, dynamic_ncols=True)
        self.model.train()
        autocast = precision_autocast(self.tc.precision, self.device)
        last_ckpt: Path | None = None
        step = start
        tick = time.perf_counter()
        try:
            while step < total:
                if self.options.stop_after is not None and step >= self.options.stop_after:
                    return TrainResult(step, total, last_ckpt, self.run_dir)
                epoch, lr, values = self.step(step, autocast)
                step += 1
                now = time.perf_counter()
                rate = 1.0 / max(now - tick, 1e-9)
                tick = now
                if self.rank == 0:
                    last_ckpt = self.after_step(step, epoch, lr, values, rate, bar) or last_ckpt
                    tick = time.perf_counter()  # validation and writing are not training time
        finally:
            bar.close()
        if self.rank == 0 and step == start and start == total:
            last_ckpt = self.existing[-1][1] if self.existing else None  # resumed a finished run
        record = {
            "rank": self.rank,
            "world_size": self.world_size,
            "steps": step,
            "parameters_sha256": parameter_digest(self.model),
        }
        write_json_atomic(self.run_dir / "ranks" / f"rank{self.rank}.json", record)
        if self.world_size > 1:
            dist.barrier()
        return TrainResult(step, total, last_ckpt, self.run_dir)


def _train(options: TrainOptions, world_size: int, rank: int, device: torch.device) -> TrainResult:
    return _Run(options, world_size, rank, device).loop()
