"""Output folders: checked before a command starts (writable, outside its dataset), and the default ones
(beside the input when its folder is writable, else in the working directory)."""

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


class OutputFolderError(ValueError):
    """An output folder that cannot be written, or that lies inside the dataset a command reads."""


def _named(folder: str | Path, flag: str) -> str:
    return f"{flag} {folder}" if flag else str(folder)


def check_output_folder(folder: str | Path, flag: str = "-o") -> Path:
    """``folder`` (as given, user-expanded) when files can be written in it or it can be made;
    OutputFolderError (naming ``flag`` and the folder) when it is a file, lies below a file, or its
    nearest existing folder refuses a new file (permissions, a read-only mount)."""
    path = Path(folder).expanduser()
    if path.exists() and not path.is_dir():
        raise OutputFolderError(f"{_named(folder, flag)}: exists and is not a folder")
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise OutputFolderError(f"{_named(folder, flag)}: cannot be made, {probe} is a file")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as exc:
        raise OutputFolderError(f"{_named(folder, flag)}: cannot write in {probe} ({exc.strerror or exc})"
                                ) from None
    return path


def check_outside(folder: str | Path, root: str | Path, flag: str = "-o", what: str = "the BEHAVE root"
                  ) -> None:
    """OutputFolderError when ``folder`` is ``root`` or lies inside it: outputs written into a dataset
    would be read back as part of it. A ``root`` that is no folder is left to the command to refuse."""
    if not Path(root).expanduser().is_dir():
        return
    out, base = Path(folder).expanduser().resolve(), Path(root).expanduser().resolve()
    if out == base or base in out.parents:
        where = "is" if out == base else "is inside"
        raise OutputFolderError(f"{_named(folder, flag)} {where} {what} {base}: outputs would mix with "
                                "the dataset; choose a folder outside it")
