"""Exact nearest neighbours in float64: the one KD-tree of the toolkit (``pykdtree``).

Why pykdtree: on the toolkit's point sets it answers the same k=1 queries as SciPy's ``cKDTree`` and
Open3D's nanoflann (float64 squared distances summed over x, y, z in that order, then a square root: the
same values bit for bit on x86-64) at less CPU: two 10 000-point surface samples, Z-ordered queries,
8.3 against 12.5 ms for a Chamfer (cKDTree, leaves of 32, unbalanced); 110 090 query points against a
10 242-vertex ellipsoid, 50 against 92 ms (Open3D) and 95 ms (cKDTree); in chore-prep's item (a
13 718-vertex body), 54 against Open3D's 60-65 ms. Leaves of 32 points were the fastest of 4-128.
Licence: LGPL-3.0-or-later, used unmodified as a separately installed library.

Threads: pykdtree parallelises each query with OpenMP (the GNU libgomp bundled in its wheel). libgomp
is not fork-safe once it has started a thread team, the process pool forks its workers, and libgomp
reads ``OMP_NUM_THREADS`` only when it loads (a worker forked after the import would run one thread per
core in every query). So every query here runs on one OpenMP thread (``threadpoolctl``, which sets the
calling thread's limit); callers that want parallelism use Python threads (the query releases the GIL).
"""

from __future__ import annotations

import os
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from pykdtree.kdtree import KDTree
from threadpoolctl import ThreadpoolController

__all__ = ["LEAF_SIZE", "MIN_QUERIES_PER_THREAD", "PointTree"]

#: Points per leaf (measured fastest of 4-128, above).
LEAF_SIZE = 32
#: Fewest queries per thread when ``workers`` > 1 (a round number, not tuned: about 0.3 ms of queries,
#: well above the cost of handing a run to a thread).
MIN_QUERIES_PER_THREAD = 1024

_OPENMP: ThreadpoolController | None = None
_OPENMP_MODULES = 0
_QUERY_THREADS: ThreadPoolExecutor | None = None


def _openmp_runtimes() -> ThreadpoolController:
    """Every OpenMP runtime loaded in this process. pykdtree's calls may bind to another one than the
    libgomp in its wheel: torch loads its own libgomp into the global symbol scope, which then answers
    pykdtree's OpenMP calls (measured: with torch imported, limiting only pykdtree's copy left its
    queries on two threads). Looked up again whenever a module was imported since (one may have
    loaded another runtime; a lookup costs about 0.25 ms, a cache check nothing)."""
    global _OPENMP, _OPENMP_MODULES
    if _OPENMP is None or _OPENMP_MODULES != len(sys.modules):
        _OPENMP = ThreadpoolController().select(user_api="openmp")
        _OPENMP_MODULES = len(sys.modules)
    return _OPENMP


class PointTree:
    """KD-tree of (N, 3) points (any units) for exact nearest-neighbour queries in float64."""

    def __init__(self, points: np.ndarray) -> None:
        points = np.ascontiguousarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"PointTree needs a non-empty (N, 3) point array, got shape {points.shape}")
        self._tree = KDTree(points, leafsize=LEAF_SIZE)

    def query(self, queries: np.ndarray, upper_bound: float | None = None, squared: bool = False,
              workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(M,) float64 distance from each of the (M, 3) ``queries`` to its nearest point (squared when
        ``squared``) and (M,) int64 index of that point. With ``upper_bound`` the search stops there: a
        query with no point within it gets distance inf and index N (as ``cKDTree``). ``workers`` > 1
        splits the queries into that many consecutive runs, answered on as many threads (values do not
        depend on it; keep it 1 in forked pool workers, whose thread pools would not survive the fork)."""
        global _QUERY_THREADS
        queries = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
        runs = min(max(1, workers), len(queries) // MIN_QUERIES_PER_THREAD + 1)
        if runs == 1:
            return self._query(queries, upper_bound, squared)
        if _QUERY_THREADS is None:
            _QUERY_THREADS = ThreadPoolExecutor(max_workers=os.cpu_count() or 1, thread_name_prefix="kdtree")
        bounds = np.linspace(0, len(queries), runs + 1).astype(int)
        pending = [_QUERY_THREADS.submit(self._query, queries[a:b], upper_bound, squared)
                   for a, b in zip(bounds[1:-1], bounds[2:], strict=True)]
        parts = [self._query(queries[: bounds[1]], upper_bound, squared)] + [p.result() for p in pending]
        return np.concatenate([d for d, _ in parts]), np.concatenate([i for _, i in parts])

    def _query(self, queries: np.ndarray, upper_bound: float | None,
               squared: bool) -> tuple[np.ndarray, np.ndarray]:
        with _openmp_runtimes().limit(limits=1):
            distance, index = self._tree.query(queries, k=1, distance_upper_bound=upper_bound,
                                               sqr_dists=squared)
        return distance, index.astype(np.int64)
