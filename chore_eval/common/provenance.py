"""Provenance records: the command, configuration, toolkit version and seeds behind an output folder."""

from __future__ import annotations

import dataclasses
import hashlib
import platform
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from chore_eval import __version__
from chore_eval.common.atomic import write_json_atomic


def provenance_record(config: dict[str, Any], seeds: dict[str, int] | None = None) -> dict[str, Any]:
    """A JSON-ready dict describing how an output was made. No timestamps, so outputs stay byte-stable."""
    return {
        "command": [Path(sys.argv[0]).name, *sys.argv[1:]],
        "config": config,
        "seeds": seeds or {},
        "toolkit_version": __version__,
        "python": platform.python_version(),
    }


def write_provenance(folder: str | Path, config: dict[str, Any], seeds: dict[str, int] | None = None,
                     name: str = "provenance.json") -> Path:
    """Write ``folder/name`` with :func:`provenance_record` and return its path."""
    path = Path(folder) / name
    write_json_atomic(path, provenance_record(config, seeds))
    return path


def file_sha256(path: str | Path) -> str:
    """The SHA-256 (hex) of a file's bytes, read in 1 MiB blocks (what a record of the inputs keeps)."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def source_digest(packages: Sequence[str], base: Path | None = None) -> str:
    """The SHA-256 (hex) of Python sources: every ``*.py`` of ``packages`` (folders of ``base``, by default
    the one holding ``chore_eval``), by relative path and bytes. A resumable run keeps the toolkit's among
    a stage's inputs, so that a changed toolkit runs the stage again instead of reusing what the old code
    made."""
    base = base or Path(__file__).resolve().parents[2]
    digest = hashlib.sha256()
    for package in packages:
        for path in sorted((base / package).rglob("*.py")):
            digest.update(path.relative_to(base).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def json_ready(value: Any) -> Any:
    """Dataclasses, paths and containers as JSON values (for provenance and settings records)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: json_ready(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def changed_settings(previous: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """The keys (of either record, sorted) whose values differ between two settings records: what a
    resumed output folder refuses, so that it never holds outputs of two configurations."""
    return sorted(k for k in set(previous) | set(current) if previous.get(k) != current.get(k))


def describe_changes(previous: Mapping[str, Any], current: Mapping[str, Any], keys: list[str],
                     width: int = 60) -> str:
    """"key old → new, ..." for ``keys`` (values shortened to ``width`` characters), for a one-line
    error."""
    def shown(value: Any) -> str:
        text = "(none)" if value is None else str(value)
        return text if len(text) <= width else text[:width - 1] + "…"

    return ", ".join(f"{k} {shown(previous.get(k))} → {shown(current.get(k))}" for k in keys)
