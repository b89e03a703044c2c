"""Tables from per-frame score rows: summaries, per-category tables, object-pose recalls (pandas).

Per-frame rows hold SI values (metres, degrees, pixels, fractions). Summaries convert distances to the
protocol's display unit (Chamfer and v2v) or to millimetres (joint and object pose errors, challenge
style) and say which in a ``unit`` column.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import pandas as pd

from chore_eval.metrics import UNIT_SCALES, Protocol, object_pose_recalls

#: (metric, label, unit key) in report order; unit key "protocol" means the protocol's unit (cm or mm).
SUMMARY_METRICS: tuple[tuple[str, str, str], ...] = (
    ("chamfer_human", "SMPL Chamfer", "protocol"),
    ("chamfer_object", "Object Chamfer", "protocol"),
    ("v2v_human", "SMPL v2v", "protocol"),
    ("chamfer_human_body", "SMPL Chamfer (body-aligned)", "protocol"),
    ("mpjpe", "MPJPE", "mm"),
    ("pa_mpjpe", "PA-MPJPE", "mm"),
    ("pck", "PCK@50mm", "fraction"),
    ("auc", "AUC 0-200mm", "fraction"),
    ("mssd", "MSSD", "mm"),
    ("mspd", "MSPD", "px"),
    ("rotation_error", "Rotation error", "deg"),
    ("contact_precision", "Contact precision", "fraction"),
    ("contact_recall", "Contact recall", "fraction"),
    ("contact_f1", "Contact F1", "fraction"),
)

COUNT_COLUMNS = ("selected", "scored", "missing", "unreadable", "gt_error", "failed", "low_visibility",
                 "no_full_mask", "human_track")
#: Statuses whose rows hold metrics (``human_track`` rows only the human track's, the rest NaN).
METRIC_STATUSES = ("scored", "human_track")


def frames_frame(rows: Iterable[dict[str, Any]]) -> pd.DataFrame:
    """Rows as a DataFrame with every metric column present (NaN where absent)."""
    df = pd.DataFrame(list(rows))
    for metric, _, _ in SUMMARY_METRICS:
        if metric not in df:
            df[metric] = np.nan
    for column in ("object_diameter", "status", "category", "human_only", "message"):
        if column not in df:
            df[column] = np.nan if column == "object_diameter" else ""
    return df


def unit_of(unit_key: str, protocol: Protocol) -> str:
    """The unit a :data:`SUMMARY_METRICS` unit key stands for under ``protocol``."""
    return protocol.unit if unit_key == "protocol" else unit_key


def _scale(unit_key: str, protocol: Protocol) -> float:
    """SI value → the key's unit: the protocol's display scale, metres → mm, or 1 (degrees, pixels,
    fractions)."""
    return protocol.unit_scale if unit_key == "protocol" else UNIT_SCALES.get(unit_key, 1.0)


def counts(df: pd.DataFrame) -> dict[str, int]:
    """How many frames were selected and how many ended in each status."""
    status = df["status"] if len(df) else pd.Series(dtype=str)
    out = {"selected": int(len(df))}
    for name in COUNT_COLUMNS[1:]:
        out[name] = int((status == name).sum())
    out["human_only"] = int((df["human_only"].astype(bool) & (status == "scored")).sum()) if len(df) else 0
    out["visibility_unknown"] = int(df["visibility"].isna().sum()) if "visibility" in df and len(df) else 0
    return out


def coverage(df: pd.DataFrame, required: float) -> dict[str, dict[str, Any]]:
    """The challenge's coverage rule per track: frames, predicted, fraction, complete (≥ ``required``,
    a protocol's ``coverage``). Human track: every selected frame with readable GT; joint track: those
    the visibility rule keeps. Predicted = scored (``failed`` and ``unreadable`` predictions count as
    not predicted, as the challenge could not score them)."""
    status = df["status"] if len(df) else pd.Series(dtype=str)
    valid = status != "gt_error"
    joint = valid & ~status.isin(["low_visibility", "no_full_mask", "human_track"])
    out = {}
    for track, frames, predicted in (("human", valid, status.isin(METRIC_STATUSES)),
                                     ("joint", joint, status == "scored")):
        n, k = int(frames.sum()), int((frames & predicted).sum())
        fraction = k / n if n else float("nan")
        out[track] = {"frames": n, "predicted": k, "fraction": fraction,
                      "complete": bool(n) and fraction >= required}
    return out


def summary_table(df: pd.DataFrame, protocol: Protocol) -> pd.DataFrame:
    """One row per metric over the frames that hold metrics (:data:`METRIC_STATUSES`): label, unit,
    mean, std, median, frames (non-NaN count); distances in ``protocol``'s display unit or mm."""
    scored = df[df["status"].isin(METRIC_STATUSES)]
    records = []
    for metric, label, unit_key in SUMMARY_METRICS:
        values = scored[metric].astype(float).dropna() * _scale(unit_key, protocol)
        records.append({"metric": metric, "label": label, "unit": unit_of(unit_key, protocol),
                        "mean": values.mean() if len(values) else np.nan,
                        "std": values.std(ddof=0) if len(values) else np.nan,
                        "median": values.median() if len(values) else np.nan,
                        "frames": int(len(values))})
    return pd.DataFrame.from_records(records)


def recall_table(df: pd.DataFrame) -> dict[str, float]:
    """The challenge's average recalls over scored frames that have all three object pose errors."""
    scored = df[(df["status"] == "scored")].dropna(subset=["mssd", "mspd", "rotation_error",
                                                            "object_diameter"])
    if scored.empty:
        return {"AR_MSSD": np.nan, "AR_MSPD": np.nan, "AR_RE": np.nan, "AR": np.nan, "frames": 0}
    out = object_pose_recalls(scored["mssd"], scored["mspd"], scored["rotation_error"],
                              scored["object_diameter"])
    out["frames"] = int(len(scored))
    return out


def category_table(df: pd.DataFrame, protocol: Protocol,
                   metrics: tuple[str, ...] = ("chamfer_human", "chamfer_object")) -> pd.DataFrame:
    """Per object category: frames scored, then mean and std of each metric (``protocol``'s unit)."""
    scored = df[df["status"] == "scored"]
    scale = protocol.unit_scale
    records = []
    for category, group in sorted(scored.groupby("category"), key=lambda item: str(item[0])):
        record: dict[str, Any] = {"category": category, "frames": int(len(group))}
        for metric in metrics:
            values = group[metric].astype(float).dropna() * scale
            record[f"{metric}_mean"] = values.mean() if len(values) else np.nan
            record[f"{metric}_std"] = values.std(ddof=0) if len(values) else np.nan
        records.append(record)
    columns = ["category", "frames"] + [f"{m}_{s}" for m in metrics for s in ("mean", "std")]
    return pd.DataFrame.from_records(records, columns=columns)


def mean_std(mean: float, std: float, digits: int = 2) -> str:
    """"12.34 ± 5.67", or "–" when the mean is NaN."""
    if mean is None or not np.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"
