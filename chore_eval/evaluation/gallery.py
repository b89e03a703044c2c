"""Report galleries: per method, the best, median and worst frames by object Chamfer, drawn beside the GT.

Each picture is a view's panel (:mod:`chore_eval.render.prediction_folder`): the prediction over the
input image and from the side (left, in the method's colour), the ground truth in the same views
(right, grey). The frames are the method's scored frames with the lowest, the median (lower median for
an even count) and the highest object Chamfer; a human-only method has no object Chamfer and no
gallery. Pictures are JPEG in ``gallery/<method>/<rank>.jpg`` beside ``report.md``. A score folder whose
predictions or dataset are not where it says (a report made on another machine) or that scored a
``results.pkl`` gets a note instead.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from chore_eval.common.parallel import ExecutionOptions
from chore_eval.render.colors import RGB

GALLERY_DIR = "gallery"
#: Longer side of each tile of a gallery panel (pixels).
GALLERY_MAX_SIDE = 400
RANKS = ("best", "median", "worst")
RANK_METRIC = "chamfer_object"


def pick_frames(frames: pd.DataFrame, metric: str = RANK_METRIC) -> list[tuple[str, pd.Series]]:
    """[(rank, row)] of the scored frames with the lowest, median and highest ``metric`` (a frame is
    listed once, under its first rank, when there are fewer than three)."""
    scored = frames[frames["status"] == "scored"]
    scored = scored[np.isfinite(scored[metric].astype(float))]
    if scored.empty:
        return []
    ordered = scored.sort_values([metric, "sequence", "frame"], kind="stable").reset_index(drop=True)
    picks, seen = [], set()
    for rank, index in zip(RANKS, (0, (len(ordered) - 1) // 2, len(ordered) - 1), strict=True):
        if index not in seen:
            seen.add(index)
            picks.append((rank, ordered.iloc[index]))
    return picks


def _folder_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "method"


def gallery_tasks(run: Any, color: RGB, out_dir: Path) -> tuple[list[tuple[Any, str]], list[dict[str, Any]],
                                                                  str]:
    """(panel tasks, picked frames, note) of one score run; no tasks and a note when it has no gallery."""
    from chore_eval.render.prediction_folder import RenderInputError, render_tasks

    config = run.meta.get("config", {})
    if config.get("prediction_format", "layout") != "layout":
        return [], [], "predictions scored from a results.pkl: no meshes to draw"
    picks = pick_frames(run.frames)
    if not picks:
        scored = run.frames[run.frames["status"] == "scored"]
        human_only = len(scored) and scored["human_only"].astype(bool).all()
        return [], [], "human only (no object Chamfer to rank frames by)" if human_only else \
            "no scored frame with an object Chamfer"
    pred_root, gt_root = Path(config.get("pred_root", "")), Path(config.get("gt_root", ""))
    if not pred_root.is_dir() or not gt_root.is_dir():
        return [], [], f"predictions ({pred_root}) or dataset ({gt_root}) not found: no gallery"
    views = [(f"{row.sequence}/{row.frame}", int(row.kinect)) for _, row in picks]
    try:
        tasks = render_tasks(pred_root, out_dir, gt_root=gt_root, seed=int(config.get("seed", 0)),
                             max_side=GALLERY_MAX_SIDE, views=views)
    except RenderInputError as exc:
        return [], [], str(exc)
    folder = out_dir / GALLERY_DIR / _folder_name(run.name)
    jobs, rows = [], []
    scale = run.protocol.unit_scale
    for (rank, row), task in zip(picks, tasks, strict=True):
        task = dataclasses.replace(task, color=color, title=run.name)
        path = folder / f"{rank}.jpg"
        jobs.append((task, str(path)))
        rows.append({"rank": rank, "view": task.key, "value": float(row[RANK_METRIC]) * scale,
                     "path": path.relative_to(out_dir).as_posix()})
    return jobs, rows, ""


def write_galleries(out_dir: str | Path, runs: list[Any], colors: dict[str, RGB],
                    execution: ExecutionOptions = ExecutionOptions(),  # noqa: B008 (frozen dataclass)
                    ) -> list[dict[str, Any]]:
    """Draw every run's gallery under ``out_dir``; returns per run {"name", "note", "rows"}, each row
    {"rank", "view", "value" (display unit), "path" (relative to ``out_dir``), "problem" (or "")}."""
    from chore_eval.render.prediction_folder import panel_task

    out_dir = Path(out_dir)
    jobs, sections = [], []
    for run in runs:
        tasks, rows, note = gallery_tasks(run, colors[run.name], out_dir)
        jobs += tasks
        sections.append({"name": run.name, "note": note, "rows": rows})
    failed: dict[str, str] = {}
    for index, outcome in execution.map(panel_task, jobs, desc="gallery", unit="view"):
        if isinstance(outcome, Exception):
            failed[jobs[index][1]] = f"{type(outcome).__name__}: {outcome}"
    for section in sections:
        for row in section["rows"]:
            row["problem"] = failed.get(str(out_dir / row["path"]), "")
    return sections
