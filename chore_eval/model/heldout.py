"""Held-out evaluation of a trained checkpoint: field metrics and neural-reconstruction Chamfer.

  python -m chore_eval.model.heldout CHECKPOINT PREP_ROOT --behave-root BEHAVE_ROOT -o OUT.json
      [--variant depth-aware] [--split test] [--max-items N] [--recon-items N] [--seed S]
      [--precision auto|float32|bfloat16]

Field metrics (:func:`chore_eval.model.field_metrics.evaluate_items`) use every item of the split with
points drawn as in training. Neural reconstruction runs on the first ``--recon-items`` items; its
human and object points are compared with the GT meshes of the BEHAVE root (moved into the item's
frame: view camera frame, then v ↦ scale·v + shift) by Chamfer distance (mean nearest-neighbour
distance both ways, summed; 10 000 GT surface samples), reported in cm (a) as predicted, in the
camera frame, and (b) after a similarity (Procrustes) alignment of the combined human + object points
estimated by iterated closest points, since reconstructed points have no correspondences. The
reconstruction runs in ``--precision`` (the predictor's rule, recorded in the JSON); field metrics in
float32.

With ``--behave-root``, ``rotation_init`` gives the error of the fitter's rotation initialisation on
every evaluated item: R0 = SO3(B̄ᵀ·A) (``chore_eval.model.rotation_field.rotation_from_field``) from the mean
predicted axes B̄ over the near-object points and the PCA axes A of the category's template (the
BEHAVE root's), against the item's GT rotation, as the angle to the nearest symmetric equivalent
(``chore_eval.metrics.symmetries``): per category the views, the symmetry used, the median and the
quartiles, in degrees.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from chore_eval.behave import BehaveRoot
from chore_eval.behave.groundtruth import load_view_ground_truth
from chore_eval.common.atomic import write_json_atomic
from chore_eval.geometry.pca import pca_axes
from chore_eval.geometry.procrustes import icp_similarity
from chore_eval.geometry.sampling import sample_surface
from chore_eval.metrics.surfaces import chamfer_distance, nearest_distances
from chore_eval.metrics.symmetries import category_symmetry, symmetric_rotation_error_deg
from chore_eval.model.checkpoint import CheckpointError, model_from_checkpoint
from chore_eval.model.config import PRECISIONS
from chore_eval.model.data import ItemError, ItemSet, find_items
from chore_eval.model.field_metrics import evaluate_items, mean_rotation_fields
from chore_eval.model.generator import neural_reconstruction
from chore_eval.model.items import load_item
from chore_eval.model.predictor import ChorePredictor
from chore_eval.model.rotation_field import rotation_from_field
from chore_eval.model.variants import DEPTH_AWARE, VARIANTS


def gt_surfaces(root: BehaveRoot, item_path: Path, item: dict, count: int, rng: np.random.Generator):
    """(human, object) GT surface samples (count, 3) each in the item's frame."""
    sequence, frame, kinect = item_path.parent.parent.name, item_path.parent.name, int(item_path.stem[1:])
    gt = load_view_ground_truth(root, sequence, frame, kinect, body="none", require_object=True)
    out = []
    for vertices, faces in ((gt.body_vertices, gt.body_faces), (gt.obj.vertices, gt.obj.faces)):
        v = vertices * float(item["scale"]) + np.asarray(item["shift"])
        out.append(sample_surface(v, faces, count, rng)[0])
    return out


def _describe(category: str) -> str:
    symmetry = category_symmetry(category)
    if symmetry.full:
        return "every rotation"
    if symmetry.axis is not None:
        return f"every turn about the template's {'xyz'[int(np.argmax(np.abs(symmetry.axis)))]} axis"
    return f"{len(symmetry.rotations) + 1} rotations" if symmetry.rotations else "none"


def rotation_init_errors(
    root: BehaveRoot, paths: list[Path], mean_fields: np.ndarray, rotation_target: str
) -> dict:
    """The rotation initialisation error of each item (module docstring), summarised per category."""
    axes: dict[str, np.ndarray] = {}
    errors: dict[str, list[float]] = {}
    for path, mean in zip(paths, mean_fields, strict=True):
        category = root.sequence(path.parent.parent.name).object
        if category not in axes:
            axes[category] = pca_axes(root.template(category).vertices)
        if not np.all(np.isfinite(mean)):
            continue  # no near-object point drawn for this view
        R0 = rotation_from_field(mean, axes[category], target=rotation_target)
        R_gt = load_item(path)["object_rotation"]
        errors.setdefault(category, []).append(
            symmetric_rotation_error_deg(R0, R_gt, category_symmetry(category))
        )
    summary = {}
    for category, values in sorted(errors.items()):
        q1, median, q3 = np.percentile(values, [25, 50, 75])
        summary[category] = {"views": len(values), "symmetry": _describe(category),
                             "median_deg": float(median), "q1_deg": float(q1), "q3_deg": float(q3)}
    every = [v for values in errors.values() for v in values]
    return {"target": rotation_target, "per_category": summary,
            "median_deg": float(np.median(every)) if every else float("nan"), "views": len(every)}


