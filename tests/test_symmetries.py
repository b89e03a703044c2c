"""The per-category symmetry table: each listed rotation maps the procedural template onto itself, and
no unlisted one does; the symmetric rotation error is exact, also for a continuous axis."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.rotations import axis_angle_to_matrix, random_rotations
from chore_eval.metrics.object_pose import rotation_error_deg
from chore_eval.metrics.symmetries import (
    CATEGORY_SYMMETRIES,
    ObjectSymmetry,
    category_symmetry,
    symmetric_rotation_error_deg,
)
from chore_eval.synth.procedural import CATEGORIES, build_template

#: Beyond tessellation (< 1 mm on the full-resolution meshes) and below the nearest near-symmetry
#: (boxmedium's and boxsmall's quarter turns, whose sides differ by 1 cm: 5 mm).
TOLERANCE = 0.002


def _member(symmetry: ObjectSymmetry, R: np.ndarray) -> bool:
    if symmetry.full or np.allclose(R, np.eye(3), atol=1e-9):
        return True
    if symmetry.axis is not None and np.allclose(R @ np.asarray(symmetry.axis), symmetry.axis, atol=1e-9):
        return True
    return any(np.allclose(R, S, atol=1e-9) for S in symmetry.rotations)


def _candidates() -> list[np.ndarray]:
    """The 24 rotations of a cube, three turns about the vertical off the quarter turns, five random."""
    turns = axis_angle_to_matrix(np.outer(np.radians([20.0, 137.0, 250.0]), [0.0, 1.0, 0.0]))
    return [*Rotation.create_group("O").as_matrix(), *turns, *random_rotations(5, np.random.default_rng(0))]


def test_the_table_covers_the_20_categories() -> None:
    assert set(CATEGORY_SYMMETRIES) == set(CATEGORIES)
    assert category_symmetry("unknown").is_trivial


@pytest.mark.parametrize("category", CATEGORIES)
def test_listed_rotations_and_only_those_map_the_template_onto_itself(category: str) -> None:
    template = build_template(category)
    vertices = template.full_vertices - template.full_vertices.mean(axis=0)
    surface = MeshQuery(vertices, template.full_faces)
    symmetry = CATEGORY_SYMMETRIES[category]
    for R in _candidates():
        gap = float(surface.unsigned_distance(vertices @ R.T).max())
        assert (gap < TOLERANCE) == _member(symmetry, R), (category, np.round(R, 3).tolist(), gap)


def test_symmetric_rotation_error_is_zero_on_the_group_and_exact_about_an_axis() -> None:
    rng = np.random.default_rng(1)
    R_gt = random_rotations(1, rng)[0]
    box = CATEGORY_SYMMETRIES["boxlarge"]
    for S in box.rotations:
        assert symmetric_rotation_error_deg(R_gt @ S, R_gt, box) < 1e-4
        assert rotation_error_deg(R_gt @ S, R_gt) > 179.0  # without the table: a half-turn off
    tilt = axis_angle_to_matrix(np.array([np.radians(10.0), 0.0, 0.0]))
    assert symmetric_rotation_error_deg(R_gt @ tilt, R_gt, box) == pytest.approx(10.0, abs=1e-6)
    # A bin turned about its axis by any angle is the same bin; a 30° tilt stays 30° whatever the turn.
    bin_ = CATEGORY_SYMMETRIES["trashbin"]
    spin = axis_angle_to_matrix(np.array([0.0, 1.234, 0.0]))
    tilt30 = axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(30.0)]))
    assert symmetric_rotation_error_deg(R_gt @ spin, R_gt, bin_) < 1e-4
    assert symmetric_rotation_error_deg(R_gt @ spin @ tilt30, R_gt, bin_) == pytest.approx(30.0, abs=1e-6)
    # The exact axis formula equals the minimum over a fine discretisation of the turns.
    discrete = [np.asarray(s["R"]).reshape(3, 3) for s in bin_.pose_symmetries(step_deg=0.5)]
    estimate = R_gt @ spin @ tilt30 @ axis_angle_to_matrix(np.array([0.3, 0.0, 0.1]))
    brute = min(rotation_error_deg(estimate, R_gt @ S) for S in [np.eye(3), *discrete])
    assert symmetric_rotation_error_deg(estimate, R_gt, bin_) == pytest.approx(brute, abs=0.3)
    ball = CATEGORY_SYMMETRIES["yogaball"]
    assert symmetric_rotation_error_deg(random_rotations(1, rng)[0], R_gt, ball) == 0
    with pytest.raises(ValueError):
        CATEGORY_SYMMETRIES["basketball"].pose_symmetries()
    assert len(box.pose_symmetries()) == 3 and CATEGORY_SYMMETRIES["chairwood"].pose_symmetries() == []
