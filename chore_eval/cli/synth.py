"""``chore-synth``: write a synthetic BEHAVE-format dataset (exact ground truth, simulated detectors)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from chore_eval.common.parallel import add_execution_arguments, execution_from_args
from chore_eval.common.paths import check_output_folder
from chore_eval.common.ray_executor import RayUnavailableError
from chore_eval.synth.generate import DEFAULT_IMAGE_SCALE, SynthConfig, generate
from chore_eval.synth.procedural import CATEGORIES


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="chore-synth",
        description="Generate a synthetic dataset laid out file for file like a BEHAVE download: 4-Kinect "
                    "calibrations, the 20 object templates, sequences with GT person (free body model, "
                    "SMPL-H format) and object fits, per-view colour, depth and masks rendered by ray "
                    "casting, and simulated OpenPose and FrankMocap files.",
    )
    parser.add_argument("out_root", type=Path, help="output folder (the BEHAVE root to create)")
    parser.add_argument("--sequences", type=int, default=4,
                        help="number of sequences; every fourth, starting with the second, is a Date03 test "
                             "sequence (default 4)")
    parser.add_argument("--frames", type=int, default=3, help="frames per sequence, 1 s apart (default 3)")
    parser.add_argument("--categories", nargs="+", default=list(CATEGORIES), metavar="NAME",
                        help="object categories to cycle through (default: all 20 BEHAVE objects)")
    parser.add_argument("--image-scale", type=float, default=DEFAULT_IMAGE_SCALE,
                        help="image size relative to BEHAVE's 2048x1536 Kinect colour images, intrinsics "
                             f"scaled to match (default {DEFAULT_IMAGE_SCALE} = 512x384; 1 = full size)")
    parser.add_argument("--seed", type=int, default=0, help="random seed; same seed, same bytes (default 0)")
    add_execution_arguments(parser, task="frame")
    parser.add_argument("--overwrite", action="store_true",
                        help="allow writing into a folder that already holds a sequences/ tree")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        config = SynthConfig(out_root=args.out_root, sequences=args.sequences, frames=args.frames,
                             categories=tuple(args.categories), image_scale=args.image_scale, seed=args.seed,
                             execution=execution_from_args(args))
        config.validate()
        check_output_folder(args.out_root, "")
        if (args.out_root / "sequences").exists() and not args.overwrite:
            raise ValueError(f"{args.out_root} already holds a sequences/ folder; pass --overwrite or choose "
                             "another folder")
    except ValueError as exc:
        print(f"chore-synth: error: {exc}", file=sys.stderr)
        return 2
    try:
        results = generate(config, progress=not args.quiet)
    except RayUnavailableError as exc:  # a cluster that cannot be reached or used
        print(f"chore-synth: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"chore-synth: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the folder became unwritable, the disk is full
        print(f"chore-synth: error: {exc}", file=sys.stderr)
        return 2
    vis = np.array([v for r in results for v in r.visibility])
    v2v = np.array([v for r in results for v in r.mocap_v2v])
    print(f"wrote {len(results)} frames x 4 views to {args.out_root}; object visibility < 0.3 in "
          f"{(vis < 0.3).mean():.0%} of views; simulated FrankMocap v2v {100 * v2v.mean():.1f} cm "
          f"(range {100 * v2v.min():.1f}-{100 * v2v.max():.1f}); per-view numbers in synth_stats.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
