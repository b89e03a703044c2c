"""The allow-list unpickler: what it loads, what it refuses, and that refused payloads never run."""

from __future__ import annotations

import collections
import os
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse

from chore_eval.common.safe_pickle import PickleReadError, UnsafePickleError, load_pickle, loads_pickle


class _Payload:
    """Pickles as a call of ``func(*args)``: what a malicious file does."""

    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


@pytest.mark.parametrize("protocol", [0, 2, 5])
def test_os_system_is_refused_and_never_runs(tmp_path: Path, protocol: int) -> None:
    sentinel = tmp_path / "pwned"
    data = pickle.dumps({"pose": np.zeros(3), "evil": _Payload(os.system, f"touch {sentinel}")},
                        protocol=protocol)
    path = tmp_path / "fit.pkl"
    path.write_bytes(data)
    with pytest.raises(UnsafePickleError) as info:
        load_pickle(path)
    message = str(info.value)
    assert str(path) in message
    assert f"{os.system.__module__}.system" in message  # posix.system on Linux
    assert not sentinel.exists()


def test_builtins_eval_and_exec_are_refused(tmp_path: Path) -> None:
    sentinel = tmp_path / "evaluated"
    for func in (eval, exec):
        data = pickle.dumps(_Payload(func, f"open({str(sentinel)!r}, 'w').close()"), protocol=2)
        pattern = rf"in\.pkl: refused pickle: .*(builtins|__builtin__)\.{func.__name__}$"
        with pytest.raises(UnsafePickleError, match=pattern):
            loads_pickle(data, "in.pkl")
    assert not sentinel.exists()


def test_getattr_and_import_tricks_are_refused() -> None:
    for func, args in ((getattr, (collections.OrderedDict, "fromkeys")), (__import__, ("os",)),
                       (os.popen, ("true",))):
        with pytest.raises(UnsafePickleError):
            loads_pickle(pickle.dumps(_Payload(func, *args), protocol=2))


def test_plain_data_round_trips() -> None:
    obj = {
        "pose": np.arange(156, dtype=np.float32),
        "faces": np.arange(12, dtype=np.int64).reshape(4, 3),
        "scalar": np.float64(2.5),
        "nested": [1, 2.0, "three", (4, None), {5, 6}, frozenset({7}), b"bytes", True, complex(1, 2)],
        "ordered": collections.OrderedDict(a=1, b=2),
    }
    for protocol in range(0, pickle.HIGHEST_PROTOCOL + 1):
        out = loads_pickle(pickle.dumps(obj, protocol=protocol))
        assert out["pose"].dtype == np.float32 and np.array_equal(out["pose"], obj["pose"])
        assert np.array_equal(out["faces"], obj["faces"])
        assert out["scalar"] == 2.5
        assert out["nested"] == obj["nested"]
        assert out["ordered"] == obj["ordered"] and isinstance(out["ordered"], collections.OrderedDict)


def test_scipy_sparse_new_and_old_module_paths() -> None:
    matrix = scipy.sparse.random(6, 5, density=0.4, format="csc", random_state=np.random.default_rng(0))
    data = pickle.dumps({"J_regressor": matrix}, protocol=2)
    new_module = type(matrix).__module__.encode()  # e.g. scipy.sparse._csc
    assert b"\n" + new_module + b"\ncsc_matrix\n" in data or new_module in data
    old = data.replace(new_module + b"\n", b"scipy.sparse.csc\n")
    assert old != data
    for blob in (data, old):
        loaded = loads_pickle(blob)["J_regressor"]
        assert scipy.sparse.issparse(loaded)
        assert np.array_equal(loaded.toarray(), matrix.toarray())


def _fake_chumpy(monkeypatch: pytest.MonkeyPatch) -> type:
    """Register a module ``chumpy.ch`` with a class ``Ch`` so that pickles naming it can be written."""
    package = types.ModuleType("chumpy")
    module = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    module.Ch = Ch
    package.ch = module
    monkeypatch.setitem(sys.modules, "chumpy", package)
    monkeypatch.setitem(sys.modules, "chumpy.ch", module)
    return Ch


@pytest.mark.parametrize("protocol", [0, 1, 2])
def test_chumpy_objects_become_their_arrays(monkeypatch: pytest.MonkeyPatch, protocol: int) -> None:
    Ch = _fake_chumpy(monkeypatch)
    v_template = np.random.default_rng(1).normal(size=(10, 3))
    model = {"v_template": Ch(v_template), "shapedirs": Ch(np.ones((10, 3, 2))),
             "f": np.arange(6, dtype=np.uint32).reshape(2, 3), "kintree": [Ch(np.zeros(2))]}
    data = pickle.dumps(model, protocol=protocol)
    assert b"chumpy" in data
    monkeypatch.delitem(sys.modules, "chumpy")
    monkeypatch.delitem(sys.modules, "chumpy.ch")  # loading must not need chumpy
    out = loads_pickle(data, "SMPLH_male.pkl")
    assert isinstance(out["v_template"], np.ndarray)
    assert np.array_equal(out["v_template"], v_template)
    assert out["shapedirs"].shape == (10, 3, 2)
    assert np.array_equal(out["kintree"][0], np.zeros(2))
    assert out["f"].dtype == np.uint32


def test_python2_pickle_decoded_as_latin1() -> None:
    # What Python 2 writes for {'name': 'caf\xe9'}: a byte string, not valid ASCII or UTF-8.
    data = b"\x80\x02}q\x00U\x04nameq\x01U\x04caf\xe9q\x02s."
    assert loads_pickle(data) == {"name": "caf\xe9"}


def test_python2_numpy_array_pickle() -> None:
    # Python 2 / numpy 1.x pickle of np.array([1.0, 2.0, 3.0]): numpy.core paths, data as a byte
    # string (its bytes 0xf0 are not ASCII); hand-assembled opcode by opcode.
    payload = np.array([1.0, 2.0, 3.0], dtype="<f8").tobytes()
    data = (
        b"\x80\x02cnumpy.core.multiarray\n_reconstruct\nq\x00cnumpy\nndarray\nq\x01K\x00\x85q\x02U\x01b"
        b"q\x03\x87q\x04Rq\x05(K\x01K\x03\x85q\x06cnumpy\ndtype\nq\x07U\x02f8q\x08K\x00K\x01\x87q\tRq\n"
        b"(K\x03U\x01<q\x0bNNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tq\x0cb\x89U\x18" + payload
        + b"q\rtq\x0eb."
    )
    out = loads_pickle(data, "py2.pkl")
    assert isinstance(out, np.ndarray) and out.dtype == np.float64
    assert np.array_equal(out, [1.0, 2.0, 3.0])


def test_truncated_garbage_empty_and_missing_files(tmp_path: Path) -> None:
    good = pickle.dumps({"pose": np.zeros(72)}, protocol=4)
    cases = {"truncated.pkl": good[: len(good) // 2], "garbage.pkl": b"not a pickle at all", "empty.pkl": b""}
    for name, data in cases.items():
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(PickleReadError, match=rf"{name}: unreadable pickle"):
            load_pickle(path)
    with pytest.raises(PickleReadError, match=r"absent\.pkl: cannot read"):
        load_pickle(tmp_path / "absent.pkl")


def test_errors_are_value_errors() -> None:
    assert issubclass(UnsafePickleError, ValueError) and issubclass(PickleReadError, ValueError)
