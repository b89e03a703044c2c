"""Per-vertex CHORE part labels (the 14 parts of :data:`~chore_eval.body.skeleton.PART_NAMES`): from
skinning weights (the joint of largest weight → part, the toolkit's default for every model), or from
CHORE's hand-made part file for SMPL-topology meshes (:func:`read_part_labels`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chore_eval.body.skeleton import PART_NAMES, joint_to_part_map
from chore_eval.common.safe_pickle import load_pickle_dict

__all__ = ["PartLabelsError", "part_labels_from_weights", "read_part_labels"]


class PartLabelsError(ValueError):
    """A part-label file that cannot be used; the message names the file and the problem."""


def part_labels_from_weights(weights: np.ndarray) -> np.ndarray:
    """(V,) int64 part index in 0..13 for skinning ``weights`` (V, J) of a 52- or 24-joint skeleton."""
    weights = np.asarray(weights)
    if weights.ndim != 2:
        raise ValueError(f"skinning weights must be (V, J), got shape {weights.shape}")
    return joint_to_part_map(weights.shape[1])[np.argmax(weights, axis=1)]


def read_part_labels(path: str | Path, num_vertices: int) -> np.ndarray:
    """(V,) int64 part index per vertex from CHORE's ``smpl_parts_dense.pkl`` (read through the
    allow-list unpickler): a dict of the 14 part names of :data:`PART_NAMES` → the ids of that part's
    vertices, which must partition 0..``num_vertices`` − 1.

    Labels follow :data:`PART_NAMES` by name (CHORE numbers the parts in the file's key order, the
    same order when the keys are sorted as there). Raises :class:`PartLabelsError` for an unreadable
    file, other keys, ids out of range, or vertices listed twice or not at all.
    """
    path = Path(path)
    data = load_pickle_dict(path, PartLabelsError, "part name → vertex ids")
    names = {str(k) for k in data}
    if names != set(PART_NAMES):
        missing, extra = sorted(set(PART_NAMES) - names), sorted(names - set(PART_NAMES))
        raise PartLabelsError(f"{path}: expected the 14 CHORE parts; missing {missing}, unknown {extra}")
    labels = np.full(num_vertices, -1, dtype=np.int64)
    for key, ids in data.items():
        try:
            ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        except (TypeError, ValueError):
            raise PartLabelsError(f"{path}: part {key!r} does not hold integer vertex ids") from None
        if ids.size and (ids.min() < 0 or ids.max() >= num_vertices):
            raise PartLabelsError(f"{path}: part {key!r} has vertex ids outside 0..{num_vertices - 1} "
                                  f"(the body model has {num_vertices} vertices)")
        if (labels[ids] >= 0).any() or len(np.unique(ids)) != ids.size:
            raise PartLabelsError(f"{path}: part {key!r} lists vertices already labelled")
        labels[ids] = PART_NAMES.index(str(key))
    labelled = int((labels >= 0).sum())
    if labelled != num_vertices:
        raise PartLabelsError(f"{path}: labels {labelled} of the body model's {num_vertices} vertices "
                              "(a part file fits one mesh topology; CHORE's is SMPL's, 6890 vertices)")
    return labels
