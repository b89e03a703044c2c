"""``chore-prep``: validate a BEHAVE-format root (``--dry-run``) or turn it into CHORE training items.

Usage::

    chore-prep BEHAVE_ROOT --dry-run [--json] [--split train|test|all] [--kinects 0,1,2,3]
    chore-prep BEHAVE_ROOT [-o OUT] [--split ...] [--kinects ...] [--variant ...] [--z0 2.2]
               [--points 10000,49000,50000] [--resolution 512] [--workers N] [--seed S] [--overwrite]
               [--executor local|ray] [--ray-address ADDR]

Without ``-o`` the items go to ``<BEHAVE_ROOT>-chore-prep`` beside the dataset, or to
``./<name>-chore-prep`` in the working directory when the dataset's folder is not writable; the folder
is printed. Bad input (not a BEHAVE root, bad option values) prints one line and exits with status 2;
skipped items leave the exit status at 0.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import NoReturn

from chore_eval.behave import BehaveFormatError, NotBehaveRootError
from chore_eval.common import paths
from chore_eval.common.argtypes import counts, positive
from chore_eval.common.parallel import add_execution_arguments, execution_from_args
from chore_eval.model.variants import DEFAULT_Z0, DEPTH_AWARE, VARIANTS

VARIANT_CHOICES = (*VARIANTS, "all")
#: Appended to the dataset folder's name to make the default output folder.
DEFAULT_OUT_SUFFIX = "-chore-prep"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _kinect_list(text: str) -> list[int]:
    try:
        values = sorted({int(v) for v in text.split(",") if v.strip() != ""})
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated Kinect ids such as 0,1,2,3, got {text!r}") from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"expected non-negative Kinect ids, got {text!r}")
    return values




def build_parser() -> argparse.ArgumentParser:
    """The ``chore-prep`` argument parser (both the dry run and the preprocessing run)."""
    parser = _Parser(
        prog="chore-prep",
        description="Validate a BEHAVE-format dataset (--dry-run) or preprocess it into CHORE training "
                    "items: depth-aware scaled GT meshes, query points with exact UDFs, part and pose "
                    "labels, and 5-channel image crops.",
    )
    parser.add_argument("root", metavar="BEHAVE_ROOT",
                        help="BEHAVE-format dataset root (holds sequences/, calibs/, objects/, split.json)")
    parser.add_argument("-o", "--out", metavar="OUT",
                        help="output folder for the prepared items (default: BEHAVE_ROOT's folder name "
                             f"+ '{DEFAULT_OUT_SUFFIX}' beside the dataset, or in the working directory "
                             "when the dataset's parent folder is not writable; printed)")
    parser.add_argument("--dry-run", action="store_true",
                        help="only validate and print an inventory of usable (frame, view) items and the "
                             "reasons others are skipped; writes nothing")
    parser.add_argument("--json", action="store_true",
                        help="with --dry-run: print the inventory as one JSON document on stdout")
    parser.add_argument("--split", choices=("train", "test", "all"), default="all",
                        help="sequences to use, by split.json (default: all, including sequences in "
                             "neither list)")
    parser.add_argument("--kinects", type=_kinect_list, default=None, metavar="IDS",
                        help="comma-separated Kinect views to use, e.g. 0,1,2,3 (default: each "
                             "sequence's own list from info.json)")
    parser.add_argument("--variant", choices=VARIANT_CHOICES, default=DEPTH_AWARE,
                        help="how GT meshes are placed: depth-aware scaling to --z0 (the paper's), "
                             "direct-perspective (unchanged), weak-perspective (translated to --z0), or "
                             "all three (default: depth-aware)")
    parser.add_argument("--z0", type=positive(float), default=DEFAULT_Z0, metavar="METRES",
                        help="depth of the body centre after depth-aware scaling, in metres "
                             f"(default {DEFAULT_Z0:g})")
    parser.add_argument("--points", type=counts(3, "point counts"), default=(10000, 49000, 50000),
                        metavar="N1,N2,N3",
                        help="query points per item for the noise sigmas 0.08, 0.02, 0.003 m "
                             "(default 10000,49000,50000)")
    parser.add_argument("--resolution", type=positive(int), default=512, metavar="PX",
                        help="side of the stored square image crop in pixels (default 512)")
    add_execution_arguments(parser, task="item",
                            note="the dry run runs here, and uses processes only for trees of 4000 frames "
                                 "or more")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="random seed; the same seed writes the same bytes (default 0)")
    parser.add_argument("--part-labels", default=None, metavar="FILE",
                        help="CHORE's per-vertex part file (smpl_parts_dense.pkl, 14 lists of vertex ids; "
                             "yours, not shipped) to label the parts of 6890-vertex SMPL-H bodies instead "
                             "of the default labels from the skinning weights")
    parser.add_argument("--overwrite", action="store_true",
                        help="redo items that are already done (default: resume, skipping them)")
    return parser


def _fail(message: str) -> int:
    print(f"chore-prep: error: {message}", file=sys.stderr)
    return 2


def prep_config(args: argparse.Namespace):
    """The :class:`~preprocessing.prepare.PrepConfig` (what decides an item's content) of the parsed
    options, built once here; ValueError for values the parser cannot check."""
    from pathlib import Path

    from chore_eval.model.variants import parse_variants
    from preprocessing.prepare import PrepConfig
    from preprocessing.targets import QuerySettings

    if args.resolution < 8:
        raise ValueError(f"--resolution must be at least 8, got {args.resolution}")
    part_labels = None
    if args.part_labels:  # an absolute path: workers may run elsewhere
        part_labels = str(Path(args.part_labels).expanduser().resolve())
        if not Path(part_labels).is_file():
            raise ValueError(f"--part-labels {args.part_labels}: no such file")
    return PrepConfig(variants=tuple(parse_variants(args.variant)), z0=args.z0,
                      queries=QuerySettings(counts=tuple(args.points)), resolution=args.resolution,
                      seed=args.seed, part_labels=part_labels)


def run_items(args: argparse.Namespace) -> int:
    """chore-prep without --dry-run: prepare, print the summary; exit status 0, or 1 when some items
    failed (bad input raises, and :func:`main` prints it as one line)."""
    from chore_eval.behave import BehaveRoot
    from preprocessing.pipeline import prepare_dataset  # heavy imports only for the real run

    paths.check_output_folder(args.out)
    try:
        BehaveRoot(args.root)
    except NotBehaveRootError:
        pass  # refused by the pipeline, with its own message
    else:
        paths.check_outside(args.out, args.root)
    summary = prepare_dataset(args.root, args.out, prep_config(args), split=args.split, kinects=args.kinects,
                              execution=execution_from_args(args), overwrite=args.overwrite)
    print(summary.describe())
    return 1 if summary.failed else 0


def run_dry_run(args: argparse.Namespace) -> int:
    """Validate ``args.root`` and print the inventory (table, or JSON with ``--json``)."""
    from preprocessing.inventory import build_inventory, format_table

    inventory = build_inventory(args.root, split=args.split, kinects=args.kinects,
                                workers=execution_from_args(args).worker_count)
    if args.json:
        sys.stdout.write(json.dumps(inventory, indent=2) + "\n")
    else:
        print(format_table(inventory))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``chore-prep``; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.json and not args.dry_run:
        parser.error("--json only applies to --dry-run")
    try:
        if args.dry_run:
            return run_dry_run(args)
        if not args.out:
            from chore_eval.behave import BehaveRoot

            BehaveRoot(args.root)  # a path that is no BEHAVE root is refused before a folder is chosen
            args.out = str(paths.default_output(args.root, DEFAULT_OUT_SUFFIX))
            print(f"chore-prep: no -o given: writing the items to {args.out}", file=sys.stderr)
        return run_items(args)
    except (NotBehaveRootError, BehaveFormatError, ValueError, OSError) as exc:
        return _fail(str(exc))
    except KeyboardInterrupt:
        return _fail("interrupted")


if __name__ == "__main__":
    sys.exit(main())
