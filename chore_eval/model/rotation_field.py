"""The object rotation a mean of the network's rotation field gives (the field is row-major 3×3: the
posed object's PCA axes as rows for the ``pca`` rotation target, the rotation itself for ``matrix``).

The fitter starts its object from it (:func:`chore_eval.fitting.start.rotation_init`) and the held-out
evaluation measures its error (:mod:`chore_eval.model.heldout`). Column convention:
v_view = R·v_template.
"""

from __future__ import annotations

import numpy as np

from chore_eval.geometry.rotations import project_to_so3, rotation_from_pca_axes


def rotation_from_field(rotation_mean: np.ndarray, template_axes: np.ndarray, target: str = "pca",
                        noise: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """(3, 3) rotation from a finite (3, 3) (or (9,)) mean of the rotation field.

    ``pca`` target: R = SO3(B̄ᵀ·A), B̄ the mean predicted axes and A the template's (3, 3) PCA axes
    (rows); with an exact prediction B̄ = A·Rᵀ this is R. ``matrix`` target: SO3(B̄). ``noise`` > 0 adds
    U[0, noise) to every entry before the projection, as the release (1e-4), drawn from ``rng``
    (default: seed 0). ValueError for another target.
    """
    B = np.asarray(rotation_mean, dtype=np.float64).reshape(3, 3)
    if target not in ("pca", "matrix"):
        raise ValueError(f"unknown rotation target {target!r}; choose pca or matrix")
    if noise > 0:  # the release's decopose_axis: noise on the matrix before the SVD
        M = B.T @ np.asarray(template_axes, dtype=np.float64).reshape(3, 3) if target == "pca" else B
        return project_to_so3(M + noise * (rng or np.random.default_rng(0)).uniform(size=(3, 3)))
    if target == "pca":
        return rotation_from_pca_axes(B, template_axes)
    return project_to_so3(B)
