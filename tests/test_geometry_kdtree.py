"""The toolkit's KD-tree: exact float64 nearest neighbours, bounded search, threads, fork safety."""

import multiprocessing

import numpy as np
import pytest
import torch  # its libgomp in the global symbol scope, as in every toolkit process
from scipy.spatial import cKDTree

from chore_eval.geometry.kdtree import PointTree, _openmp_runtimes


def _sets(seed=0, n=5000, m=7000):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)), rng.normal(size=(m, 3)) * [1.0, 0.5, 0.1]


def test_distances_and_indices_equal_scipy_bit_for_bit():
    data, queries = _sets()
    distance, index = PointTree(data).query(queries)
    ref_distance, ref_index = cKDTree(data).query(queries, k=1)
    np.testing.assert_array_equal(distance, ref_distance)
    np.testing.assert_array_equal(index, ref_index)
    assert index.dtype == np.int64
    squared, _ = PointTree(data).query(queries, squared=True)
    np.testing.assert_array_equal(squared, np.square(data[index] - queries).sum(axis=1))


def test_upper_bound_marks_queries_with_no_point_within_it_as_scipy_does():
    data, queries = _sets(1)
    bound = 0.05
    distance, index = PointTree(data).query(queries, upper_bound=bound)
    ref_distance, ref_index = cKDTree(data).query(queries, k=1, distance_upper_bound=bound)
    np.testing.assert_array_equal(distance, ref_distance)
    np.testing.assert_array_equal(index, ref_index)
    assert np.isinf(distance).any() and np.isfinite(distance).any()
    assert (index[np.isinf(distance)] == len(data)).all()


@pytest.mark.parametrize("workers", [2, 3])
def test_threads_split_the_queries_without_changing_a_value(workers):
    data, queries = _sets(2, m=20000)
    tree = PointTree(data)
    one = tree.query(queries)
    many = tree.query(queries, workers=workers)
    np.testing.assert_array_equal(one[0], many[0])
    np.testing.assert_array_equal(one[1], many[1])


def test_edge_cases_and_errors():
    tree = PointTree(np.zeros((1, 3)))
    distance, index = tree.query(np.ones((4, 3)))
    np.testing.assert_allclose(distance, np.sqrt(3.0))
    np.testing.assert_array_equal(index, 0)
    assert tree.query(np.zeros((0, 3)))[0].shape == (0,)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        PointTree(np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        PointTree(np.zeros((5, 2)))


def test_the_thread_limit_covers_torchs_openmp_runtime_and_leaves_torchs_setting_alone():
    paths = [lib["filepath"] for lib in _openmp_runtimes().info()]
    assert any("pykdtree" in p for p in paths) and any("torch" in p for p in paths), paths
    before = torch.get_num_threads()
    PointTree(np.random.rand(100, 3)).query(np.random.rand(5000, 3))
    assert torch.get_num_threads() == before


def _child_query(data, queries, out):
    out.put(PointTree(data).query(queries)[0].sum())


def test_a_forked_process_queries_after_the_parent_did():
    """pykdtree's OpenMP runtime is not fork-safe once it has started a thread team; the queries run on
    one OpenMP thread, so a child forked after the parent's queries (the process pool) answers."""
    data, queries = _sets(3)
    expected = PointTree(data).query(queries, workers=2)[0].sum()
    context = multiprocessing.get_context("fork")
    out = context.Queue()
    child = context.Process(target=_child_query, args=(data, queries, out))
    child.start()
    child.join(timeout=60)
    alive = child.is_alive()
    if alive:
        child.kill()
    assert not alive, "the forked child hung in its KD-tree query"
    assert out.get(timeout=5) == expected
