"""Allow-list unpickling for every ``.pkl`` that comes from outside (BEHAVE fits, SMPL model files).

Plain ``pickle.load`` runs whatever callable a file names. Here a file may only name numpy arrays,
dtypes and scalars, builtin containers, scipy sparse matrices (old and new module paths) and chumpy
objects; chumpy objects become a stand-in that is replaced by the numpy array it holds, so official
SMPL-family files load without chumpy installed. Anything else raises :class:`UnsafePickleError`
naming the file and the global, before any of it runs.
"""

from __future__ import annotations

import builtins
import codecs
import collections
import copyreg
import importlib
import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse

__all__ = ["UnsafePickleError", "PickleReadError", "ChumpyStandIn", "load_pickle", "load_pickle_dict",
           "loads_pickle"]


class UnsafePickleError(ValueError):
    """A pickle names a global outside the allow-list."""


class PickleReadError(ValueError):
    """A pickle is truncated or otherwise unreadable."""


class ChumpyStandIn:
    """Stands in for any chumpy object; ``_unwrap`` turns it into its array ``x``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def to_array(self) -> np.ndarray | None:
        state = self.state
        if isinstance(state, dict):
            for key in ("x", "a", "r"):
                if key in state and not isinstance(state[key], ChumpyStandIn):
                    return np.asarray(state[key])
        return None


_BUILTIN_NAMES = ("set", "frozenset", "list", "dict", "tuple", "slice", "complex", "bytearray", "object")
_NUMPY_MODULES = ("numpy", "numpy.core.multiarray", "numpy._core.multiarray", "numpy.core.numeric",
                  "numpy._core.numeric")
_NUMPY_NAMES = ("ndarray", "dtype", "_reconstruct", "scalar", "_frombuffer")
_SPARSE_NAMES = ("csc_matrix", "csr_matrix", "coo_matrix", "lil_matrix", "dok_matrix", "bsr_matrix",
                 "dia_matrix")


def _allowed_global(module: str, name: str) -> Any | None:
    """The object a pickle may name as ``module.name``, or None when it is not allowed."""
    if module in ("builtins", "__builtin__") and name in _BUILTIN_NAMES:
        return getattr(builtins, name)
    if (module, name) == ("collections", "OrderedDict"):
        return collections.OrderedDict
    if module in ("copy_reg", "copyreg") and name == "_reconstructor":
        return copyreg._reconstructor
    if (module, name) == ("_codecs", "encode"):
        return codecs.encode
    if module in _NUMPY_MODULES and name in _NUMPY_NAMES:
        # numpy 2 moved numpy.core to numpy._core; files name either.
        for candidate in (module, module.replace("numpy.core", "numpy._core"),
                          module.replace("numpy._core", "numpy.core")):
            try:
                return getattr(importlib.import_module(candidate), name)
            except (ImportError, AttributeError):
                continue
        return None
    if (module == "scipy.sparse" or module.startswith("scipy.sparse.")) and name in _SPARSE_NAMES:
        return getattr(scipy.sparse, name)
    if module == "chumpy" or module.startswith("chumpy."):
        return ChumpyStandIn
    return None


class _AllowListUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, source: str) -> None:
        super().__init__(file, encoding="latin1")
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        obj = _allowed_global(module, name)
        if obj is None:
            raise UnsafePickleError(f"{self._source}: refused pickle: it names the global {module}.{name}")
        return obj


def _unwrap(obj: Any) -> Any:
    """Replace chumpy stand-ins by their arrays, recursively through containers."""
    if isinstance(obj, ChumpyStandIn):
        array = obj.to_array()
        return array if array is not None else obj
    if isinstance(obj, dict):
        items = {k: _unwrap(v) for k, v in obj.items()}
        return collections.OrderedDict(items) if isinstance(obj, collections.OrderedDict) else items
    if isinstance(obj, list):
        return [_unwrap(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_unwrap(v) for v in obj)
    return obj


def loads_pickle(data: bytes, source: str = "<bytes>") -> Any:
    """Unpickle ``data`` through the allow-list; ``source`` names it in errors."""
    try:
        obj = _AllowListUnpickler(io.BytesIO(data), source).load()
    except UnsafePickleError:
        raise
    except Exception as exc:  # truncated data, bad opcodes, wrong protocol: all unreadable
        raise PickleReadError(f"{source}: unreadable pickle ({type(exc).__name__}: {exc})") from None
    return _unwrap(obj)


def load_pickle(path: str | Path) -> Any:
    """Load the pickle at ``path`` through the allow-list (python-2 pickles decoded as latin1)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise PickleReadError(f"{path}: cannot read ({exc.strerror})") from None
    return loads_pickle(data, str(path))


def load_pickle_dict(path: str | Path, error: type[Exception] = PickleReadError,
                     what: str = "values") -> dict:
    """:func:`load_pickle` of a file that must hold a dict (of ``what``, for the message); a refused or
    unreadable file, or an object of another type, raises ``error`` with a message naming the file."""
    try:
        data = load_pickle(path)
    except (UnsafePickleError, PickleReadError) as exc:
        raise error(str(exc)) from None
    if not isinstance(data, dict):
        raise error(f"{path}: expected a dict of {what}, got {type(data).__name__}")
    return data
