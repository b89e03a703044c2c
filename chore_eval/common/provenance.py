"""Provenance records: the command, configuration, toolkit version and seeds behind an output folder."""

from __future__ import annotations

import hashlib
import platform
import sys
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
