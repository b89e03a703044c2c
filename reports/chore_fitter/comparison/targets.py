"""Issue 15's targets "with the trained network", from the score folders of one comparison, with the
diagnostics that say what limits CHORE's numbers.

Reads ``SCORES/<method>/frames.csv`` (``chore-eval score``, ``chore-paper`` protocol) for ``chore``,
``phosa``, ``mocap`` and ``naive``, CHORE's ``k<view>.chore.json`` records under ``PRED`` and the GT of
``BEHAVE_ROOT``, and writes into ``OUT``:

- ``targets.md`` / ``targets.csv``: the object-Chamfer ratio CHORE / PHOSA-style (combined alignment),
  the SMPL-Chamfer ratio CHORE / PHOSA-style (combined alignment; the paper's 0.46×) and the SMPL-Chamfer
  change CHORE vs the mocap input (``chamfer_human_body``: aligned on the body alone, as the paper's
  Table 2), overall and per category, each with a 95 % percentile interval from a
  bootstrap over whole sequences (paired: the same views for both methods), beside the targets (≤ 0.8×,
  ≤ −10 %) and the paper (0.40×, 0.46×: 10.66 / 26.62 cm object, 5.58 / 12.17 cm SMPL);
- ``diagnostics.csv`` (one row per CHORE view) and a per-category table in ``targets.md``: the object's
  rotation error (to the nearest symmetric equivalent, :mod:`chore_eval.metrics.symmetries`) and
  centre error at the initialisation and after the fit, unaligned, in the real camera frame; the zoom
  ratio; the body centroid error (and its depth part); the object centre's error relative to the body's
  (the place a Procrustes on both meshes keeps) at the start and after the fit; the fit's seconds per
  stage.

  python reports/chore_fitter/comparison/targets.py SCORES PRED BEHAVE_ROOT -o OUT [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from chore_eval.behave import BehaveRoot
from chore_eval.behave.groundtruth import load_view_ground_truth
from chore_eval.behave.readers import read_mesh
from chore_eval.common.atomic import write_text_atomic
from chore_eval.common.rng import keyed_rng
from chore_eval.fitting.fit_frame import fit_camera, map_points_back
from chore_eval.metrics.symmetries import category_symmetry, symmetric_rotation_error_deg

RESAMPLES = 10_000
#: Issue 15's targets and the paper's ratios (Table 1 object, CHORE / PHOSA; Table 2 SMPL vs FrankMocap).
OBJECT_RATIO_TARGET, SMPL_CHANGE_TARGET = 0.8, -0.10
PAPER = {"object_ratio": 10.66 / 26.62, "smpl_ratio": 5.58 / 12.17, "smpl_change_table2": 5.27 / 6.12 - 1}


def scored(score_dir: Path, metric: str) -> pd.DataFrame:
    """sequence, category, value of ``metric`` for the scored views of one ``frames.csv``."""
    frames = pd.read_csv(score_dir / "frames.csv", dtype={"sequence": str, "frame": str})
    frames = frames[(frames["status"] == "scored") & np.isfinite(frames[metric].astype(float))]
    return frames[["sequence", "frame", "kinect", "category", metric]].rename(columns={metric: "value"})


def paired(a: pd.DataFrame, b: pd.DataFrame) -> pd.DataFrame:
    """Views scored by both: sequence, frame, kinect, category, a, b."""
    return a.merge(b.drop(columns="category"), on=["sequence", "frame", "kinect"], suffixes=("_a", "_b"),
                   validate="one_to_one").rename(columns={"value_a": "a", "value_b": "b"})


def ratio_interval(pairs: pd.DataFrame, rng: np.random.Generator) -> tuple[float, float, float]:
    """sum(a)/sum(b) (the ratio of the means) and its 95 % percentile interval, resampling sequences
    (a ratio of means is not a mean, so :func:`chore_eval.evaluation.bootstrap.cluster_bootstrap_mean`
    does not apply; the resampling is the same)."""
    _, index = np.unique(pairs["sequence"].to_numpy(), return_inverse=True)
    sums_a = np.bincount(index, weights=pairs["a"].to_numpy())
    sums_b = np.bincount(index, weights=pairs["b"].to_numpy())
    estimate = float(sums_a.sum() / sums_b.sum())
    if len(sums_a) < 2:
        return estimate, np.nan, np.nan
    draws = rng.integers(0, len(sums_a), size=(RESAMPLES, len(sums_a)))
    ratios = sums_a[draws].sum(axis=1) / sums_b[draws].sum(axis=1)
    low, high = np.quantile(ratios, [0.025, 0.975])
    return estimate, float(low), float(high)


def comparison_rows(pairs: pd.DataFrame, name: str, seed: int) -> list[dict]:
    """One row overall and one per category: frames, mean ± standard error of a and b (cm), a/b with
    its interval."""
    rows = []
    groups = [("all", pairs)] + sorted(pairs.groupby("category"), key=lambda g: g[0])
    for category, group in groups:
        ratio, low, high = ratio_interval(group, keyed_rng(seed, name, category))
        n = len(group)
        rows.append({"comparison": name, "category": category, "frames": n,
                     "a_cm": 100 * group["a"].mean(), "a_se_cm": 100 * group["a"].std(ddof=1) / np.sqrt(n)
                     if n > 1 else np.nan,
                     "b_cm": 100 * group["b"].mean(), "b_se_cm": 100 * group["b"].std(ddof=1) / np.sqrt(n)
                     if n > 1 else np.nan,
                     "ratio": ratio, "ratio_low": low, "ratio_high": high})
    return rows


def object_centre(record: dict, pose: dict) -> np.ndarray:
    """(3,) real-camera centre of one of a ``k<view>.chore.json`` record's object poses (``init.object``
    or ``object``: s·(R·v + t) on the template centred on its vertex mean, fit frame), mapped back as the
    fitter maps its output (:func:`chore_eval.fitting.fit_frame.map_points_back`), metres."""
    c = record["camera"]
    camera = fit_camera(np.asarray(c["K"]), np.asarray(c["crop"]), c["base_side"], c["variant"], c["z0"])
    centre = float(pose["s"]) * np.asarray(pose["t"], dtype=np.float64)
    return map_points_back(camera, centre[None], np.asarray(record["t_fix"], dtype=np.float64))[0]


def diagnostics(pred: Path, root: BehaveRoot) -> pd.DataFrame:
    """One row per ``k<view>.chore.json`` under ``pred`` (see the module docstring)."""
    rows = []
    for path in sorted(pred.glob("*/*/k*.chore.json")):
        record = json.loads(path.read_text())
        view = record["view"]
        gt = load_view_ground_truth(root, view["sequence"], view["frame"], int(view["kinect"]), body="none")
        row = {"sequence": view["sequence"], "frame": view["frame"], "kinect": view["kinect"],
               "category": gt.category, "zoom_ratio": record["camera"].get("ratio"),
               "height_ratio": record["human"]["height_ratio"], "seconds": record["seconds"],
               **{f"seconds_{k}": v for k, v in record["timings"].items()}}
        body, _ = read_mesh(path.with_name(path.name.replace(".chore.json", ".person.ply")))
        body_error = body.mean(0) - gt.body_vertices.mean(0)
        row["body_centroid_error_cm"] = 100 * float(np.linalg.norm(body_error))
        row["body_centroid_depth_cm"] = 100 * float(body_error[2])
        if gt.obj is not None and "object" in record and "object" in record["init"]:
            symmetry = category_symmetry(gt.category)
            start, final = record["init"]["object"], record["object"]
            for tag, pose in (("init", start), ("fit", final)):
                row[f"rotation_{tag}_deg"] = symmetric_rotation_error_deg(np.asarray(pose["R"]),
                                                                          gt.obj.rotation, symmetry)
                error = object_centre(record, pose) - gt.obj.translation
                row[f"centre_{tag}_cm"] = 100 * float(np.linalg.norm(error))
            row["centre_fit_depth_cm"] = 100 * float(object_centre(record, final)[2] - gt.obj.translation[2])
            # The object's place relative to the body (what a Procrustes on both meshes keeps).
            for tag, pose in (("init", start), ("fit", final)):
                offset = object_centre(record, pose) - gt.obj.translation - body_error
                row[f"relative_centre_{tag}_cm"] = 100 * float(np.linalg.norm(offset))
            row["scale_fit"] = float(final["s"])
            contacts = final.get("contacts") or {}
            row["contact_pairs"] = contacts.get("pairs", np.nan) if isinstance(contacts, dict) else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


def fmt(value: float, digits: int = 2) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def verdict(estimate: float, high: float, target: float) -> str:
    if high <= target:
        return "met"
    return "met (point estimate only)" if estimate <= target else "missed"


def markdown(table: pd.DataFrame, diag: pd.DataFrame, command: str) -> str:
    obj = table[table["comparison"] == "object"].set_index("category")
    smpl = table[table["comparison"] == "smpl_body"].set_index("category")
    o, s = obj.loc["all"], smpl.loc["all"]
    h = table[(table["comparison"] == "smpl_combined") & (table["category"] == "all")].iloc[0]
    lines = [
        "# Issue 15 targets with the trained network (held-out synthetic test split)", "",
        f"Made by `{command}`. Intervals: 95 % percentile bootstrap over sequences ({RESAMPLES} "
        "resamples, paired views); ± is one standard error of the mean.", "",
        "| target | here | 95 % interval | frames | target | paper | verdict |",
        "| --- | ---: | --- | ---: | ---: | ---: | --- |",
        f"| object Chamfer CHORE / PHOSA-style (combined alignment) | {o.ratio:.2f}× | "
        f"{o.ratio_low:.2f}–{o.ratio_high:.2f} | {o.frames} | ≤ {OBJECT_RATIO_TARGET}× | "
        f"{PAPER['object_ratio']:.2f}× | {verdict(o.ratio, o.ratio_high, OBJECT_RATIO_TARGET)} |",
        f"| SMPL Chamfer CHORE vs mocap input (body-only alignment) | {100 * (s.ratio - 1):+.1f} % | "
        f"{100 * (s.ratio_low - 1):+.1f} to {100 * (s.ratio_high - 1):+.1f} % | {s.frames} | "
        f"≤ {100 * SMPL_CHANGE_TARGET:.0f} % | {100 * PAPER['smpl_change_table2']:+.1f} % (Table 2) | "
        f"{verdict(s.ratio - 1, s.ratio_high - 1, SMPL_CHANGE_TARGET)} |",
        "| (the paper's other ratio) SMPL Chamfer CHORE / PHOSA-style (combined alignment) | "
        f"{h.ratio:.2f}× | "
        f"{h.ratio_low:.2f}–{h.ratio_high:.2f} | {h.frames} | – | {PAPER['smpl_ratio']:.2f}× | – |",
        "",
        f"Object Chamfer: CHORE {o.a_cm:.2f} ± {o.a_se_cm:.2f} cm, PHOSA-style {o.b_cm:.2f} ± "
        f"{o.b_se_cm:.2f} cm (paper: 10.66 / 26.62). SMPL Chamfer (body-only): CHORE {s.a_cm:.2f} ± "
        f"{s.a_se_cm:.2f} cm, mocap input {s.b_cm:.2f} ± {s.b_se_cm:.2f} cm (paper Table 2: 5.27 / 6.12).",
        "",
        "## Per category", "",
        "Object columns: combined alignment; SMPL columns: body-only alignment. Rotation and centre "
        "errors are CHORE's, unaligned, real camera frame; rotation to the nearest symmetric equivalent "
        "(balls: 0 by definition); medians over the category's views.", "",
        "| category | frames | CHORE obj (cm) | PHOSA obj (cm) | ratio | CHORE SMPL (cm) | mocap SMPL (cm) | "
        "change | rot. init (°) | rot. fit (°) | centre init (cm) | centre fit (cm) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    per = diag.groupby("category").median(numeric_only=True) if len(diag) else pd.DataFrame()
    for category in [c for c in obj.index if c != "all"] + ["all"]:
        a, b = obj.loc[category], smpl.loc[category] if category in smpl.index else None
        d = per.loc[category] if category in per.index else (diag.median(numeric_only=True)
                                                             if category == "all" else None)

        def cell(column: str, digits: int = 1, d=d) -> str:
            return fmt(d[column], digits) if d is not None and column in d else "–"

        lines.append(
            f"| {category} | {a.frames} | {a.a_cm:.2f} | {a.b_cm:.2f} | {a.ratio:.2f} | "
            f"{fmt(b.a_cm) if b is not None else '–'} | {fmt(b.b_cm) if b is not None else '–'} | "
            f"{fmt(100 * (b.ratio - 1), 1) + ' %' if b is not None else '–'} | "
            f"{cell('rotation_init_deg')} | {cell('rotation_fit_deg')} | {cell('centre_init_cm')} | "
            f"{cell('centre_fit_cm')} |")
    if len(diag):
        sec = diag["seconds"]
        lines += ["", "CHORE fit seconds per view (wall, from `k1.chore.json`): median "
                  f"{sec.median():.1f}, quartiles {sec.quantile(0.25):.1f}–{sec.quantile(0.75):.1f}, "
                  f"{len(sec)} views."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scores", type=Path, help="folder with one chore-paper score folder per method "
                        "(chore, phosa, mocap)")
    parser.add_argument("pred", type=Path, help="CHORE's prediction folder (with k<view>.chore.json)")
    parser.add_argument("behave_root", type=Path, help="the dataset the predictions were made on")
    parser.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")
    args = parser.parse_args(argv)
    root = BehaveRoot(args.behave_root)
    def pairs(metric: str, other: str) -> pd.DataFrame:
        return paired(scored(args.scores / "chore", metric), scored(args.scores / other, metric))

    table = pd.DataFrame(comparison_rows(pairs("chamfer_object", "phosa"), "object", args.seed)
                         + comparison_rows(pairs("chamfer_human_body", "mocap"), "smpl_body", args.seed)
                         + comparison_rows(pairs("chamfer_human", "phosa"), "smpl_combined", args.seed))
    diag = diagnostics(args.pred, root)
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "targets.csv", table.to_csv(index=False, float_format="%.5g"))
    write_text_atomic(args.out / "diagnostics.csv", diag.to_csv(index=False, float_format="%.5g"))
    command = "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    write_text_atomic(args.out / "targets.md", markdown(table, diag, command))
    print((args.out / "targets.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