def evaluate_checkpoint(
    checkpoint: Path,
    prep_root: Path,
    behave_root: Path | None,
    variant: str = DEPTH_AWARE,
    split: str = "test",
    max_items: int | None = None,
    recon_items: int = 4,
    seed: int = 0,
    precision: str = "auto",
) -> dict:
    model, config = model_from_checkpoint(checkpoint, "cpu")
    paths = find_items(prep_root, variant, split)[:max_items]
    if not paths:
        raise ItemError(f"{prep_root}: no {variant} items in split {split!r}")
    items = ItemSet(paths, config, seed=seed)
    result: dict = {
        "checkpoint": str(checkpoint),
        "items": len(paths),
        "split": split,
        "fields": evaluate_items(model, items, list(range(len(paths))), config),
    }
    f = result["fields"]
    f["udf_l1_ratio_human"] = f["udf_l1_human_constant"] / max(f["udf_l1_human"], 1e-12)
    f["udf_l1_ratio_object"] = f["udf_l1_object_constant"] / max(f["udf_l1_object"], 1e-12)
    if behave_root is None:
        return result
    root = BehaveRoot(behave_root)
    fields = mean_rotation_fields(model, items, list(range(len(paths))), config)
    result["rotation_init"] = rotation_init_errors(root, paths, fields, config.train.rotation_target)
    predictor = ChorePredictor(model, config, precision=precision)
    result["precision"] = predictor.precision.to_dict()
    rng = np.random.default_rng(seed)
    rows = []
    for path in paths[: max(recon_items, 0)]:
        item = load_item(path)
        view = predictor.encode(item["image"], item["K"], item["crop"])
        rec = neural_reconstruction(predictor, view, rng)
        gt_h, gt_o = gt_surfaces(root, path, item, 10000, rng)
        row = {
            "item": str(path.relative_to(prep_root)),
            "human_points": len(rec.human_points),
            "object_points": len(rec.object_points),
        }
        if len(rec.human_points) and len(rec.object_points):
            row["chamfer_human_cm"] = 100 * chamfer_distance(rec.human_points, gt_h)
            row["chamfer_object_cm"] = 100 * chamfer_distance(rec.object_points, gt_o)
            combined = np.concatenate([rec.human_points, rec.object_points])
            transform = icp_similarity(combined, np.concatenate([gt_h, gt_o]))
            row["chamfer_human_aligned_cm"] = 100 * chamfer_distance(transform(rec.human_points), gt_h)
            row["chamfer_object_aligned_cm"] = 100 * chamfer_distance(transform(rec.object_points), gt_o)
            row["human_accuracy_cm"] = 100 * float(nearest_distances(rec.human_points, gt_h).mean())
        rows.append(row)
    result["reconstruction"] = rows
    keys = [k for k in rows[0] if k.endswith("_cm")] if rows else []
    result["reconstruction_mean"] = {k: float(np.mean([r[k] for r in rows if k in r])) for k in keys}
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m chore_eval.model.heldout",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("checkpoint", type=Path, help="a chore-train checkpoint (.pt)")
    parser.add_argument("prep_root", type=Path, help="the chore-prep folder the run trained on")
    parser.add_argument("--behave-root", type=Path, help="BEHAVE root with the GT fits (for Chamfer)")
    parser.add_argument("-o", "--output", type=Path, help="write the results as JSON here")
    parser.add_argument("--variant", default=DEPTH_AWARE, choices=VARIANTS,
                        help=f"prep variant (default {DEPTH_AWARE})")
    parser.add_argument("--split", default="test", help="split to evaluate (default test)")
    parser.add_argument("--max-items", type=int, help="evaluate at most this many items")
    parser.add_argument("--recon-items", type=int, default=4, help="items to reconstruct (default 4)")
    parser.add_argument("--seed", type=int, default=0, help="seed for draws and reconstruction (default 0)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument(
        "--precision",
        default="auto",
        choices=list(PRECISIONS),
        help="arithmetic of the reconstruction (auto: bfloat16 where the CPU/GPU has it natively)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        result = evaluate_checkpoint(
            args.checkpoint,
            args.prep_root,
            args.behave_root,
            args.variant,
            args.split,
            args.max_items,
            args.recon_items,
            args.seed,
            args.precision,
        )
    except (CheckpointError, ItemError, ValueError) as exc:
        print(f"heldout: error: {exc}", file=sys.stderr)
        return 2
    print(
        json.dumps(
            {
                "fields": result["fields"],
                "rotation_init": result.get("rotation_init"),
                "reconstruction_mean": result.get("reconstruction_mean"),
            },
            indent=2,
        )
    )
    if args.output:
        write_json_atomic(args.output, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
