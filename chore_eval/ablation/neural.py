"""Ablation row a: score the neural reconstruction that row g's fit saved, aligned by g's fitted meshes.

Per view, ``PRED_ROOT/<sequence>/<frame>/k<view>.neural.npz`` (written by ``chore-eval run --method
chore --chore-save-neural``) holds ``human_points`` (N, 3) and ``object_points`` (M, 3) in the view's
colour camera frame, metres. The Procrustes transform is the protocol's, estimated from g's fitted body
and object meshes (read from the same folder) onto the ground truth; it moves the points, which are
compared with the protocol's GT surface samples (:func:`chore_eval.metrics.score_point_clouds`). Rows
have the ``frames.csv`` columns of any score folder (metrics without meaning here are NaN) plus the
point counts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave.groundtruth import GroundTruth
from chore_eval.behave.predictions import PredictionMissingError, prediction_paths
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.evaluation.scoring import FrameScore, FrameTask, ScoreConfig, score_dataset
from chore_eval.metrics import Protocol, protocol_alignment, score_point_clouds
from chore_eval.metrics.reconstruction import FRAME_METRICS, Reconstruction

NEURAL_KEYS = ("human_points", "object_points")


def neural_path(pred_root: str | Path, sequence: str, frame: str, kinect: int) -> Path:
    """``k<view>.neural.npz`` beside the view's prediction files."""
    person = prediction_paths(pred_root, sequence, frame, kinect)["person_pkl"]
    return person.with_name(f"k{kinect}.neural.npz")


def read_neural(path: Path) -> dict[str, np.ndarray]:
    """The saved point clouds; PredictionMissingError without the file, ValueError naming a bad one."""
    if not path.is_file():
        raise PredictionMissingError(f"no {path.name} (run row g with --chore-save-neural)")
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {key: np.asarray(data[key], dtype=np.float64) for key in NEURAL_KEYS if key in data}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: unreadable neural points ({exc})") from None
    if "human_points" not in out:
        raise ValueError(f"{path}: no human_points")
    for key, points in out.items():
        if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
            raise ValueError(f"{path}: {key} must be finite (N, 3) points, got shape {points.shape}")
    return out


def neural_scorer(recon: Reconstruction, gt: GroundTruth, protocol: Protocol, rng: np.random.Generator,
                  task: FrameTask, config: ScoreConfig) -> dict[str, Any]:
    """The metric step of :func:`chore_eval.evaluation.scoring.score_frame` for row a (picklable)."""
    points = read_neural(neural_path(config.pred_root, task.sequence, task.frame, task.kinect))
    align, alignment = protocol_alignment(recon, gt.recon, protocol)
    out: dict[str, Any] = dict.fromkeys(FRAME_METRICS, np.nan)
    out.update(score_point_clouds(points["human_points"], points.get("object_points"), align, gt.recon,
                                  protocol, rng))
    out.update(alignment=f"{alignment} (row g's fit)", procrustes_scale=align.scale,
               neural_points_human=len(points["human_points"]),
               neural_points_object=len(points.get("object_points", ())))
    return out


def score_neural_reconstruction(
    config: ScoreConfig, execution: ExecutionOptions = ExecutionOptions()  # noqa: B008 (frozen dataclass)
) -> list[FrameScore]:
    """The scores of every selected frame for row a; ``config.pred_root`` is row g's prediction folder."""
    return score_dataset(config, execution=execution, scorer=neural_scorer)
