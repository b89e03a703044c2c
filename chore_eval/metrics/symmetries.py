"""Rotational symmetries of the 20 BEHAVE object categories, one table for the fitter and the metrics.

A symmetry is a proper rotation S of the template centred on its vertex mean (the frame object poses
act on, y up, front +z) with S·T = T as a shape: the poses R and R·S look the same, so a rotation is
only defined modulo the group. Each category has

- ``rotations``: the group's elements other than the identity, for a finite group (a box's three
  half-turns, a square table's quarter-turns about y);
- ``axis``: a template-frame unit axis of a continuous symmetry (every rotation about it: a bin);
- ``full``: every rotation (a ball).

The table (:data:`CATEGORY_SYMMETRIES`) is derived from the toolkit's procedural templates
(``chore_eval.synth.procedural``), whose shapes are exact (a test checks that every listed element maps
each template onto itself and that the asymmetric ones have none). Real BEHAVE templates are scans of
the same objects: their shapes are close but only approximately symmetric, and a real object's print
(a box's labels) can tell poses apart that its shape cannot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chore_eval.geometry.rotations import axis_angle_to_matrix, rotation_angle_deg

__all__ = ["CATEGORY_SYMMETRIES", "ObjectSymmetry", "category_symmetry", "symmetric_rotation_error_deg"]


def _turn(axis: str, quarter_turns: int) -> np.ndarray:
    vector = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "z": [0.0, 0.0, 1.0]}[axis]
    return axis_angle_to_matrix(np.asarray(vector) * quarter_turns * np.pi / 2)


@dataclass(frozen=True)
class ObjectSymmetry:
    """The rotations that map a centred template onto itself (module docstring)."""

    rotations: tuple[np.ndarray, ...] = ()
    axis: tuple[float, float, float] | None = None
    full: bool = False

    @property
    def is_trivial(self) -> bool:
        return not (self.rotations or self.axis is not None or self.full)

    def pose_symmetries(self, step_deg: float = 5.0) -> list[dict[str, list[float]]]:
        """The group as ``[{"R": 9 numbers, "t": 3 zeros}]`` for ``chore_eval.metrics.object_pose``
        (identity left out), a continuous axis discretised every ``step_deg``. A fully symmetric
        object has no finite list: ValueError (its pose errors reduce to the centre's)."""
        if self.full:
            raise ValueError("a fully symmetric object has no finite list of symmetries")
        elements = [np.eye(3), *self.rotations]
        if self.axis is not None:
            angles = np.radians(np.arange(0.0, 360.0, step_deg))
            turns = axis_angle_to_matrix(np.outer(angles, self.axis))
            elements = [turn @ element for turn in turns for element in elements]
        return [{"R": element.ravel().tolist(), "t": [0.0, 0.0, 0.0]} for element in elements[1:]
                if not np.allclose(element, np.eye(3))]


def symmetric_rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray, symmetry: ObjectSymmetry) -> float:
    """Geodesic angle (degrees) between (3, 3) ``R_est`` and the nearest of the poses R_gt·S.

    Exact for a continuous axis a: the nearest R_gt·S·turn(a) is at arccos(aᵀ·M·a) with M the
    relative rotation (R_gt·S)ᵀ·R_est (the rotations mapping a to M·a are exactly those poses), so no
    discretisation is needed.
    """
    if symmetry.full:
        return 0.0
    R_est, R_gt = np.asarray(R_est, dtype=np.float64), np.asarray(R_gt, dtype=np.float64)
    best = np.inf
    for element in (np.eye(3), *symmetry.rotations):
        candidate = R_gt @ element
        if symmetry.axis is None:
            angle = float(rotation_angle_deg(candidate, R_est))
        else:
            a = np.asarray(symmetry.axis, dtype=np.float64)
            cos = float(a @ (candidate.T @ R_est) @ a)
            angle = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
        best = min(best, angle)
    return best


_HALF_TURNS = (_turn("x", 2), _turn("y", 2), _turn("z", 2))  # a box with three different sides
_UPRIGHT_HALF_TURN = (_turn("y", 2),)  # standing objects symmetric front/back and left/right
_QUARTER_TURNS_Y = (_turn("y", 1), _turn("y", 2), _turn("y", 3))

#: Category → symmetry group of its procedural template (module docstring). Unlisted: none.
CATEGORY_SYMMETRIES: dict[str, ObjectSymmetry] = {
    "basketball": ObjectSymmetry(full=True),
    "yogaball": ObjectSymmetry(full=True),
    **{box: ObjectSymmetry(rotations=_HALF_TURNS)
       for box in ("boxlarge", "boxlong", "boxmedium", "boxsmall", "boxtiny", "yogamat")},
    # A lid, a handle, key rows or a top on one side only: the half-turn about the vertical remains.
    "plasticcontainer": ObjectSymmetry(rotations=_UPRIGHT_HALF_TURN),
    "toolbox": ObjectSymmetry(rotations=_UPRIGHT_HALF_TURN),
    "keyboard": ObjectSymmetry(rotations=_UPRIGHT_HALF_TURN),
    "tablesmall": ObjectSymmetry(rotations=_UPRIGHT_HALF_TURN),
    # Square top or four legs on a square: quarter-turns about the vertical.
    "tablesquare": ObjectSymmetry(rotations=_QUARTER_TURNS_Y),
    "stool": ObjectSymmetry(rotations=_QUARTER_TURNS_Y),
    # A cylinder with a rim on top: every turn about the vertical, no flip.
    "trashbin": ObjectSymmetry(axis=(0.0, 1.0, 0.0)),
    # Chairs, the monitor, the suitcase and the backpack have a mirror plane at most: no rotation.
    **{name: ObjectSymmetry() for name in ("backpack", "chairblack", "chairwood", "monitor", "suitcase")},
}


def category_symmetry(category: str) -> ObjectSymmetry:
    """The symmetry of ``category`` (trivial for a category the table does not know)."""
    return CATEGORY_SYMMETRIES.get(category, ObjectSymmetry())
