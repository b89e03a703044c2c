"""Score folders and comparison reports: CSV tables, a markdown report in the paper's layout, PNG plots.

A score folder (written by ``chore-eval score``) holds::

    frames.csv       one row per selected frame: status, message, visibility, every metric (SI units:
                     metres, degrees, pixels, fractions)
    summary.csv      per metric: mean, std, median, frames, in display units (the ``unit`` column)
    categories.csv   per object category: frames, mean and std of the SMPL and object Chamfer (display unit)
    score.json       the configuration, protocol, unit, counts and object-pose recalls (and the prediction
                     views without ground truth, ``unmatched_predictions``)
    report.md        the tables in markdown, linking cdf.png and categories.png
    provenance.json  command, configuration, toolkit version, seeds

``chore-eval report`` reads several such folders and writes the same kinds of files for the comparison,
plus ``gallery/<method>/{best,median,worst}.jpg`` (:mod:`chore_eval.evaluation.gallery`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from chore_eval.common.atomic import write_json_atomic, write_text_atomic
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.common.provenance import write_provenance
from chore_eval.evaluation.gallery import write_galleries
from chore_eval.evaluation.plots import plot_category_bars, plot_error_cdf
from chore_eval.evaluation.scoring import FrameScore, ScoreConfig
from chore_eval.evaluation.tables import (
    category_table,
    counts,
    coverage,
    frames_frame,
    mean_std,
    recall_table,
    summary_table,
)
from chore_eval.metrics import Protocol, get_protocol
from chore_eval.render.colors import method_colors


class ScoreDirError(ValueError):
    """A folder is not a readable score folder."""


@dataclass
class ScoreRun:
    """One method's scores: its name, dataset, protocol (its display unit included), the per-frame table
    and score.json's record."""

    method: str
    dataset: str
    protocol: Protocol
    frames: pd.DataFrame
    meta: dict[str, Any]
    label: str = ""  # name shown in comparisons (method, or the folder name for ablations)

    @property
    def name(self) -> str:
        return self.label or self.method

    @property
    def unit(self) -> str:
        """The display unit of its distances (the protocol's: "cm" or "mm")."""
        return self.protocol.unit


def _csv_text(df: pd.DataFrame) -> str:
    return df.to_csv(index=False, float_format="%.9g", lineterminator="\n")


def write_score_dir(out_dir: str | Path, scores: list[FrameScore], config: ScoreConfig, dataset: str,
                    unmatched: list[str] | None = None,
                    low_overlap: dict[str, Any] | None = None) -> ScoreRun:
    """Write every file of a score folder for ``scores``, scored as ``config`` says (see the module
    docstring); returns the run.
    ``unmatched``: prediction views with no ground truth (listed in score.json and the report);
    ``low_overlap``: the run's fits that miss their object mask ({"threshold", "views": [{"sequence",
    "frame", "object_mask_iou", ...}]}, from the prediction folder's run.json), flagged in score.json
    and this folder's report."""
    out = Path(out_dir)
    df = frames_frame(score.to_row() for score in scores)
    protocol, record = config.protocol, config.to_json()
    run = ScoreRun(method=config.method, dataset=dataset, protocol=protocol, frames=df, meta={})
    run.meta = {"method": run.method, "dataset": dataset, "protocol": protocol.name, "unit": protocol.unit,
                "counts": counts(df), "object_pose_recall": _json_floats(recall_table(df)), "config": record}
    if unmatched:
        run.meta["unmatched_predictions"] = list(unmatched)
    if low_overlap is not None and low_overlap.get("views"):
        run.meta["low_overlap"] = low_overlap
    if protocol.coverage is not None:
        tracks = coverage(df, protocol.coverage)
        run.meta["coverage"] = {track: _json_floats(c) for track, c in tracks.items()}
    write_text_atomic(out / "frames.csv", _csv_text(df))
    write_text_atomic(out / "summary.csv", _csv_text(summary_table(df, protocol)))
    write_text_atomic(out / "categories.csv", _csv_text(category_table(df, protocol)))
    write_json_atomic(out / "score.json", run.meta)
    write_report(out, [run], title=f"{run.method} on {dataset} ({protocol.name} protocol)", fit_flags=True)
    write_provenance(out, record, {"sampling": protocol.seed})
    return run


