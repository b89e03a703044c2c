"""Rotation conversions (numpy through scipy, torch through roma) and projection onto SO(3)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def axis_angle_to_matrix(axis_angle: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle (radians) to (..., 3, 3) rotation matrices."""
    axis_angle = np.asarray(axis_angle, dtype=np.float64)
    flat = Rotation.from_rotvec(axis_angle.reshape(-1, 3)).as_matrix()
    return flat.reshape(axis_angle.shape[:-1] + (3, 3))


def matrix_to_axis_angle(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices to (..., 3) axis-angle (radians)."""
    matrix = np.asarray(matrix, dtype=np.float64)
    flat = Rotation.from_matrix(matrix.reshape(-1, 3, 3)).as_rotvec()
    return flat.reshape(matrix.shape[:-2] + (3,))


def project_to_so3(matrix: np.ndarray) -> np.ndarray:
    """Closest rotation (Frobenius) to each (..., 3, 3) matrix: SVD with a determinant fix."""
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=np.float64))
    det = np.linalg.det(u @ vt)
    fix = np.ones(u.shape[:-1])
    fix[..., -1] = np.sign(det) + (det == 0)
    return (u * fix[..., None, :]) @ vt


def rotation_from_pca_axes(predicted_axes: np.ndarray, template_axes: np.ndarray) -> np.ndarray:
    """(..., 3, 3) object rotation R0 = SO3(B̄ᵀ·A) from PCA axes (one unit axis per row).

    ``predicted_axes`` B̄ (..., 3, 3): the posed object's axes (e.g. the mean predicted rotation field
    over near-object points); ``template_axes`` A (3, 3) or (..., 3, 3): the centred template's axes,
    both with :func:`chore_eval.geometry.pca.pca_axes`' data-based sign rule. With exact axes B̄ = A·Rᵀ this
    returns R exactly. CHORE's ``init_object_orientation`` computes SO3(pinv(A)·B̄) on row vectors, the
    transpose of this; SO3 is the closest rotation with the determinant fix (CHORE's ``project_so3``
    since 2023-06, without the 1e-4 noise of ``decopose_axis``, which only breaks SVD ties).
    """
    predicted = np.asarray(predicted_axes, dtype=np.float64)
    template = np.asarray(template_axes, dtype=np.float64)
    return project_to_so3(np.swapaxes(predicted, -1, -2) @ template)


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) rotations drawn uniformly on SO(3) from ``rng``."""
    return Rotation.random(n, random_state=rng).as_matrix()


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle in degrees between (..., 3, 3) rotations."""
    rel = np.swapaxes(np.asarray(R_a), -1, -2) @ np.asarray(R_b)
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
