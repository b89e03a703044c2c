"""Evidence for the held-out ablation's verdicts: what each row changed in the fit, view by view.

Reads an ablation output folder (``chore-eval --ablation BEHAVE_ROOT -o ABLATION``): ``scores/<row>/
frames.csv`` and the CHORE rows' ``pred/<row>/*/*/k<view>.chore.json`` records, with the GT of
``BEHAVE_ROOT``, and writes into ``OUT``:

- ``evidence.csv`` / ``evidence.md``: per CHORE row b–f against row g, paired on the views both scored,
  the mean difference and its 95 % sequence-bootstrap interval (``chore_eval.evaluation.bootstrap``) of
  the combined-alignment SMPL and object Chamfer (the table's metrics), the body-only-aligned SMPL
  Chamfer (``chamfer_human_body``: what the body fit itself did), the per-view standard deviation of
  the object Chamfer difference (how much a row moves single views, whatever its mean), and the fit's
  object rotation error, object-centre error, its depth part (along the camera's z axis, absolute), the
  object centre relative to the body's (what a Procrustes on both meshes keeps) and the body-centroid
  error, unaligned in the real camera frame; and the share of views whose fitted body is g's to within
  1 mm (max vertex distance);
- ``diagnostics_<row>.csv``: the per-view diagnostics
  (``reports/chore_fitter/comparison/targets.py``'s, the one implementation of them).

  python reports/ablation-heldout/evidence.py ABLATION BEHAVE_ROOT -o OUT [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from chore_eval.behave import BehaveRoot
from chore_eval.behave.readers import read_mesh
from chore_eval.common.atomic import write_text_atomic
from chore_eval.common.rng import keyed_rng
from chore_eval.evaluation.bootstrap import (
    FRAME_KEY,
    cluster_bootstrap_mean,
    paired_bootstrap,
    paired_differences,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "chore_fitter" / "comparison"))
from targets import diagnostics  # noqa: E402  (a report script beside this one, not a package)

REFERENCE = "g_full"
ROWS = ("b_weak_perspective", "c_direct_perspective", "d_no_rotation_init", "e_no_translation_init",
        "f_no_contact")
#: frames.csv metrics (metres), compared in cm.
SCORE_METRICS = {"chamfer_human": "SMPL Chamfer, combined alignment",
                 "chamfer_object": "object Chamfer, combined alignment",
                 "chamfer_human_body": "SMPL Chamfer, body-only alignment"}
#: diagnostics columns (cm or degrees), unaligned, real camera frame.
FIT_METRICS = {"rotation_fit_deg": "object rotation error (°)",
               "centre_fit_cm": "object-centre error (cm)",
               "centre_fit_abs_depth_cm": "object-centre depth error, absolute (cm)",
               "relative_centre_fit_cm": "object centre relative to the body's (cm)",
               "body_centroid_error_cm": "body-centroid error (cm)"}
SAME_BODY_M = 1e-3


def frames_csv(ablation: Path, row: str) -> pd.DataFrame:
    return pd.read_csv(ablation / "scores" / row / "frames.csv", dtype={"sequence": str, "frame": str})


def same_body_share(ablation: Path, row: str, views: pd.DataFrame) -> float:
    """Share of ``views`` (sequence, frame, kinect) whose fitted body in ``row`` is g's to within 1 mm."""
    same = []
    for seq, frame, kinect in views[list(FRAME_KEY)].itertuples(index=False):
        name = Path(seq) / frame / f"k{kinect}.person.ply"
        a, _ = read_mesh(ablation / "pred" / row / name)
        b, _ = read_mesh(ablation / "pred" / REFERENCE / name)
        same.append(a.shape == b.shape and float(np.abs(a - b).max()) < SAME_BODY_M)
    return float(np.mean(same)) if same else np.nan


def per_view_spread(frames: pd.DataFrame, reference: pd.DataFrame, metric: str) -> float:
    """Standard deviation (cm, ddof 1) over the views both scored of ``metric`` (metres) minus the
    reference's: how far a row moves single views, beside the mean its interval is about."""
    return float(100.0 * paired_differences(frames, reference, metric)["difference"].std(ddof=1))


