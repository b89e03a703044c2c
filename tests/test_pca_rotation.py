"""The PCA rotation target (data-based sign rule) and the rotation recovered from it, R0 = SO3(B̄ᵀ·A)."""

from __future__ import annotations

import numpy as np
import pytest

from chore_eval.geometry.pca import pca_axes, pca_sign_rule
from chore_eval.geometry.rotations import (
    axis_angle_to_matrix,
    random_rotations,
    rotation_angle_deg,
    rotation_from_pca_axes,
)


def _asymmetric_template(seed: int = 0) -> np.ndarray:
    """(V, 3) vertices with distinct principal variances and no symmetry: three boxes' corners at
    offsets that break every mirror and half-turn, plus a skewed cloud."""
    rng = np.random.default_rng(seed)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    boxes = [corners * [0.6, 0.3, 0.2], corners * [0.2, 0.25, 0.15] + [0.55, 0.2, 0.1],
             corners * [0.1, 0.4, 0.1] + [0.05, -0.3, 0.12]]
    cloud = rng.gamma(2.0, 0.05, size=(200, 3)) * [1.0, 0.6, 0.3]
    return np.concatenate(boxes + [cloud])


def _largest_entry_rule(axes: np.ndarray) -> np.ndarray:
    """scikit-learn >= 1.5's rule (the old toolkit's), for the counter-check only."""
    signs = np.sign(axes[np.arange(3), np.abs(axes).argmax(axis=1)])
    return axes * signs[:, None]


def _upright_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """Turns about the camera's vertical (y) axis, the pose of an object standing on the floor."""
    return axis_angle_to_matrix(np.outer(rng.uniform(-np.pi, np.pi, n), [0.0, 1.0, 0.0]))


def test_rotation_from_exact_axes_is_exact_and_batched() -> None:
    rng = np.random.default_rng(0)
    template = random_rotations(1, rng)[0]  # any orthonormal axes
    rotations = random_rotations(50, rng)
    predicted = template @ np.swapaxes(rotations, -1, -2)  # B = A·Rᵀ
    np.testing.assert_allclose(rotation_from_pca_axes(predicted, template), rotations, atol=1e-12)
    one = rotation_from_pca_axes(predicted[0], template)
    np.testing.assert_allclose(one, rotations[0], atol=1e-12)
    # A mean field is shorter than unit and noisy: still the nearest rotation.
    noisy = 0.6 * predicted[0] + 0.01 * rng.normal(size=(3, 3))
    assert rotation_angle_deg(rotation_from_pca_axes(noisy, template), rotations[0]) < 3.0
    # A sign-flipped axis makes B̄ᵀ·A a reflection; the determinant fix still returns a rotation.
    flipped = predicted[0] * [[1.0], [-1.0], [1.0]]
    assert np.isclose(np.linalg.det(rotation_from_pca_axes(flipped, template)), 1.0)


@pytest.mark.parametrize("poses", ["random", "upright"])
def test_pca_axes_turn_with_an_asymmetric_template(poses: str) -> None:
    rng = np.random.default_rng(1)
    template = _asymmetric_template()
    template_axes = pca_axes(template)
    np.testing.assert_allclose(template_axes @ template_axes.T, np.eye(3), atol=1e-12)
    rotations = random_rotations(200, rng) if poses == "random" else _upright_rotations(200, rng)
    old_rule_exact = 0
    for rotation in rotations:
        posed = template @ rotation.T + rng.normal(size=3)
        axes = pca_axes(posed)
        np.testing.assert_allclose(axes, template_axes @ rotation.T, atol=1e-9)
        np.testing.assert_allclose(rotation_from_pca_axes(axes, template_axes), rotation, atol=1e-9)
        old = rotation_from_pca_axes(_largest_entry_rule(axes), _largest_entry_rule(template_axes))
        old_rule_exact += rotation_angle_deg(old, rotation) < 1e-3
    # The largest-entry rule is tied to the camera axes: it recovers only a minority of the poses
    # (issue 14 measured 13 % of random and 25 % of upright ones).
    assert old_rule_exact < 0.5 * len(rotations)


def test_sign_rule_makes_the_extreme_vertex_project_positively() -> None:
    # The vertex farthest from the mean along the main axis lies at −x, so that axis must point to −x.
    vertices = np.array([[-3.0, 0.1, 0.0], [1.0, -0.2, 0.05], [2.0, 0.1, -0.05], [0.0, 0.0, 0.02]])
    axes = pca_axes(vertices)
    np.testing.assert_allclose(np.abs(axes[0]), [1.0, 0.0, 0.0], atol=0.05)
    assert axes[0, 0] < 0
    centred = vertices - vertices.mean(axis=0)
    projections = centred @ axes.T
    extreme = projections[np.abs(projections).argmax(axis=0), [0, 1, 2]]
    assert np.all(extreme > 0)
    # Invariant under the variants' positive scaling and translation.
    np.testing.assert_allclose(pca_axes(0.7 * vertices + [0.0, 0.0, 1.2]), axes, atol=1e-12)


def test_sign_rule_ties_go_to_the_lowest_vertex_index() -> None:
    # ±1 on x: a tie, exact or within rounding, decided by the first of the tied vertices.
    centred = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, -0.3, 0.1]])
    axes = np.eye(3)
    assert pca_sign_rule(axes, centred)[0, 0] == 1.0
    assert pca_sign_rule(axes, centred[[1, 0, 2, 3]])[0, 0] == -1.0
    rounded = centred * [[1.0 - 1e-9], [1.0], [1.0], [1.0]]  # the first now loses by rounding only
    assert pca_sign_rule(axes, rounded)[0, 0] == 1.0
    clear = centred * [[0.99], [1.0], [1.0], [1.0]]  # a real difference: the largest wins
    assert pca_sign_rule(axes, clear)[0, 0] == -1.0


def test_a_symmetric_box_keeps_turning_with_its_vertex_order() -> None:
    """A box ties on every axis; breaking ties by vertex index keeps B = A·Rᵀ in every pose, stored
    in float32 metres from the camera as chore-prep's meshes are."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    box = corners * [0.25, 0.15, 0.1]
    template_axes = pca_axes(box)
    for rotation in random_rotations(100, np.random.default_rng(3)):
        posed = (box @ rotation.T + [0.4, -0.2, 2.6]).astype(np.float32)
        np.testing.assert_allclose(pca_axes(posed), template_axes @ rotation.T, atol=1e-5)
