"""chore-train: train the CHORE network on chore-prep items.

Examples:
  chore-train PREP_ROOT -o runs/tiny --config tiny --steps 2000 --seed 0
  chore-train PREP_ROOT -o runs/tiny --resume
  chore-train PREP_ROOT -o runs/tuned --init runs/tiny/checkpoints/step_0002000.pt --lr 3e-4 --steps 1000
  torchrun --nproc_per_node 2 -m chore_eval.cli.train PREP_ROOT -o runs/ddp --config tiny --steps 500
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from chore_eval.common.paths import check_output_folder
from chore_eval.model.checkpoint import CheckpointError, checkpoint_file, read_checkpoint
from chore_eval.model.config import PRECISIONS, ChoreConfig, config_from_dict, named_config
from chore_eval.model.data import ItemError
from chore_eval.model.training import TrainingError, TrainOptions, train
from chore_eval.model.variants import DEPTH_AWARE, VARIANTS


def _add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """The items to train on, the run folder and the configuration."""
    parser.add_argument(
        "prep_root",
        type=Path,
        help="chore-prep output folder (holds manifest.csv and one folder per variant)",
    )
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        help="run folder: config, provenance, log.csv, learning_curve.png, checkpoints/",
    )
    parser.add_argument(
        "--config",
        help="named configuration 'tiny' (CPU, 128² crops, 2 stacks) or 'paper' (512², 5 "
        "stacks, 256 channels, the paper's schedule), or a JSON file written by "
        "chore-train (its config.json or a config dict); default: tiny, or --init's",
    )
    parser.add_argument(
        "--variant",
        choices=sorted(VARIANTS),
        help="preprocessing variant to train on (weak-perspective uses the orthographic "
        "projection); default: depth-aware, or --init's",
    )
    parser.add_argument(
        "--init",
        type=Path,
        metavar="NETWORK",
        help="start a new run from this network's weights (a chore-train step checkpoint or an "
        "exported file such as chore_eval/model/checkpoints/depth-aware-1008.pt) with a fresh Adam "
        "and learning-rate schedule: fine-tuning. Its configuration and variant are the run's; "
        "--lr, --batch and the other overrides apply on top; the file and its SHA-256 are recorded "
        "in config.json",
    )


def _add_training_arguments(parser: argparse.ArgumentParser) -> None:
    """How long to train, and the single-field overrides of the configuration (``_OVERRIDES``)."""
    length = parser.add_mutually_exclusive_group()
    length.add_argument("--steps", type=int, help="total optimisation steps (global batches)")
    length.add_argument(
        "--epochs",
        type=int,
        help="total passes over the training items (default: the configuration's epochs)",
    )
    parser.add_argument("--batch", type=int, help="items per process and step (default: the configuration's)")
    parser.add_argument("--points", type=int, help="query points per item (default: the configuration's)")
    parser.add_argument("--lr", type=float, help="initial Adam learning rate (default: the configuration's)")
    parser.add_argument(
        "--precision",
        choices=list(PRECISIONS),
        help="training arithmetic. auto: bfloat16 where the hardware does it natively (CPUs with "
        "AMX or AVX-512 BF16, CUDA GPUs of compute capability 8.0+), float32 elsewhere (on AVX2-only "
        "CPUs bfloat16 is emulated and about 10x slower). bfloat16 runs the encoder and the decoders' "
        "hidden layers under autocast; weights, losses and evaluation stay float32. The choice and "
        "its reason are printed and recorded in config.json (default: the configuration's: auto for "
        "tiny, float32 for paper)",
    )
    parser.add_argument(
        "--flip",
        type=float,
        metavar="PROB",
        help="probability of mirroring a training draw (x -> -x with left/right parts swapped; exact "
        "for the pca rotation target, see chore_eval.model.augment); 0 = the release's training "
        "(default: the configuration's)",
    )
    parser.add_argument("--checkpoint-every", type=int, help="steps between checkpoints (default: config)")
    parser.add_argument("--val-every", type=int, help="steps between validations (default: config)")
    parser.add_argument("--val-items", type=int, help="held-out items per validation (default: config)")


def _add_process_arguments(parser: argparse.ArgumentParser) -> None:
    """Where and how the process runs: device, resumption, seed, cache, threads, progress bar."""
    parser.add_argument(
        "--device",
        default="auto",
        choices=["auto", "cpu", "cuda"],
        help="where to train; auto = CUDA when available; default: auto",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in OUTPUT from its newest checkpoint (configuration, variant "
        "and seed come from the checkpoint; --steps/--epochs may extend the run)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed for the weights and the data order (default 0)"
    )
    parser.add_argument(
        "--cache-items",
        type=int,
        default=256,
        help="decoded items kept in memory per process (0 = read every time); default 256",
    )
    parser.add_argument(
        "--threads",
        type=int,
        help="torch CPU threads per process (default: torch's choice; 1 is faster on a "
        "machine whose cores are busy with other work)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``chore-train`` (also read by the docs' command page)."""
    parser = argparse.ArgumentParser(
        prog="chore-train",
        description="Train the CHORE network (stacked hourglass + pixel-aligned field decoders) on the "
        "items written by chore-prep. Validation uses the test split (or every 10th train "
        "item when there is none). Works on one CPU, one GPU or several processes under torchrun.",
    )
    _add_data_arguments(parser)
    _add_training_arguments(parser)
    _add_process_arguments(parser)
    return parser