def _json_floats(values: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in values.items()}


def load_score_dir(path: str | Path) -> ScoreRun:
    """Read a score folder written by :func:`write_score_dir`; :class:`ScoreDirError` names what is wrong."""
    path = Path(path)
    meta_path, frames_path = path / "score.json", path / "frames.csv"
    for required in (meta_path, frames_path):
        if not required.is_file():
            raise ScoreDirError(f"{path}: not a score folder (no {required.name}; run chore-eval score)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        frames = frames_frame(pd.read_csv(frames_path).to_dict("records"))
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise ScoreDirError(f"{path}: unreadable score folder ({exc})") from None
    for key in ("method", "protocol", "unit", "dataset"):
        if key not in meta:
            raise ScoreDirError(f"{meta_path}: no '{key}' entry")
    try:
        protocol = get_protocol(meta["protocol"], int(meta.get("config", {}).get("seed", 0)))
    except (TypeError, ValueError) as exc:
        raise ScoreDirError(f"{meta_path}: {exc}") from None
    if protocol.unit != meta["unit"]:
        raise ScoreDirError(f"{meta_path}: unit {meta['unit']!r}, but the {protocol.name} protocol's is "
                            f"{protocol.unit!r}")
    frames["message"] = [m if isinstance(m, str) else "" for m in frames["message"]]  # all-empty: float NaN
    return ScoreRun(meta["method"], meta["dataset"], protocol, frames, meta)


# ---- markdown -----------------------------------------------------------------------------------------

def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [_row(header), _row(["---"] * len(header)), *(_row(r) for r in rows)]


def _summary(run: ScoreRun) -> dict[str, tuple[float, float, str]]:
    table = summary_table(run.frames, run.protocol)
    return {r.metric: (r.mean, r.std, r.unit) for r in table.itertuples()}


def _human_only(run: ScoreRun) -> bool:
    scored = run.frames[run.frames["status"] == "scored"]
    return bool(len(scored)) and bool(scored["human_only"].astype(bool).all())


def _object_cell(run: ScoreRun, stats: dict[str, tuple[float, float, str]]) -> str:
    if _human_only(run):
        return "– (human only)"
    return mean_std(*stats["chamfer_object"][:2])


def paper_table(runs: list[ScoreRun]) -> list[str]:
    """Dataset | Method | SMPL | Object, Chamfer mean ± std (the paper's Table 1/2 layout)."""
    unit = runs[0].unit
    mixed = len({run.protocol.name for run in runs}) > 1
    rows = []
    for run in runs:
        stats = _summary(run)
        name = f"{run.name} ({run.protocol.name})" if mixed else run.name
        rows.append([run.dataset, name, mean_std(*stats["chamfer_human"][:2]), _object_cell(run, stats)])
    return _table(["Dataset", "Method", f"SMPL ({unit})", f"Object ({unit})"], rows)


def ablation_table(runs: list[ScoreRun]) -> list[str]:
    """Variant | SMPL | Object, Chamfer mean ± std, one row per score folder (the paper's ablation table)."""
    unit = runs[0].unit
    rows = []
    for run in runs:
        stats = _summary(run)
        rows.append([run.name, mean_std(*stats["chamfer_human"][:2]), _object_cell(run, stats)])
    return _table(["Variant", f"SMPL ({unit})", f"Object ({unit})"], rows)


def per_category_table(runs: list[ScoreRun]) -> list[str]:
    """Category | frames | SMPL and Object per method."""
    unit = runs[0].unit
    tables = {run.name: category_table(run.frames, run.protocol).set_index("category") for run in runs}
    categories = sorted({c for t in tables.values() for c in t.index})
    header = ["Category"]
    for run in runs:
        header += [f"{run.name} frames", f"{run.name} SMPL ({unit})", f"{run.name} Object ({unit})"]
    rows = []
    for category in categories:
        cells = [str(category)]
        for run in runs:
            table = tables[run.name]
            if category not in table.index:
                cells += ["0", "–", "–"]
                continue
            r = table.loc[category]
            obj = ("– (human only)" if _human_only(run)
                   else mean_std(r.chamfer_object_mean, r.chamfer_object_std))
            cells += [str(int(r.frames)), mean_std(r.chamfer_human_mean, r.chamfer_human_std), obj]
        rows.append(cells)
    return _table(header, rows)


def _metric_table(runs: list[ScoreRun], metrics: list[tuple[str, str, int]]) -> list[str]:
    header = ["Method"]
    stats = [_summary(run) for run in runs]
    for metric, label, _ in metrics:
        header.append(f"{label} ({stats[0][metric][2]})")
    rows = []
    for run, s in zip(runs, stats, strict=True):
        rows.append([run.name] + [mean_std(s[m][0], s[m][1], digits) for m, _, digits in metrics])
    return _table(header, rows)


def _recall_table(runs: list[ScoreRun]) -> list[str]:
    rows = []
    for run in runs:
        ar = recall_table(run.frames)
        rows.append([run.name, str(ar["frames"])] + [
            "–" if not np.isfinite(ar[k]) else f"{ar[k]:.3f}" for k in ("AR_MSSD", "AR_MSPD", "AR_RE", "AR")])
    return _table(["Method", "frames", "AR MSSD", "AR MSPD", "AR RE", "AR"], rows)


def _status_lines(run: ScoreRun, limit: int = 50) -> list[str]:
    c = counts(run.frames)
    cfg = run.meta.get("config", {})
    unknown = ("kept (--keep-unknown-visibility)" if cfg.get("keep_unknown_visibility")
               else "dropped, as CHORE does")
    human_track = (f", {c.get('human_track', 0)} below the visibility rule scored for the human track only"
                   if run.protocol.human_track else "")
    lines = [
        f"- **{run.name}**: {c['selected']} frames selected (split {cfg.get('split', '?')}, Kinect "
        f"{cfg.get('kinect', '?')}, visible/full object pixels ≥ {cfg.get('min_visibility', '?')}): "
        f"{c['scored']} scored ({c['human_only']} human-only){human_track}, {c['low_visibility']} below the "
        f"visibility threshold, {c.get('no_full_mask', 0)} without obj_rend_full ({unknown}), "
        f"{c['missing']} missing, {c['unreadable']} unreadable, {c['failed']} failed, "
        f"{c['gt_error']} with broken ground truth; visibility unknown (no full mask) for "
        f"{c['visibility_unknown']}."
    ]
    required = run.protocol.coverage
    if required is not None:
        for track, cov in coverage(run.frames, required).items():
            verdict = "complete" if cov["complete"] else "**incomplete** (the challenge would not score it)"
            lines.append(f"  - {track} track coverage: {cov['predicted']}/{cov['frames']} frames predicted "
                         f"({100 * cov['fraction']:.1f} %; the challenge needs ≥ {100 * required:.1f} "
                         f"%): {verdict}")
    unmatched = run.meta.get("unmatched_predictions") or []
    if unmatched:
        shown = ", ".join(f"`{u}`" for u in unmatched[:limit])
        more = f" and {len(unmatched) - limit} more (score.json)" if len(unmatched) > limit else ""
        lines.append(f"  - {len(unmatched)} predictions have no ground truth and are not scored: "
                     f"{shown}{more}")
    notes = run.frames.loc[run.frames["status"] == "scored", "message"].fillna("").astype(str)
    notes = notes[notes != ""]
    if len(notes):
        lines.append(f"  - {len(notes)} scored frames carry a note, first: {notes.iloc[0]}")
    bad = run.frames[run.frames["status"].isin(["missing", "unreadable", "failed", "gt_error",
                                                "no_full_mask"])]
    for r in bad.head(limit).itertuples():
        lines.append(f"  - `{r.sequence}/{r.frame}/k{r.kinect}` {r.status}: {r.message}")
    if len(bad) > limit:
        lines.append(f"  - … and {len(bad) - limit} more (see frames.csv)")
    return lines


HUMAN_CAPTION = (
    "v2v and SMPL Chamfer after a Procrustes on the body vertices alone, for every method (the paper's "
    "human table, Table 2), whatever the protocol; the SMPL Chamfer of the reconstruction table above is "
    "after the protocol's alignment (body + object for methods with an object). MPJPE is root-relative, "
    "PA-MPJPE after a Procrustes on the joints, PCK and AUC on the root-relative joints."
)


def gallery_lines(sections: list[dict[str, Any]], unit: str) -> list[str]:
    """The gallery section of a report from :func:`chore_eval.evaluation.gallery.write_galleries`."""
    lines = ["## Gallery", "",
             "Per method, the frames with the lowest, median and highest object Chamfer: the prediction "
             "over the input image and seen from the side (left; contact points in yellow), the ground "
             "truth in the same views (right). Side views turn the scene 90° about the vertical axis "
             "through the prediction's centre (the camera is on the left). `chore-eval render` draws every "
             "frame.", ""]
    for section in sections:
        lines += [f"### {section['name']}", ""]
        if section["note"]:
            lines += [f"No gallery: {section['note']}.", ""]
            continue
        rows = section["rows"]
        header = [f"{r['rank']}: `{r['view']}`, object Chamfer {r['value']:.2f} {unit}" for r in rows]
        cells = [f"not drawn ({r['problem']})" if r["problem"] else
                 f"![{section['name']} {r['rank']}]({r['path']})" for r in rows]
        lines += [*_table(header, [cells]), ""]
    return lines


def render_markdown(runs: list[ScoreRun], title: str, ablation: bool = False,
                    gallery: list[dict[str, Any]] | None = None, fit_flags: bool = False) -> str:
    """The report: main table, per-category table, human pose, object pose, contacts, plots, the gallery
    (sections of :func:`chore_eval.evaluation.gallery.write_galleries`, when given), frame status."""
    unit = runs[0].unit
    lines = [f"# {title}", ""]
    protocols = sorted({r.protocol.name for r in runs})
    lines += [f"Protocol: {', '.join(protocols)}. Chamfer distances in {unit}, mean ± std over scored "
              "frames, after Procrustes alignment (body + object vertices; body only for human-only "
              "predictions and the body-only protocol). Joint and object pose errors are unaligned, in the "
              "view's colour camera frame.", ""]
    if ablation:
        lines += ["## Ablation", "", *ablation_table(runs), ""]
    lines += ["## Reconstruction (Chamfer distance)", "", *paper_table(runs), ""]
    lines += ["## Per category", "", *per_category_table(runs), ""]
    lines += ["## Human", "", HUMAN_CAPTION, "",
              *_metric_table(runs, [("v2v_human", "v2v", 2), ("chamfer_human_body", "SMPL Chamfer", 2),
                                    ("mpjpe", "MPJPE", 1), ("pa_mpjpe", "PA-MPJPE", 1),
                                    ("pck", "PCK@50mm", 3), ("auc", "AUC 0-200mm", 3)]), ""]
    if not all(_human_only(r) for r in runs):
        lines += ["## Object pose", "",
                  *_metric_table(runs, [("mssd", "MSSD", 1), ("mspd", "MSPD", 1),
                                        ("rotation_error", "rotation error", 1)]), "",
                  "Average recall over thresholds 0.05 … 0.50 × (object diameter / 200 px / 40°):", "",
                  *_recall_table(runs), ""]
        lines += ["## Contacts (2 cm rule, object surface points)", "",
                  *_metric_table(runs, [("contact_precision", "precision", 3),
                                        ("contact_recall", "recall", 3), ("contact_f1", "F1", 3)]), ""]
    lines += ["## Plots", "", "![Chamfer error CDF](cdf.png)", "", "![Chamfer per category](categories.png)",
              ""]
    if gallery is not None:
        lines += gallery_lines(gallery, unit)
    lines += ["## Frames", ""]
    for run in runs:
        lines += _status_lines(run)
        if fit_flags:
            lines += _overlap_lines(run)
    return "\n".join(lines) + "\n"


def _overlap_lines(run: ScoreRun, limit: int = 50) -> list[str]:
    """The fits of ``run`` whose object silhouette misses its mask (score.json ``low_overlap``)."""
    flagged = run.meta.get("low_overlap") or {}
    views = flagged.get("views") or []
    if not views:
        return []
    lines = [f"  - {len(views)} fitted objects miss their mask (silhouette IoU with the object mask below "
             f"{flagged.get('threshold')}; k<view>.overlap.json beside each prediction): their scores "
             "measure a failed fit"]
    for v in views[:limit]:
        offset = ("" if v.get("centre_offset_px") is None
                  else f", {v['centre_offset_px']:.0f} px off its centre")
        lines.append(f"    - `{v['sequence']}/{v['frame']}` IoU {v['object_mask_iou']:.2f}{offset}")
    if len(views) > limit:
        lines.append(f"    - … and {len(views) - limit} more (score.json)")
    return lines


def write_report(out_dir: str | Path, runs: list[ScoreRun], title: str, ablation: bool = False,
                 gallery: bool = False,
                 execution: ExecutionOptions = ExecutionOptions(),  # noqa: B008 (frozen dataclass)
                 fit_flags: bool = False) -> Path:
    """Write report.md, cdf.png and categories.png (and, with ``gallery``, the pictures of
    :mod:`chore_eval.evaluation.gallery`) for ``runs`` into ``out_dir``; returns report.md. Each run keeps
    one colour in every plot and picture. ``fit_flags``: list the fits that miss their object mask (a
    score folder's own report)."""
    out = Path(out_dir)
    methods = {run.name: run.frames for run in runs}
    colors = method_colors(methods)
    plot_error_cdf(methods, runs[0].protocol, out / "cdf.png", colors)
    plot_category_bars(methods, runs[0].protocol, out / "categories.png", colors)
    sections = write_galleries(out, runs, colors, execution) if gallery else None
    path = out / "report.md"
    write_text_atomic(path, render_markdown(runs, title, ablation, sections, fit_flags))
    return path


def write_comparison(out_dir: str | Path, runs: list[ScoreRun], config: dict[str, Any],
                     ablation: bool = False, gallery: bool = True,
                     execution: ExecutionOptions = ExecutionOptions(),  # noqa: B008 (frozen dataclass)
                     ) -> Path:
    """Combine several score folders: summary.csv (one block per method), categories.csv, report.md, plots
    and (``gallery``) each method's best, median and worst frames.

    All runs must share a display unit (one protocol family); ValueError otherwise.
    """
    units = {run.unit for run in runs}
    if len(units) > 1:
        raise ValueError(f"cannot compare runs in different units ({', '.join(sorted(units))}): "
                         "score them with the same protocol")
    names = [run.name for run in runs]
    if len(set(names)) != len(names):
        raise ValueError(f"two score folders have the same method name ({', '.join(names)}); "
                         "rename one with chore-eval score --method")
    out = Path(out_dir)
    summaries = []
    categories = []
    for run in runs:
        s = summary_table(run.frames, run.protocol)
        s.insert(0, "method", run.name)
        summaries.append(s)
        c = category_table(run.frames, run.protocol)
        c.insert(0, "method", run.name)
        categories.append(c)
    write_text_atomic(out / "summary.csv", _csv_text(pd.concat(summaries, ignore_index=True)))
    write_text_atomic(out / "categories.csv", _csv_text(pd.concat(categories, ignore_index=True)))
    title = "Ablation" if ablation else "Comparison: " + ", ".join(names)
    path = write_report(out, runs, title, ablation, gallery=gallery, execution=execution)
    write_provenance(out, config)
    return path
