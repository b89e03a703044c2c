"""CHORE's object-centre error split into depth (along the camera ray through the GT centre) and lateral
parts, at the start and after the fit (real camera frame, cm; medians of the absolute values).

  python reports/chore_fitter/comparison/heldout/depth_split.py PRED BEHAVE_ROOT [--kinect 1]

PRED is a ``chore-eval run --method chore`` folder (its ``k<view>.chore.json`` records); the object
centres are mapped back as the fit's own output is (``targets.object_centre``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from targets import object_centre  # noqa: E402

from chore_eval.behave import BehaveRoot  # noqa: E402
from chore_eval.behave.groundtruth import load_view_ground_truth  # noqa: E402


def split_error(centre: np.ndarray, gt_centre: np.ndarray) -> tuple[float, float]:
    """(depth, lateral) parts of ``centre − gt_centre`` (3,), metres; depth > 0: too far."""
    ray = gt_centre / np.linalg.norm(gt_centre)
    error = centre - gt_centre
    depth = float(error @ ray)
    return depth, float(np.linalg.norm(error - depth * ray))


def view_rows(pred: Path, root: BehaveRoot, kinect: int) -> pd.DataFrame:
    rows = []
    for path in sorted(pred.glob(f"*/*/k{kinect}.chore.json")):
        record = json.loads(path.read_text())
        if "object" not in record or "object" not in record["init"]:
            continue
        view = record["view"]
        gt = load_view_ground_truth(root, view["sequence"], view["frame"], kinect, body="none")
        if gt.obj is None:
            continue
        row = {"sequence": view["sequence"], "frame": view["frame"]}
        for tag, pose in (("start", record["init"]["object"]), ("fit", record["object"])):
            depth, lateral = split_error(object_centre(record, pose), gt.obj.vertices.mean(axis=0))
            row |= {f"{tag}_depth_cm": 100 * depth, f"{tag}_lateral_cm": 100 * lateral}
        rows.append(row)
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pred", type=Path, help="CHORE's prediction folder (with k<view>.chore.json)")
    parser.add_argument("behave_root", type=Path, help="the dataset the predictions were made on")
    parser.add_argument("--kinect", type=int, default=1, help="view (default 1)")
    args = parser.parse_args(argv)
    rows = view_rows(args.pred, BehaveRoot(args.behave_root), args.kinect)
    print(f"{len(rows)} views; medians of |error| (cm):")
    print(rows.drop(columns=["sequence", "frame"]).abs().median().round(2).to_string())
    return 0


if __name__ == "__main__":
    sys.exit(main())
