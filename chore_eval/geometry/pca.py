"""Principal axes of a point set with CHORE's sign rule: the object rotation target of the network
(``pca_axes`` of a prepared item), its flip augmentation and the fitter's rotation initialisation."""

from __future__ import annotations

import numpy as np

__all__ = ["pca_axes", "pca_sign_rule"]


def pca_axes(vertices: np.ndarray) -> np.ndarray:
    """(3, 3) principal axes of (V, 3) vertices, one unit axis per row, by decreasing variance.

    CHORE's rotation target: scikit-learn ``PCA(3).fit(vertices).components_`` as scikit-learn <= 1.4
    computed it (the release's environment), with that version's data-based sign rule
    (:func:`pca_sign_rule`). Written out here so that the installed scikit-learn (>= 1.5 changed the
    rule) never decides the targets. The axes turn with the object: for a rotation R,
    ``pca_axes(V @ R.T) == pca_axes(V) @ R.T`` (up to the ties in :func:`pca_sign_rule`), so
    ``chore_eval.geometry.rotations.rotation_from_pca_axes`` recovers R from them. Axes are invariant
    under the variants' positive scaling and translation.
    """
    centred = np.asarray(vertices, dtype=np.float64)
    centred = centred - centred.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return pca_sign_rule(vt, centred)


#: Projections within this fraction of an axis's largest ``|projection|`` count as tied (float32 storage
#: of vertices metres from the camera rounds projections by ~1e-6 of an object's size).
PCA_TIE_TOLERANCE = 1e-5


def pca_sign_rule(axes: np.ndarray, centred_vertices: np.ndarray) -> np.ndarray:
    """(3, 3) axes (one per row) signed so that, on each axis, the vertex of largest ``|projection|``
    projects positively; ``centred_vertices`` (V, 3) are the vertices minus their mean.

    This is scikit-learn <= 1.4's ``svd_flip(U, Vt, u_based_decision=True)`` (``U·S`` holds the
    projections): a rule on the data, so it turns with the object. (scikit-learn >= 1.5 makes the
    largest *entry* of each axis positive, a rule tied to the camera's coordinate axes.)

    Ties: an object with a mirror plane across an axis, or a half-turn about a perpendicular axis (a
    box, a ball, a stool, most furniture left to right), has two vertices of equal and opposite
    largest projection on that axis. scikit-learn's choice between them is decided by rounding, so
    its target flips between poses. Here projections within :data:`PCA_TIE_TOLERANCE` of the largest
    are tied and the lowest vertex index among them decides: the same vertex in every pose, so for a
    mesh whose posed copies keep the template's vertex order the rule still turns with the object
    (the same as scikit-learn wherever scikit-learn's choice was not rounding noise). The image
    cannot tell such symmetric poses apart, so a *predicted* axis can still come out as either
    symmetric equivalent, and a rotation recovered from it is right only modulo that symmetry. A zero
    projection keeps the axis as given. Axes of equal variance (a ball, a cylinder's two cross axes)
    are themselves not unique: any rotation within their plane is as good, whatever the sign rule.
    """
    axes = np.asarray(axes, dtype=np.float64)
    projections = np.asarray(centred_vertices, dtype=np.float64) @ axes.T  # (V, 3)
    magnitude = np.abs(projections)
    tied = magnitude >= (1.0 - PCA_TIE_TOLERANCE) * magnitude.max(axis=0)
    extreme = projections[tied.argmax(axis=0), np.arange(len(axes))]  # lowest index among the tied
    signs = np.sign(extreme)
    signs[signs == 0] = 1.0
    return axes * signs[:, None]
