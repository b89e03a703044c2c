"""Similarity Procrustes: the least-squares scale, rotation and translation from one point set to another
(with correspondences, :func:`similarity_transform`; without, by iterated closest points,
:func:`icp_similarity`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chore_eval.geometry.kdtree import PointTree


@dataclass(frozen=True)
class SimilarityTransform:
    """x ↦ scale·R·x + translation on (..., 3) points."""

    scale: float
    rotation: np.ndarray  # (3, 3), det +1
    translation: np.ndarray  # (3,)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation


def similarity_transform(src: np.ndarray, dst: np.ndarray) -> SimilarityTransform:
    """Least-squares similarity mapping (N, 3) ``src`` onto corresponding (N, 3) ``dst`` (Umeyama).

    Reflections are excluded (det R = +1). Centre both sets, SVD of the cross-covariance K,
    scale = trace(R·K) / ‖src − mean‖².
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"expected two (N, 3) arrays of the same shape, got {src.shape} and {dst.shape}")
    mu_src, mu_dst = src.mean(axis=0), dst.mean(axis=0)
    x, y = src - mu_src, dst - mu_dst
    K = y.T @ x  # (3, 3) cross-covariance, dst × src
    u, s, vt = np.linalg.svd(K)
    fix = np.eye(3)
    fix[2, 2] = np.sign(np.linalg.det(u @ vt)) or 1.0
    R = u @ fix @ vt
    var = (x**2).sum()
    scale = float((s * np.diag(fix)).sum() / var) if var > 0 else 1.0
    t = mu_dst - scale * R @ mu_src
    return SimilarityTransform(scale=scale, rotation=R, translation=t)


def icp_similarity(source: np.ndarray, target: np.ndarray, iterations: int = 30) -> SimilarityTransform:
    """Similarity aligning (N, 3) ``source`` onto the (M, 3) cloud ``target`` without correspondences:
    ``iterations`` rounds of nearest target points (KD-tree) and :func:`similarity_transform` on them,
    starting from the identity. A local method: it converges to the nearest minimum."""
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    tree = PointTree(target)
    current = source.copy()
    transform = similarity_transform(source, source)
    for _ in range(iterations):
        idx = tree.query(current)[1]
        transform = similarity_transform(source, target[idx])
        current = transform(source)
    return transform
