"""Number types for command-line options (``argparse`` ``type=``), shared by the console scripts and the
methods' ``add_arguments``: a bad value is one line naming what was expected and what was given."""

from __future__ import annotations

import argparse
from collections.abc import Callable

__all__ = ["count", "counts", "non_negative", "positive"]

_KIND_NAMES = {int: "whole number", float: "number"}


def positive(kind: type[int] | type[float]) -> Callable[[str], int | float]:
    """A parser of a number of ``kind`` (int or float) greater than 0."""
    what = _KIND_NAMES[kind]

    def parse(text: str) -> int | float:
        try:
            value = kind(text)
        except ValueError:
            value = 0
        if not value > 0:  # also NaN
            raise argparse.ArgumentTypeError(f"expected a positive {what}, got {text!r}")
        return value

    return parse


def non_negative(kind: type[int] | type[float]) -> Callable[[str], int | float]:
    """A parser of a finite number of ``kind`` (int or float) that is 0 or more (a weight)."""
    what = _KIND_NAMES[kind]

    def parse(text: str) -> int | float:
        try:
            value = kind(text)
        except ValueError:
            value = -1
        if not 0 <= value < float("inf"):  # also NaN
            raise argparse.ArgumentTypeError(f"expected a {what} >= 0, got {text!r}")
        return value

    return parse


def count(text: str) -> int:
    """A whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return value


def counts(n: int, what: str = "counts") -> Callable[[str], tuple[int, ...]]:
    """A parser of ``n`` comma-separated whole numbers >= 0 (``what`` names them in the error)."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(int(v) for v in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n or min(values) < 0:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated {what} (>= 0), got {text!r}")
        return values

    return parse
