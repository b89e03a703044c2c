"""Scoring a prediction folder into a score folder, as ``chore-eval score`` does (the command only parses
its options into a :class:`~chore_eval.evaluation.scoring.ScoreConfig` and prints what this returns).

:func:`score_predictions` scores every selected frame (:func:`~chore_eval.evaluation.scoring.score_dataset`)
and writes the score folder (:func:`~chore_eval.evaluation.report.write_score_dir`, file by file
atomically), with the prediction views that have no ground truth and the scored fits whose object misses
its mask (from the prediction folder's ``run.json``); its :class:`ScoredFolder` holds the run and the
lines that say what happened. The inputs it reads: the predictions (:func:`read_prediction_input`), the
symmetries of ``--symmetries`` (:func:`load_symmetries`), the method's name (:func:`recorded_method`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave.layout import shared_root
from chore_eval.behave.predictions import Prediction, read_rhobin_results, read_run_record
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.evaluation.report import ScoreRun, write_score_dir
from chore_eval.evaluation.scoring import ScoreConfig, score_dataset, unmatched_predictions
from chore_eval.methods.records import recorded_low_overlap

__all__ = ["ScoredFolder", "load_symmetries", "read_prediction_input", "recorded_method",
           "score_predictions"]

#: A ``results.pkl``'s entries: (sequence, frame, view) → the prediction.
RhobinResults = dict[tuple[str, str, int], Prediction]


def load_symmetries(path: str | Path | None) -> dict[str, Any]:
    """The object symmetries of a JSON file ``{category: [{"R": 9 numbers, "t": 3 numbers}, ...]}`` as
    nested lists of floats ({} without a file; ``t`` defaults to zeros). ValueError naming the file and
    the expected form for a file that cannot be read so."""
    if path is None:
        return {}
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        out = {}
        for category, syms in data.items():
            out[str(category)] = [{"R": np.asarray(s["R"], dtype=float).reshape(3, 3).tolist(),
                                   "t": np.asarray(s.get("t", [0, 0, 0]), dtype=float).reshape(3).tolist()}
                                  for s in syms]
        return out
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"{path}: cannot read symmetries ({exc}); expected "
                         '{"category": [{"R": [9 numbers], "t": [3 numbers]}]}') from None


def recorded_method(pred_root: str | Path) -> str:
    """The method of the predictions in ``pred_root``: the one its ``run.json`` names, else the folder's
    name (the name of the folder a ``results.pkl`` file is in)."""
    record = read_run_record(pred_root)
    if record is not None and "method" in record:
        return str(record["method"])
    path = Path(pred_root)
    return path.parent.name if path.is_file() else path.name


def read_prediction_input(pred_root: str | Path, prediction_format: str, kinect: int) -> RhobinResults | None:
    """Check the predictions to score: for ``prediction_format`` "layout" a folder (None is returned),
    for "rhobin" a ``results.pkl`` (the file, or the one in the folder), whose entries of view
    ``kinect`` are returned. ValueError naming the path when it is not what the format needs."""
    pred_root = Path(pred_root)
    if prediction_format == "rhobin":
        results = pred_root / "results.pkl" if pred_root.is_dir() else pred_root
        if not results.is_file():
            raise ValueError(f"{results}: no such results.pkl")
        return read_rhobin_results(results, kinect=kinect)
    if not pred_root.is_dir():
        raise ValueError(f"{pred_root}: not a folder of predictions (use --format rhobin for a results.pkl)")
    return None


@dataclass(frozen=True)
class ScoredFolder:
    """What :func:`score_predictions` did: the configuration, the score folder ``output`` and its run
    (None when no frame was selected: nothing was written), the ``results.pkl`` entries that match no
    selected frame ((sequence, frame, view), sorted), the prediction views without ground truth and the
    scored fits that miss their object mask (as ``score.json`` lists them)."""

    config: ScoreConfig
    output: Path
    run: ScoreRun | None
    unused_entries: tuple[tuple[str, str, int], ...] = ()
    unmatched: tuple[str, ...] = ()
    low_overlap: dict[str, Any] | None = None

    @property
    def counts(self) -> dict[str, int]:
        """Frames per status (score.json's ``counts``, with ``selected``; {} without a run)."""
        return {} if self.run is None else self.run.meta["counts"]

    @property
    def scored(self) -> int:
        """Frames scored, for every track or for the human track only (0 without a run)."""
        return self.counts.get("scored", 0) + self.counts.get("human_track", 0)

    def selection_note(self) -> str:
        """The note on ``results.pkl`` entries that match no selected frame ("" when every one does)."""
        if not self.unused_entries:
            return ""
        seq, frame, kinect = self.unused_entries[0]
        return (f"note: {len(self.unused_entries)} results.pkl entries match no selected frame, first "
                f"{seq}/{frame}/k{kinect}")

    def nothing_selected(self) -> str:
        """Why there is no run: the dataset, split, view and categories that select no frame."""
        c = self.config
        return (f"{c.gt_root}: no frames selected (split {c.split}, Kinect {c.kinect}"
                + (f", categories {','.join(c.categories)}" if c.categories else "") + ")")

    def summary_line(self) -> str:
        """The scoring in one line: frames scored of those selected, why the others were not, where the
        report is (a run is needed)."""
        c = self.counts
        human_track = f", {c['human_track']} for the human track only" if c["human_track"] else ""
        return (f"{self.config.method}: {c['scored']}/{c['selected']} frames scored{human_track} "
                f"({c['low_visibility']} below visibility, {c['no_full_mask']} without obj_rend_full, "
                f"{c['missing']} missing, {c['unreadable']} unreadable, {c['failed']} failed, "
                f"{c['gt_error']} GT errors) → {self.output / 'report.md'}")

    def warning_lines(self) -> list[str]:
        """The notes and warnings of a run, each one line: the first scored frame's message, the frames
        not scored, the fits that miss their mask, the predictions without ground truth."""
        if self.run is None:
            return []
        frames, lines = self.run.frames, []
        notes = frames.loc[frames["status"] == "scored", "message"].fillna("").astype(str)
        if (notes != "").any():
            lines.append(f"note: {notes[notes != ''].iloc[0]}")
        failed = frames[frames["status"].isin(["failed", "gt_error", "unreadable"])]
        if len(failed):
            lines.append(f"warning: {len(failed)} frames not scored, first: {failed.iloc[0]['message']}")
        low = self.low_overlap
        if low and low["views"]:
            first = low["views"][0]
            lines.append(f"warning: {len(low['views'])} scored fits miss their object mask (silhouette IoU "
                         f"< {low['threshold']}), first {first['sequence']}/{first['frame']}: IoU "
                         f"{first['object_mask_iou']:.2f} (listed in the report)")
        if self.unmatched:
            lines.append(f"warning: {len(self.unmatched)} predictions have no ground truth in "
                         f"{self.config.gt_root} (not scored), first: {self.unmatched[0]}")
        return lines

    def nothing_scored(self) -> str:
        """Why a run scored no frame: how many were selected and the first frame's message."""
        messages = [] if self.run is None else self.run.frames["message"].astype(str)
        first = next((m for m in messages if m), "")
        return (f"no frame was scored ({self.counts.get('selected', 0)} selected)"
                + (f", first: {first}" if first else ""))


def score_predictions(config: ScoreConfig, output: str | Path, dataset: str,
                      execution: ExecutionOptions = ExecutionOptions(),  # noqa: B008
                      rhobin: RhobinResults | None = None) -> ScoredFolder:
    """Score the predictions ``config`` names (``config.pred_root``, in ``config.prediction_format``)
    against its ground truth and write the score folder ``output`` (the dataset named ``dataset`` in the
    report); frames are spread as ``execution`` says. ``rhobin``: the ``results.pkl`` entries already
    read (:func:`read_prediction_input`; read here when the format is "rhobin" and they are not given).

    Returns the :class:`ScoredFolder`; with no frame selected it writes nothing (``run`` None). A frame
    that cannot be scored is a row with its status; a missing split or an unreadable input raises
    (ValueError, BehaveFormatError)."""
    if rhobin is None and config.prediction_format == "rhobin":
        rhobin = read_prediction_input(config.pred_root, "rhobin", config.kinect)
    output = Path(output)
    scores = score_dataset(config, execution=execution, rhobin=rhobin)
    unused: tuple[tuple[str, str, int], ...] = ()
    if rhobin is not None:
        unused = tuple(sorted(set(rhobin) - {(s.sequence, s.frame, s.kinect) for s in scores}))
    if not scores:
        return ScoredFolder(config, output, None, unused)
    root = shared_root(config.gt_root)
    unmatched = unmatched_predictions(root, config.pred_root, config.kinect) if rhobin is None else []
    scored = [(s.sequence, s.frame) for s in scores if s.status in ("scored", "human_track")]
    low_overlap = recorded_low_overlap(config.pred_root, scored) if rhobin is None else None
    run = write_score_dir(output, scores, config, dataset, unmatched=unmatched, low_overlap=low_overlap)
    return ScoredFolder(config, output, run, unused, tuple(unmatched), low_overlap)
