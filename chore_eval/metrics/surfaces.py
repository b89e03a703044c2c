"""Point-set and surface metrics: Chamfer distance, F-score, per-vertex error (metres in, metres out).

Nearest neighbours come from :class:`chore_eval.geometry.kdtree.PointTree`; distances are Euclidean,
never squared (pytorch3d's chamfer returns squared distances: not comparable). Each point set gets one
tree (:class:`PointIndex`), built in the set's principal frame when the set is flat and tilted, and
queries run in Z-order (see :meth:`PointIndex.distances`); :func:`chamfer_distance` runs its two
directions on two threads.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from chore_eval.common.parallel import thread_budget
from chore_eval.geometry.kdtree import PointTree
from chore_eval.geometry.ordering import spatial_order

_SECOND_THREAD: ThreadPoolExecutor | None = None
#: A set whose covariance determinant is below this fraction of the product of its per-axis variances
#: (1 for a set whose principal axes are the coordinate axes, 0 for a flat one tilted off them) gets
#: its tree in its principal frame. Measured on scoring's sets: bodies 0.27-0.66 (no gain from
#: rotating), objects (a yogamat 0.5 m off its GT) 0.001-0.1, where the rotated tree queries 3x cheaper.
TILTED = 0.2


def _points(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) == 0:
        raise ValueError(f"{name}: expected a non-empty (N, 3) point array, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: contains NaN or infinite coordinates")
    return x


def principal_frame(points: np.ndarray) -> np.ndarray | None:
    """(3, 3) rotation whose columns are the principal axes of the checked (N, 3) ``points`` when the set
    is flat and tilted off the coordinate axes (see :data:`TILTED`), else None.

    A KD-tree's cells are boxes along the coordinate axes: on a tilted plate every leaf's box is thick
    across the plate, and a query far from the plate must visit every leaf whose box reaches into its
    nearest-neighbour ball. In the principal frame the boxes are thin."""
    if len(points) < 64:
        return None
    centred = points - points.mean(axis=0)
    cov = centred.T @ centred
    axes = np.prod(np.diag(cov))
    if not axes > 0 or np.linalg.det(cov) >= TILTED * axes:
        return None
    return np.linalg.eigh(cov)[1]


class PointIndex:
    """The KD-tree of one checked (N, 3) point set, for exact nearest-neighbour distances to it.

    ``order``: the Z-order of the set's own points, in which to query this set against another set's
    index."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = points
        self.rotation = principal_frame(points)
        self.tree = PointTree(points if self.rotation is None else points @ self.rotation)
        self.order = spatial_order(points)

    def distances(self, queries: np.ndarray, order: np.ndarray, workers: int = 1) -> np.ndarray:
        """(N,) exact distances from the checked (N, 3) ``queries`` to their nearest point of this set, in
        the queries' order; queried in ``order`` (a permutation of the queries: consecutive queries that
        are near each other visit the same nodes, which stay in cache, 1.2-1.6x cheaper than random
        order). The values are a plain ``cKDTree(points).query(queries)``'s, bit for bit: in a principal
        frame the tree finds the nearest point and its distance is computed from the original
        coordinates with the tree's arithmetic (the nearest point of a near tie within rounding, 1e-16
        relative, may be the other one). ``workers`` threads split the queries."""
        ordered = queries[order]
        rotated = ordered if self.rotation is None else ordered @ self.rotation
        nearest = self.tree.query(rotated, workers=workers)
        if self.rotation is None:
            found = nearest[0]
        else:
            found = np.sqrt(np.square(ordered - self.points[nearest[1]]).sum(axis=1))
        out = np.empty_like(found)
        out[order] = found
        return out


def point_index(points: np.ndarray, name: str = "points") -> PointIndex:
    """The :class:`PointIndex` of (N, 3) ``points``, checked as every metric here checks its inputs
    (ValueError for an empty, misshapen or non-finite set; ``name`` says which)."""
    return PointIndex(_points(points, name))


def nearest_distances(x: np.ndarray, y: np.ndarray, workers: int = -1) -> np.ndarray:
    """(N,) Euclidean distance from each point of (N, 3) ``x`` to its nearest point of (M, 3) ``y``.

    ``workers``: query threads (-1: :func:`chore_eval.common.parallel.thread_budget`)."""
    x, y = _points(x, "x"), _points(y, "y")
    return PointIndex(y).distances(x, spatial_order(x), thread_budget() if workers == -1 else workers)


def chamfer_distance(x: np.ndarray, y: np.ndarray | PointIndex, workers: int = -1) -> float:
    """Symmetric Chamfer distance between (N, 3) ``x`` and (M, 3) ``y``, in the units of the points.

    mean over x of the distance to the nearest y **plus** mean over y of the distance to the nearest x
    (a sum of the two means, not their average; distances not squared). One tree per set, each set
    queried in its own Z-order; ``y`` may be given as its :class:`PointIndex` (of checked points), when
    the caller measures several sets against it (the same value as from its points).
    With two threads or more (``workers``, -1: the thread budget)
    the two trees are built and the two directions run at once (the queries release the GIL); the value
    does not depend on the thread count.
    """
    global _SECOND_THREAD
    x = _points(x, "x")
    threads = thread_budget() if workers == -1 else max(1, workers)
    if threads < 2:
        x_index = PointIndex(x)
        y_index = y if isinstance(y, PointIndex) else point_index(y, "y")
        return float(y_index.distances(x, x_index.order).mean()
                     + x_index.distances(y_index.points, y_index.order).mean())
    if _SECOND_THREAD is None:
        _SECOND_THREAD = ThreadPoolExecutor(max_workers=1, thread_name_prefix="chamfer")
    pending = None if isinstance(y, PointIndex) else _SECOND_THREAD.submit(point_index, y, "y")
    x_index = PointIndex(x)
    y_index = y if pending is None else pending.result()
    backward = _SECOND_THREAD.submit(x_index.distances, y_index.points, y_index.order, threads // 2)
    forward = y_index.distances(x, x_index.order, threads - threads // 2)
    return float(forward.mean() + backward.result().mean())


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
    which the scoring layer does with :func:`chore_eval.geometry.procrustes.similarity_transform`.
    """
    x, y = _points(x, "x"), _points(y, "y")
    if x.shape != y.shape:
        raise ValueError(f"v2v needs corresponding vertices, got shapes {x.shape} and {y.shape}")
    return float(np.linalg.norm(x - y, axis=1).mean())
