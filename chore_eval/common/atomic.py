"""Atomic writes: every output goes to a temporary name in the same folder, then is renamed.

A killed run therefore leaves either the old file, the complete new file, or a stray ``.tmp-*`` file
that readers ignore, never a half-written output.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``, else remove it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600 files; outputs get the usual mode
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | Path, obj: Any, indent: int | None = 2) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (keys in insertion order, trailing newline)."""
    write_text_atomic(path, json.dumps(obj, indent=indent) + "\n")


def save_npz_atomic(
    path: str | Path,
    compressed: bool = True,
    compress_floats: bool = True,
    deflate_level: int | None = None,
    **arrays: np.ndarray,
) -> None:
    """Save ``arrays`` as an ``.npz`` at ``path`` atomically (``np.load`` reads it back).

    ``compressed`` deflates the entries (as ``np.savez_compressed``); ``compress_floats=False`` stores
    floating-point entries uncompressed: noisy float32 mantissas shrink by only ~7 % under deflate yet
    cost most of its time (chore-prep items: 110 ms of 125 ms per item), while images and labels
    still shrink 5-10x. ``deflate_level`` is zlib's level, 1 (fastest) to 9 (None: zlib's default, 6,
    as numpy's). Entries carry a fixed date, so equal arrays give equal bytes. Written with
    ``zipfile`` by hand because ``np.savez*`` has no per-entry choice.
    """
    buffer = io.BytesIO()
    if not compressed:
        np.savez(buffer, **arrays)
    else:
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED, allowZip64=True) as archive:
            for name, value in arrays.items():
                array = np.asanyarray(value)
                entry = io.BytesIO()
                np.lib.format.write_array(entry, array, allow_pickle=False)
                store = not compress_floats and array.dtype.kind in "fc"
                info = zipfile.ZipInfo(f"{name}.npy")  # fixed 1980 date: same arrays, same bytes
                info.compress_type = zipfile.ZIP_STORED if store else zipfile.ZIP_DEFLATED
                archive.writestr(info, entry.getvalue(), compresslevel=deflate_level)
    write_bytes_atomic(path, buffer.getvalue())