def diagnostic_interval(diag: pd.DataFrame, reference: pd.DataFrame, column: str, seed: int,
                        key: str) -> tuple[float, float, float, int]:
    """Mean of ``column`` in ``diag`` minus ``reference`` over their common views, its interval, views."""
    joined = diag.merge(reference, on=list(FRAME_KEY), suffixes=("", "_g"))
    joined = joined[np.isfinite(joined[column]) & np.isfinite(joined[f"{column}_g"])]
    interval = cluster_bootstrap_mean((joined[column] - joined[f"{column}_g"]).to_numpy(),
                                      joined["sequence"].to_numpy(), keyed_rng(seed, key))
    return interval.estimate, interval.low, interval.high, interval.frames


def evidence(ablation: Path, root: BehaveRoot, out: Path, seed: int) -> pd.DataFrame:
    """The table of the module docstring; writes the per-row diagnostics on the way."""
    reference_frames = frames_csv(ablation, REFERENCE)
    diags = {}
    for row in (*ROWS, REFERENCE):
        if (ablation / "pred" / row).is_dir():
            diags[row] = diagnostics(ablation / "pred" / row, root).astype({"sequence": str, "frame": str})
            diags[row]["centre_fit_abs_depth_cm"] = diags[row]["centre_fit_depth_cm"].abs()
            diags[row].to_csv(out / f"diagnostics_{row}.csv", index=False, float_format="%.5g")
    rows = []
    for row in ROWS:
        if row not in diags or not (ablation / "scores" / row / "frames.csv").is_file():
            continue
        frames = frames_csv(ablation, row)
        scored = frames[frames["status"] == "scored"].merge(
            reference_frames[reference_frames["status"] == "scored"][list(FRAME_KEY)], on=list(FRAME_KEY))
        record = {"row": row, "views": len(scored), "same_body_as_g": same_body_share(ablation, row, scored)}
        for metric in SCORE_METRICS:
            i = paired_bootstrap(frames, reference_frames, metric, seed, f"{row}/{metric}", scale=100.0)
            record.update({f"{metric}": i.estimate, f"{metric}_low": i.low, f"{metric}_high": i.high})
        record["chamfer_object_view_sd"] = per_view_spread(frames, reference_frames, "chamfer_object")
        for column in FIT_METRICS:
            estimate, low, high, _ = diagnostic_interval(diags[row], diags[REFERENCE], column, seed,
                                                         f"{row}/{column}")
            record.update({column: estimate, f"{column}_low": low, f"{column}_high": high})
        rows.append(record)
    return pd.DataFrame(rows)


def markdown(table: pd.DataFrame) -> str:
    names = {**SCORE_METRICS, **FIT_METRICS}
    header = ["| row − g | views | body = g's | " + " | ".join(names.values())
              + " | object Chamfer, per-view SD |",
              "| --- | ---: | ---: | " + " | ".join("---:" for _ in names) + " | ---: |"]
    lines = []
    for r in table.to_dict("records"):
        cells = [f"{r[c]:+.2f} [{r[c + '_low']:+.2f}, {r[c + '_high']:+.2f}]" for c in names]
        lines.append(f"| {r['row']} | {r['views']} | {100 * r['same_body_as_g']:.0f} % | " + " | ".join(cells)
                     + f" | {r['chamfer_object_view_sd']:.2f} |")
    return ("Paired on the views both rows scored: mean of (row − g) with its 95 % interval, resampling "
            "whole sequences (10 000 resamples). Chamfer in cm; the fit diagnostics are unaligned, in the "
            "real camera frame.\n\n" + "\n".join(header + lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("ablation", type=Path, help="the ablation's output (-o of chore-eval --ablation)")
    parser.add_argument("behave_root", type=Path, help="the BEHAVE root it ran on")
    parser.add_argument("-o", "--out", type=Path, required=True, help="folder for evidence.md/.csv")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    table = evidence(args.ablation, BehaveRoot(args.behave_root), args.out, args.seed)
    table.to_csv(args.out / "evidence.csv", index=False, float_format="%.5g")
    write_text_atomic(args.out / "evidence.md", markdown(table))
    print(markdown(table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
