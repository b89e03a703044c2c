"""A run's records in its output folder: ``run.json`` (:data:`RUN_RECORD`: the settings a resumed run
must match, and at the end the counts, failures and object overlaps, :class:`RunResult`) and each view's
``k<view>.overlap.json`` (:data:`OVERLAP_RECORD`)."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from chore_eval.behave import FrameRef
from chore_eval.behave.predictions import RUN_RECORD, prediction_paths, read_run_record
from chore_eval.common.atomic import write_json_atomic
from chore_eval.common.provenance import changed_settings, describe_changes, json_ready
from chore_eval.methods.options import RunOptions
from chore_eval.render.silhouette import LOW_OVERLAP_IOU

__all__ = [
    "OVERLAP_RECORD", "RESCUE_SUMMARY", "RESUME_FLAGS", "RunMismatchError", "RunResult",
    "check_resumable", "overlap_record_path", "previous_rescue",
    "recorded_low_overlap", "run_record", "run_settings", "write_overlap_record", "write_run_record",
]

#: The per-view record of the overlap, beside the view's prediction files: ``k<view>.<OVERLAP_RECORD>``.
OVERLAP_RECORD = "overlap.json"
#: The fields of a method's rescue record that ``run.json`` lists per rescued view.
RESCUE_SUMMARY = ("iou_before", "iou_after", "kept", "rescued")
#: Option names that say how to resume, not what to compute: left out of a run's settings.
RESUME_FLAGS = ("overwrite",)


@dataclass
class RunResult:
    """Counts, the views that could not be predicted (with the reason), how many predicted objects had
    their mask overlap measured, the views whose object misses its mask (:data:`LOW_OVERLAP_IOU`), and
    the views whose fit the method's overlap rescue fitted again (``chore_eval.fitting.rescue``:
    sequence, frame, IoU before and after, which fit was kept, whether it is the rescued one)."""

    written: int = 0
    failures: list[dict[str, str]] = field(default_factory=list)
    overlap_measured: int = 0
    low_overlap: list[dict[str, Any]] = field(default_factory=list)
    rescues: list[dict[str, Any]] = field(default_factory=list)

    @property
    def rescued(self) -> int:
        """Views whose rescued fit was kept."""
        return sum(1 for r in self.rescues if r["rescued"])

    def summary_line(self, method: str, output: str | Path) -> str:
        """The run in one line (``chore-eval run`` prints it): views predicted and failed, and where."""
        return f"{method}: {self.written} views predicted, {len(self.failures)} failed → {output}"

    def warning_lines(self, output: str | Path) -> list[str]:
        """The run's warnings and notes (``chore-eval run`` prints them on stderr), each one line: the
        first failure and the most frequent reasons (recorded in ``output``'s run.json), the fitted
        objects that miss their mask, the overlap rescues."""
        lines = []
        if self.failures:
            first = self.failures[0]
            where = "/".join(part for part in (first["sequence"], first["frame"]) if part)
            lines.append(f"warning: first failure {where}: {first['reason']}")
            lines.append(f"warning: {len(self.failures)} views failed (reasons in "
                         f"{Path(output) / RUN_RECORD}): {_failure_summary(self.failures)}")
        if self.low_overlap:
            first = self.low_overlap[0]
            where = "/".join(part for part in (first["sequence"], first["frame"]) if part)
            offset = ("" if first["centre_offset_px"] is None
                      else f", {first['centre_offset_px']:.0f} px off its centre")
            lines.append(f"warning: {len(self.low_overlap)} of {self.overlap_measured} fitted objects miss "
                         f"their mask (silhouette IoU < {LOW_OVERLAP_IOU}; run.json object_overlap), first "
                         f"{where}: IoU {first['object_mask_iou']:.2f}{offset}")
        if self.rescues:
            lines.append(f"note: the overlap rescue ran on {len(self.rescues)} of {self.written} views (the "
                         "object missed its mask and was fitted again with the mask anchor); "
                         f"{self.rescued} kept the rescued fit (run.json object_overlap.rescues)")
        return lines


def _failure_summary(failures: list[dict[str, str]], shown: int = 3) -> str:
    """"N× reason; M× reason" of the ``shown`` most frequent failure reasons (``failures`` as
    :attr:`RunResult.failures`), and how many other reasons there are."""
    counts = Counter(f["reason"] for f in failures)
    text = "; ".join(f"{n}× {reason}" for reason, n in counts.most_common(shown))
    return text + (f"; {len(counts) - shown} other reasons" if len(counts) > shown else "")


class RunMismatchError(ValueError):
    """An output folder holds predictions of another run (other method, dataset, view, seed or options)."""


def _without_resume_flags(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_resume_flags(v) for k, v in value.items() if k not in RESUME_FLAGS}
    return value


def _flat(record: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one level of dotted keys ("method_options.joint.steps")."""
    out: dict[str, Any] = {}
    for key, value in record.items():
        if isinstance(value, dict) and value:
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def run_settings(run: RunOptions, method_options: Any = None) -> dict[str, Any]:
    """What the predictions of a run depend on (JSON-ready): method, dataset or photos, view, seed and
    the method's options; not the split (a resumed run may cover more sequences), the execution, or
    whether views are recomputed."""
    run = run.absolute()
    source = {"gt_root": str(run.gt_root)} if run.photos is None else {"photos": json_ready(run.photos)}
    return {"method": run.method, **source, "kinect": run.kinect, "seed": run.seed,
            "method_options": _without_resume_flags(json_ready(method_options))}


def _has_predictions(output: Path) -> bool:
    """Whether ``output`` holds prediction files (``<seq>/<frame>/k*.person.pkl`` or, for photos,
    ``<photo>/k*.person.pkl``)."""
    return output.is_dir() and any(True for pattern in ("*/*/k*.person.pkl", "*/k*.person.pkl")
                                   for _ in output.glob(pattern))


def check_resumable(run: RunOptions, settings: dict[str, Any]) -> None:
    """Refuse (RunMismatchError) an ``run.output`` that holds predictions or a run record made with
    other ``settings``, unless ``run.overwrite``; the same settings resume."""
    output = Path(run.output)
    if run.overwrite:
        return
    record_path = output / RUN_RECORD
    if not record_path.is_file():
        if _has_predictions(output):
            raise RunMismatchError(f"{output} holds predictions without a {RUN_RECORD} (of an unknown "
                                   "run): pass --overwrite to redo every view, or use another -o")
        return
    try:
        record = json.loads(record_path.read_text(encoding="utf-8"))
        previous = record.get("settings") or {k: record[k] for k in ("method", "kinect") if k in record}
    except (OSError, ValueError, AttributeError):
        raise RunMismatchError(f"{record_path}: unreadable; pass --overwrite to redo every view, or use "
                               "another -o") from None
    before, now = _flat(previous), _flat(settings if "settings" in record else
                                         {k: settings[k] for k in previous if k in settings})
    changed = changed_settings(before, now)
    if changed:
        raise RunMismatchError(f"{output} holds predictions of another run "
                               f"({describe_changes(before, now, changed)}): pass --overwrite to redo "
                               "every view, or use another -o")


def run_record(run: RunOptions, settings: dict[str, Any], result: RunResult | None) -> dict[str, Any]:
    """``run.json``: method, dataset (or photos), view, the settings, and once finished the counts."""
    if run.photos is None:
        record = {"method": run.method, "gt_root": str(run.gt_root), "split": run.split, "kinect": run.kinect}
    else:
        record = {"method": run.method, **json_ready(run.photos), "kinect": run.kinect}
        record["object"] = record.pop("category")
    if result is None:
        return {**record, "finished": False, "settings": settings}
    return {**record, "written": result.written, "failures": result.failures,
            "object_overlap": {"threshold": LOW_OVERLAP_IOU, "measured": result.overlap_measured,
                               "low": result.low_overlap, "rescues": result.rescues,
                               "rescued": result.rescued},
            "settings": settings}


def write_run_record(run: RunOptions, settings: dict[str, Any], result: RunResult | None) -> None:
    """Write :func:`run_record` to ``run.output/run.json`` (atomically)."""
    write_json_atomic(Path(run.output) / RUN_RECORD, run_record(run, settings, result))


def recorded_low_overlap(pred_root: str | Path, views: Iterable[tuple[str, str]]) -> dict[str, Any] | None:
    """The fits among ``views`` ((sequence, frame) pairs) that miss their object mask, from the run's
    ``run.json``: {"threshold", "views": [{"sequence", "frame", "object_mask_iou", ...}]}; None when the
    run recorded no overlap (another toolkit, or predictions made elsewhere)."""
    record = (read_run_record(pred_root) or {}).get("object_overlap")
    if not isinstance(record, dict):
        return None
    wanted = set(views)
    low = [v for v in record.get("low", []) if (v.get("sequence"), v.get("frame")) in wanted]
    return {"threshold": record.get("threshold"), "views": low}


def overlap_record_path(output: Path, frame: FrameRef, kinect: int) -> Path:
    """``k<view>.overlap.json`` of a view, beside its prediction files under ``output``."""
    folder = prediction_paths(output, frame.sequence, frame, kinect)["person_pkl"].parent
    return folder / f"k{kinect}.{OVERLAP_RECORD}"


def write_overlap_record(path: Path, method: str, overlap: dict[str, Any]) -> None:
    """Write a view's overlap record (``method`` and the JSON-ready ``overlap``, with its rescue when the
    method ran one) to ``path`` (:func:`overlap_record_path`), atomically."""
    write_json_atomic(path, {"method": method, **overlap})


def previous_rescue(record_path: Path, method: str) -> dict[str, Any] | None:
    """The rescue record a resumed view's overlap record holds (the view is read back, not fitted again:
    its rescue is the one that made it), None without one."""
    try:
        record = json.loads(record_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("method") != method:
        return None
    rescue = record.get("rescue")
    return rescue if isinstance(rescue, dict) else None
