"""Point-set and surface metrics: Chamfer distance, F-score, per-vertex error (metres in, metres out).

Nearest neighbours come from scipy's ``cKDTree``; distances are Euclidean, never squared (pytorch3d's
chamfer returns squared distances: not comparable). Queries run in Z-order (see
:func:`_nearest_ordered`), and :func:`chamfer_distance` runs its two directions on two threads.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.spatial import cKDTree

from chore_eval.common.parallel import thread_budget
from chore_eval.geometry.ordering import z_ordered

_SECOND_THREAD: ThreadPoolExecutor | None = None


def _points(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) == 0:
        raise ValueError(f"{name}: expected a non-empty (N, 3) point array, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: contains NaN or infinite coordinates")
    return x


def point_tree(points: np.ndarray) -> cKDTree:
    """The KD-tree of this module's nearest-neighbour queries over (N, 3) ``points`` (best in Z-order)."""
    # Unbalanced trees build about twice as fast and query as fast on surface samples; leaves of 32
    # Z-ordered points were the fastest of 4-32 on 10 000 surface samples near (body to body) and far
    # (an object 0.5 m off its GT) from each other. Compact nodes cost up to 3x on the far sets.
    return cKDTree(points, leafsize=32, balanced_tree=False, compact_nodes=False)


def _nearest_ordered(x_sorted: np.ndarray, x_order: np.ndarray, y_sorted: np.ndarray,
                     workers: int) -> np.ndarray:
    """(N,) exact nearest distances from Z-ordered ``x_sorted`` to Z-ordered ``y_sorted``, given back in
    x's original order (``x_order``: the permutation of :func:`z_ordered`).

    The tree is built on y in Z-order and queried with x in Z-order (consecutive queries visit the same
    nodes, which stay in cache): the distances a plain query returns, 1.2-1.6x cheaper.
    """
    distances = point_tree(y_sorted).query(x_sorted, k=1, workers=workers)[0]
    out = np.empty_like(distances)
    out[x_order] = distances
    return out


def _nearest(x: np.ndarray, y: np.ndarray, workers: int) -> np.ndarray:
    """(N,) exact nearest distances from checked (N, 3) ``x`` to checked (M, 3) ``y``, in x's order."""
    return _nearest_ordered(*z_ordered(x), z_ordered(y)[0], workers)


def nearest_distances(x: np.ndarray, y: np.ndarray, workers: int = -1) -> np.ndarray:
    """(N,) Euclidean distance from each point of (N, 3) ``x`` to its nearest point of (M, 3) ``y``.

    ``workers``: query threads (-1: :func:`chore_eval.common.parallel.thread_budget`)."""
    x, y = _points(x, "x"), _points(y, "y")
    return _nearest(x, y, thread_budget() if workers == -1 else workers)


def chamfer_distance(x: np.ndarray, y: np.ndarray, workers: int = -1) -> float:
    """Symmetric Chamfer distance between (N, 3) ``x`` and (M, 3) ``y``, in the units of the points.

    mean over x of the distance to the nearest y **plus** mean over y of the distance to the nearest x
    (a sum of the two means, not their average; distances not squared). With two threads or more
    (``workers``, -1: the thread budget) the two directions run at once, trees built in parallel too
    (cKDTree releases the GIL); the value does not depend on the thread count.
    """
    global _SECOND_THREAD
    x, y = _points(x, "x"), _points(y, "y")
    threads = thread_budget() if workers == -1 else max(1, workers)
    (x_sorted, x_order), (y_sorted, y_order) = z_ordered(x), z_ordered(y)  # each set ordered once
    if threads < 2:
        return float(_nearest_ordered(x_sorted, x_order, y_sorted, 1).mean()
                     + _nearest_ordered(y_sorted, y_order, x_sorted, 1).mean())
    if _SECOND_THREAD is None:
        _SECOND_THREAD = ThreadPoolExecutor(max_workers=1, thread_name_prefix="chamfer")
    other = _SECOND_THREAD.submit(_nearest_ordered, y_sorted, y_order, x_sorted, threads // 2)
    forward = _nearest_ordered(x_sorted, x_order, y_sorted, threads - threads // 2)
    return float(forward.mean() + other.result().mean())


def fscore(pred: np.ndarray, gt: np.ndarray, threshold: float, workers: int = -1) -> float:
    """F-score at ``threshold`` (same units as the points) between (N, 3) ``pred`` and (M, 3) ``gt``.

    precision = fraction of pred points closer than ``threshold`` to gt, recall = the same from gt to
    pred, F = 2PR / (P + R) (0 when both are 0).
    """
    return fscore_details(pred, gt, threshold, workers)["fscore"]


def fscore_details(pred: np.ndarray, gt: np.ndarray, threshold: float, workers: int = -1) -> dict[str, float]:
    """``{"precision", "recall", "fscore"}`` of :func:`fscore`."""
    if not threshold > 0:
        raise ValueError(f"threshold must be positive, got {threshold}")
    precision = float((nearest_distances(pred, gt, workers) < threshold).mean())
    recall = float((nearest_distances(gt, pred, workers) < threshold).mean())
    total = precision + recall
    return {"precision": precision, "recall": recall,
            "fscore": 2 * precision * recall / total if total > 0 else 0.0}


def v2v_error(x: np.ndarray, y: np.ndarray) -> float:
    """Mean per-vertex Euclidean distance between corresponding (V, 3) ``x`` and ``y`` (same topology).

    No alignment is done here; the paper's v2v aligns ``x`` to ``y`` first (Procrustes on the body),
    which the scoring layer does with :func:`chore_eval.metrics.similarity_transform`.
    """
    x, y = _points(x, "x"), _points(y, "y")
    if x.shape != y.shape:
        raise ValueError(f"v2v needs corresponding vertices, got shapes {x.shape} and {y.shape}")
    return float(np.linalg.norm(x - y, axis=1).mean())
