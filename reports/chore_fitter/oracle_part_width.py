"""How wide is a part boundary for the trained network? The measurement behind
``chore_eval.fitting.fields.ORACLE_PART_WIDTH``, the τ of the oracle's part logits −d_k/τ.

On TRAIN items of the depth-aware prep (one Kinect-1 view per category, the first train sequence of
each; the network was fitted to exactly these points), the reference network's part probabilities q(p)
are read at the items' own query points within ``--band`` of the GT body (``udf_human`` target), and
d_k(p), the exact distance to part k's piece of the GT body surface (``PartDistances`` on the GT mesh
moved into the item's frame, v ↦ scale·v + shift), is computed. τ is the value whose softmax(−d/τ) is
nearest to q in cross-entropy, mean_p Σ_k q_k(p)·(−log softmax(−d(p)/τ)_k), minimised over log τ. The
primary band is the fitter's UDF clamp (10 cm, where the body terms act from the 6–8 cm start); 2 cm
(the held-out part accuracy's radius) is given beside it. Also printed: the network's part accuracy
against the items' labels (nearest vertex) and the oracle's agreement with those labels.

Writes ``oracle_part_width.md`` and ``.json`` beside this script (or in ``--out``).

  python reports/chore_fitter/oracle_part_width.py BEHAVE_ROOT PREP_ROOT [--checkpoint CKPT]
      [--band 0.1] [--items-per-category 1] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import minimize_scalar
from tqdm import tqdm

from chore_eval.behave import BehaveRoot
from chore_eval.behave.groundtruth import load_view_ground_truth
from chore_eval.common.atomic import write_text_atomic
from chore_eval.common.machine import machine_line
from chore_eval.fitting.fields import PartDistances
from chore_eval.model import reference
from chore_eval.model.data import find_items
from chore_eval.model.items import load_item
from chore_eval.model.predictor import ChorePredictor

SECONDARY_BAND = 0.02


def item_samples(root: BehaveRoot, predictor: ChorePredictor, path: Path, band: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(network log-probabilities (N, P), part distances (N, P), labels (N,), udf (N,)) at the item's
    query points within ``band`` of the body."""
    item = load_item(path)
    sequence, frame, kinect = path.parent.parent.name, path.parent.name, int(path.stem[1:])
    gt = load_view_ground_truth(root, sequence, frame, kinect, body="required")
    vertices = gt.body_vertices * float(item["scale"]) + np.asarray(item["shift"])
    near = item["udf_human"] < band
    points = item["points"][near]
    encoded = predictor.encode(item["image"], item["K"], item["crop"])
    with torch.no_grad():
        logits = predictor.query(encoded, points, heads=("parts",)).part_logits.float()
        distances = PartDistances(vertices, gt.body_faces, gt.body_model.part_labels)(
            torch.as_tensor(points, dtype=torch.float64))
    return (torch.log_softmax(logits, dim=1).numpy().astype(np.float64), distances.numpy(),
            item["parts"][near].astype(np.int64), item["udf_human"][near])


def cross_entropy(tau: float, log_q: np.ndarray, distances: np.ndarray) -> float:
    """mean_p Σ_k q_k·(−log softmax(−d/τ)_k) (absent parts, d = inf, carry no mass in q's sum)."""
    z = -distances / tau
    z = z - z.max(axis=1, keepdims=True)
    log_model = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
    q = np.exp(log_q)
    return float(-(q * np.where(np.isfinite(log_model), log_model, 0.0)).sum(axis=1).mean())


