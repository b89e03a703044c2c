"""chore-body: inspect body models and rebuild the free SMPL-H-layout model.

chore-body info [--model free|smplh|smpl] [--gender neutral|male|female|all] [--model-dir DIR] [--check]
chore-body build-free OUT_DIR [--seed S] [--samples N]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="chore-body",
        description="Inspect SMPL / SMPL-H / free body models and rebuild the shipped free model.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    info = sub.add_parser("info", help="print vertex, joint and shape counts and the height range of a model")
    info.add_argument(
        "--model",
        choices=("free", "smplh", "smpl"),
        default="free",
        help="which body model: the shipped free model (default) or the user's SMPL-H / SMPL files",
    )
    info.add_argument(
        "--gender",
        choices=("neutral", "male", "female", "all"),
        default="all",
        help="model gender; 'all' (default) prints every gender that is found",
    )
    info.add_argument(
        "--model-dir",
        type=Path,
        default=None,
        help="folder holding SMPL-H / SMPL model files (default: $CHORE_BODY_MODELS)",
    )
    info.add_argument(
        "--check",
        action="store_true",
        help="also run the quality checks (weights, regressor, joints inside, parts, elbow bend)",
    )
    info.add_argument("--json", action="store_true", help="print one JSON object per model instead of text")

    build = sub.add_parser(
        "build-free",
        help="rebuild the free SMPL-H-layout model from the anny package (needs anny, warp-lang)",
    )
    build.add_argument(
        "out_dir", type=Path, help="folder to write free_smplh_<gender>.npz and provenance.json"
    )
    build.add_argument("--seed", type=int, default=0, help="seed of the phenotype sampling (default 0)")
    build.add_argument(
        "--samples",
        type=int,
        default=200,
        help="adult phenotypes sampled per gender for the shape space and regressor (default 200)",
    )
    return parser


def _info(args: argparse.Namespace) -> int:
    from chore_eval.body import load_body_model
    from chore_eval.body.files import BodyModelNotFoundError, free_model_build_versions
    from chore_eval.body.quality import heights_for_beta0, run_checks

    genders = ("neutral", "male", "female") if args.gender == "all" else (args.gender,)
    shown = 0
    errors = []
    for gender in genders:
        try:
            model = load_body_model(args.model, gender, args.model_dir)
        except BodyModelNotFoundError as exc:
            errors.append(str(exc))
            continue
        heights = heights_for_beta0(model)
        record = {
            "model": args.model,
            "gender": gender,
            "file": model.source,
            "vertices": model.num_vertices,
            "faces": int(model.faces.shape[0]),
            "joints": model.num_joints,
            "betas": model.num_betas,
            "pose_correctives": model.has_pose_correctives,
            "height_m_mean_shape": round(float(heights[1]), 3),
            "height_m_beta0_-2_to_+2": [round(float(heights[0]), 3), round(float(heights[2]), 3)],
            "body25_landmarks": bool(model.landmarks),
        }
        if args.model == "free":
            record["build_versions"] = free_model_build_versions(model.source)
        if args.check:
            record["checks"] = run_checks(model, np.random.default_rng(0))
        shown += 1
        if args.json:
            print(json.dumps(record))
        else:
            print(f"{args.model} {gender}: {record['file']}")
            for key, value in record.items():
                if key == "build_versions":
                    built = ", ".join(f"{k} {v}" for k, v in value.items()) or "not recorded"
                    print(f"  built with: {built}")
                elif key not in ("model", "gender", "file", "checks"):
                    print(f"  {key}: {value}")
            for key, value in record.get("checks", {}).items():
                print(f"  check {key}: {value}")
    if shown == 0:
        raise BodyModelNotFoundError(errors[0])
    return 0


def _build_free(args: argparse.Namespace) -> int:
    if args.samples < 20:
        raise ValueError(
            f"--samples must be at least 20 (got {args.samples}): the shape space has 10 directions"
        )
    try:
        import anny  # noqa: F401
    except ImportError:
        raise ValueError(
            "build-free needs the optional 'anny' package (and warp-lang): pip install 'chore-toolkit[anny]'"
        ) from None
    from chore_eval.body.free_build import (
        GENDERS,
        build_free_model,
        installed_build_versions,
        write_free_model,
    )
    from chore_eval.common.provenance import write_provenance

    steps = 3 * len(GENDERS) + 1
    with tqdm(total=steps, desc="build-free", unit="step") as bar:

        def progress(message: str) -> None:
            bar.set_postfix_str(message)
            bar.update(1)

        models = build_free_model(samples=args.samples, seed=args.seed, progress=progress)
    paths = write_free_model(args.out_dir, models)
    write_provenance(
        args.out_dir, {"samples": args.samples, "versions": installed_build_versions()}, {"seed": args.seed}
    )
    for path in paths:
        print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from chore_eval.body.files import BodyModelError, BodyModelNotFoundError

    try:
        if args.command == "info":
            return _info(args)
        return _build_free(args)
    except (BodyModelError, BodyModelNotFoundError, ValueError, OSError) as exc:
        print(f"chore-body: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
