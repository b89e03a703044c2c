"""Atomic writes, provenance, the parallel runner and the executor options."""

import argparse
import json
import os
import sys
import zipfile

import numpy as np
import pytest

from chore_eval.common.atomic import atomic_path, save_npz_atomic, write_json_atomic
from chore_eval.common.parallel import (
    ExecutionOptions,
    add_execution_arguments,
    default_workers,
    execution_from_args,
    parallel_map,
    thread_budget,
)
from chore_eval.common.provenance import write_provenance
from chore_eval.common.ray_executor import RayUnavailableError


def test_failed_write_leaves_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.json"
    write_json_atomic(target, {"a": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert json.loads(target.read_text()) == {"a": 1}
    assert sorted(os.listdir(tmp_path)) == ["out.json"]


def test_npz_round_trip(tmp_path):
    save_npz_atomic(tmp_path / "x" / "a.npz", points=np.arange(6.0).reshape(2, 3))
    assert np.array_equal(np.load(tmp_path / "x" / "a.npz")["points"], np.arange(6.0).reshape(2, 3))


def test_npz_stores_floats_uncompressed_on_request(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {"noise": rng.random(5000).astype(np.float32), "labels": np.zeros(5000, np.uint8)}
    save_npz_atomic(tmp_path / "a.npz", compress_floats=False, **arrays)
    with zipfile.ZipFile(tmp_path / "a.npz") as archive:
        methods = {info.filename: info.compress_type for info in archive.infolist()}
    assert methods == {"noise.npy": zipfile.ZIP_STORED, "labels.npy": zipfile.ZIP_DEFLATED}
    loaded = np.load(tmp_path / "a.npz")
    assert all(np.array_equal(loaded[k], v) and loaded[k].dtype == v.dtype for k, v in arrays.items())
    save_npz_atomic(tmp_path / "b.npz", compress_floats=False, **arrays)
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


def test_npz_deflate_level_changes_bytes_not_arrays(tmp_path):
    labels = np.random.default_rng(1).integers(0, 14, 20000).astype(np.uint8)
    for level in (None, 1, 6, 9):
        save_npz_atomic(tmp_path / f"{level}.npz", deflate_level=level, labels=labels)
        assert np.array_equal(np.load(tmp_path / f"{level}.npz")["labels"], labels)
    assert (tmp_path / "None.npz").read_bytes() == (tmp_path / "6.npz").read_bytes()  # zlib's default
    assert (tmp_path / "1.npz").read_bytes() != (tmp_path / "9.npz").read_bytes()


def test_provenance_has_config_and_version(tmp_path):
    path = write_provenance(tmp_path, {"z0": 2.2}, {"seed": 3})
    record = json.loads(path.read_text())
    assert record["config"] == {"z0": 2.2} and record["seeds"] == {"seed": 3}
    assert record["toolkit_version"]


def _square_or_fail(x):
    if x == 3:
        raise ValueError("three")
    return x * x


@pytest.mark.parametrize("workers", [1, 2])
def test_parallel_map_returns_every_result_and_exceptions(workers):
    out = dict(parallel_map(_square_or_fail, list(range(6)), workers=workers, disable_progress=True))
    assert sorted(out) == list(range(6))
    assert isinstance(out[3], ValueError)
    assert all(out[i] == i * i for i in range(6) if i != 3)


def test_atomic_outputs_get_the_umask_mode(tmp_path):
    mask = os.umask(0o022)
    try:
        write_json_atomic(tmp_path / "m.json", {})
    finally:
        os.umask(mask)
    assert (tmp_path / "m.json").stat().st_mode & 0o777 == 0o644


def test_thread_budget_follows_omp_num_threads(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert thread_budget() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert thread_budget() == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "lots")
    assert thread_budget() == default_workers()
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert thread_budget() == default_workers()


def test_keyed_rng_streams():
    import zlib

    from chore_eval.common.rng import keyed_rng

    # The rule every stream of the toolkit follows (and the committed demo's bytes rest on).
    expected = np.random.default_rng([3, zlib.crc32(b"seq/t0001.000/k1"), 7])
    assert keyed_rng(3, "seq/t0001.000/k1", 7).integers(1 << 30, size=4).tolist() == \
        expected.integers(1 << 30, size=4).tolist()
    draws = {keys: keyed_rng(0, *keys).random() for keys in [("a",), ("b",), ("a", 1), (1, "a"), (1,)]}
    assert len(set(draws.values())) == len(draws)  # other keys, other streams
    assert keyed_rng(0, "a").random() == draws[("a",)]  # same keys, same stream
    with pytest.raises(ValueError, match="non-negative"):
        keyed_rng(0, -1)
    with pytest.raises(TypeError, match="text or non-negative integers"):
        keyed_rng(0, 1.5)


def _offset(x, shared):
    return x + shared["offset"]


@pytest.mark.parametrize("workers", [1, 2])
def test_parallel_map_hands_the_shared_record_to_every_task(workers):
    out = dict(parallel_map(_offset, list(range(5)), workers=workers, disable_progress=True,
                            shared={"offset": 10}))
    assert out == {i: i + 10 for i in range(5)}


def test_execution_options_refuse_bad_values():
    with pytest.raises(ValueError, match="unknown executor 'dask'"):
        ExecutionOptions(executor="dask")
    with pytest.raises(ValueError, match="--workers must be at least 1"):
        ExecutionOptions(workers=0)
    local = ExecutionOptions(workers=2)
    assert local.worker_count == 2 and local.record() == {"executor": "local", "workers": 2}
    assert ExecutionOptions(executor="ray").record()["ray_address"] == "auto"


def _execution_args(*argv: str) -> ExecutionOptions:
    parser = argparse.ArgumentParser()
    add_execution_arguments(parser, task="frame")
    return execution_from_args(parser.parse_args(list(argv)))


def test_execution_arguments(monkeypatch):
    assert _execution_args() == ExecutionOptions()
    assert _execution_args("--workers", "3") == ExecutionOptions(workers=3)
    with pytest.raises(ValueError, match="--ray-address only applies to --executor ray"):
        _execution_args("--ray-address", "head:6379")
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(RayUnavailableError, match=r"pip install 'chore-toolkit\[ray\]'"):
        _execution_args("--executor", "ray")


def test_every_cluster_command_without_ray_exits_2_with_one_line(monkeypatch, tmp_path, capsys):
    from chore_eval.cli.eval import main as eval_main
    from chore_eval.cli.synth import main as synth_main
    from preprocessing.cli import main as prep_main

    monkeypatch.setitem(sys.modules, "ray", None)
    ray = ["--executor", "ray"]
    data = tmp_path / "behave"  # outputs outside the dataset: one inside it is refused first
    commands = {
        "chore-synth": lambda: synth_main([str(tmp_path / "synth"), *ray]),
        "chore-prep": lambda: prep_main([str(data), "-o", str(tmp_path / "prep"), *ray]),
        "chore-eval run": lambda: eval_main(["run", "--method", "mocap", str(data), "-o",
                                             str(tmp_path / "pred"), *ray]),
        "chore-eval score": lambda: eval_main(["score", str(tmp_path), "--gt", str(data), "-o",
                                               str(tmp_path / "score"), *ray]),
    }
    for name, command in commands.items():
        assert command() == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "pip install 'chore-toolkit[ray]'" in err, (name, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing was written