def best_width(log_q: np.ndarray, distances: np.ndarray) -> tuple[float, float]:
    """(τ in metres, its cross-entropy), τ searched in [1 mm, 1 m] on a log scale."""
    result = minimize_scalar(lambda s: cross_entropy(float(np.exp(s)), log_q, distances),
                             bounds=(np.log(1e-3), np.log(1.0)), method="bounded", options={"xatol": 1e-4})
    return float(np.exp(result.x)), float(result.fun)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, help="BEHAVE-format root the prep was made from (the GT meshes)")
    parser.add_argument("prep", type=Path, help="chore-prep root (items of the depth-aware variant)")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="network (default: the committed depth-aware reference checkpoint)")
    parser.add_argument("--band", type=float, default=0.1, help="points within this distance of the body "
                        "(metres; default 0.1, the fitter's UDF clamp)")
    parser.add_argument("--items-per-category", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args()
    torch.set_num_threads(1)
    root = BehaveRoot(args.root)
    checkpoint = args.checkpoint or reference.reference_checkpoint("depth-aware")
    predictor = ChorePredictor.from_checkpoint(checkpoint, device="cpu", precision="float32")
    chosen: list[Path] = []
    counts: dict[str, int] = {}
    for path in find_items(args.prep, "depth-aware", "train"):
        category = root.sequence(path.parent.parent.name).object
        if path.stem == "k1" and counts.get(category, 0) < args.items_per_category:
            counts[category] = counts.get(category, 0) + 1
            chosen.append(path)
    samples = [item_samples(root, predictor, path, args.band) for path in tqdm(chosen, desc="train items")]
    log_q, distances, labels, udf = (np.concatenate(a) for a in zip(*samples, strict=True))
    item_of = np.concatenate([np.full(len(s[3]), i) for i, s in enumerate(samples)])
    rows = {}
    for band in (args.band, SECONDARY_BAND):
        keep = udf < band
        tau, ce = best_width(log_q[keep], distances[keep])
        per_item = [best_width(log_q[keep & (item_of == i)], distances[keep & (item_of == i)])[0]
                    for i in range(len(samples))]
        rows[f"{band:g}"] = {
            "points": int(keep.sum()), "tau_m": tau, "cross_entropy": ce,
            "tau_per_item_m": per_item,
            "tau_item_quartiles_m": np.percentile(per_item, [25, 50, 75]).tolist(),
            "network_accuracy": float((log_q[keep].argmax(1) == labels[keep]).mean()),
            "oracle_accuracy": float((distances[keep].argmin(1) == labels[keep]).mean()),
            "network_mean_max_probability": float(np.exp(log_q[keep].max(1)).mean()),
        }
    result = {"checkpoint": str(checkpoint), "items": [str(p.relative_to(args.prep)) for p in chosen],
              "primary_band_m": args.band, "bands": rows, "machine": machine_line()}
    command = (f"python reports/chore_fitter/oracle_part_width.py {args.root} {args.prep} "
               f"--band {args.band:g} --items-per-category {args.items_per_category}")
    lines = ["# The width of a part boundary for the reference network (τ of the oracle's part logits)", "",
             f"Made by `{command}` ({machine_line()}).", "",
             f"{len(chosen)} train items (Kinect 1, {args.items_per_category} per category), the items' own "
             "query points within the band of the GT body; τ minimises the cross-entropy from the "
             "network's part probabilities to softmax(−d/τ), d_k the exact distance to part k's piece of "
             "the GT body surface.", "",
             "| band (m) | points | τ (cm) | τ per item: quartiles (cm) | cross-entropy | network accuracy | "
             "oracle accuracy | network mean max probability |", "|---|---|---|---|---|---|---|---|"]
    for band, r in rows.items():
        q1, q2, q3 = (100 * v for v in r["tau_item_quartiles_m"])
        lines.append(f"| {band} | {r['points']} | {100 * r['tau_m']:.2f} | {q1:.2f} / {q2:.2f} / {q3:.2f} | "
                     f"{r['cross_entropy']:.3f} | "
                     f"{r['network_accuracy']:.3f} | {r['oracle_accuracy']:.3f} | "
                     f"{r['network_mean_max_probability']:.3f} |")
    lines += ["", f"Primary band {args.band:g} m (the fitter's UDF clamp): "
              f"τ = {100 * rows[f'{args.band:g}']['tau_m']:.2f} cm."]
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "oracle_part_width.json", json.dumps(result, indent=1) + "\n")
    write_text_atomic(args.out / "oracle_part_width.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
