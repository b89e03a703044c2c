"""Keyed random streams: one generator per (seed, what it is for), the same in every process and run.

``keyed_rng(seed, *keys)`` is ``numpy.random.default_rng([seed, k1, k2, ...])`` with each text key
replaced by its CRC-32 (of the UTF-8 bytes; not Python's salted ``hash``) and integer keys kept as
they are. A stream therefore depends only on the seed and its keys, never on the worker count or
the order tasks run in. Keys are the names of what the stream is for (``"seq/t0003.000/k1"``) or
small named integers (:mod:`chore_eval.synth.generate`'s stream ids); two different key tuples give
independent streams (NumPy's ``SeedSequence`` hashes the whole list).
"""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["keyed_rng", "stream_key"]


def stream_key(key: str | int) -> int:
    """The integer a key enters the seed list as: an int as it is, text by its CRC-32 (0 ≤ k < 2³²)."""
    if isinstance(key, str):
        return zlib.crc32(key.encode("utf-8"))
    if isinstance(key, bool | np.bool_) or not isinstance(key, int | np.integer):
        raise TypeError(f"stream keys are text or non-negative integers, got {key!r}")
    if key < 0:
        raise ValueError(f"stream keys must be non-negative, got {key}")
    return int(key)


def keyed_rng(seed: int, *keys: str | int) -> np.random.Generator:
    """A generator fixed by ``seed`` (a non-negative integer) and ``keys`` (see the module docstring)."""
    return np.random.default_rng([int(seed), *(stream_key(key) for key in keys)])
