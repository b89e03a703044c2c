"""Default output folders: beside the input when its folder is writable, else in the working directory."""

from __future__ import annotations

import tempfile
from pathlib import Path


def writable(folder: str | Path) -> bool:
    """Whether a file can be created in ``folder`` (tried, since permission bits do not tell for root
    or for read-only mounts)."""
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def default_output(source: str | Path, suffix: str) -> Path:
    """``<source><suffix>`` beside ``source`` (an existing writable one is reused), else
    ``./<name><suffix>`` in the working directory when ``source``'s parent folder is not writable.
    ValueError when neither place is writable."""
    source = Path(source).resolve()
    name = source.name + suffix
    beside = source.parent / name
    if (beside.is_dir() and writable(beside)) or (not beside.exists() and writable(source.parent)):
        return beside
    here = Path.cwd().resolve()
    if writable(here):
        return here / name
    raise ValueError(f"neither {source.parent} nor the working directory {here} is writable: pass -o OUT")