def _load_config(spec: str) -> ChoreConfig:
    path = Path(spec)
    if path.suffix == ".json" or path.exists():
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: not a readable JSON configuration ({exc})") from None
        return config_from_dict(data.get("config", data))
    return named_config(spec)


def _base_config(args: argparse.Namespace) -> tuple[ChoreConfig, str]:
    """(configuration, variant) before the overrides: --init's network's, or --config's and --variant's."""
    if args.init is None:
        return _load_config(args.config or "tiny"), args.variant or DEPTH_AWARE
    network = read_checkpoint(checkpoint_file(args.init))
    if args.variant is not None and args.variant != network.variant:
        raise ValueError(f"{args.init}: a {network.variant} network, but --variant {args.variant} was given")
    return network.config, network.variant


#: Command-line flag → (``TrainConfig`` field, argparse destination) of the single-field overrides.
_OVERRIDES = {
    "--batch": ("batch_size", "batch"),
    "--points": ("points_per_image", "points"),
    "--lr": ("lr", "lr"),
    "--precision": ("precision", "precision"),
    "--flip": ("horizontal_flip", "flip"),
    "--checkpoint-every": ("checkpoint_every", "checkpoint_every"),
    "--val-every": ("val_every", "val_every"),
    "--val-items": ("val_items", "val_items"),
}
_COUNT_FIELDS = ("batch_size", "points_per_image", "checkpoint_every", "val_every", "val_items")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.init is not None and args.config is not None:
            raise ValueError("--init takes the network's configuration; drop --config")
        config, variant = _base_config(args)
        given = {flag: (field, getattr(args, dest)) for flag, (field, dest) in _OVERRIDES.items()
                 if getattr(args, dest) is not None}
        for flag, (field, value) in given.items():
            if field in _COUNT_FIELDS and value < 1:
                raise ValueError(f"{flag} must be at least 1")
        if args.resume and given:
            raise ValueError("--resume continues with the checkpoint's configuration; drop "
                             + ", ".join(given))
        overrides = {field: value for field, value in given.values()}
        config = config.replace(train=overrides)
        if args.threads is not None:
            if args.threads < 1:
                raise ValueError("--threads must be at least 1")
            torch.set_num_threads(args.threads)
        if not args.prep_root.is_dir():
            raise ValueError(f"{args.prep_root}: no such folder")
        check_output_folder(args.output)
        result = train(
            TrainOptions(
                prep_root=args.prep_root,
                run_dir=args.output,
                config=config,
                variant=variant,
                steps=args.steps,
                epochs=args.epochs,
                device=args.device,
                resume=args.resume,
                init=args.init,
                seed=args.seed,
                cache_items=args.cache_items,
                progress=not args.no_progress,
            )
        )
    except (TrainingError, ItemError, CheckpointError, ValueError, OSError) as exc:
        print(f"chore-train: error: {exc}", file=sys.stderr)
        return 2
    print(f"trained {result.steps}/{result.total_steps} steps; checkpoint: {result.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
