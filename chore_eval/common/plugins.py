"""Entry points: how the library finds code that packages built on it provide, without importing them.

The toolkit's own distribution (``chore-toolkit``) declares its entry points in ``pyproject.toml``
(``[project.scripts]`` for the console scripts, ``[project.entry-points."<group>"]`` for the others,
e.g. ``chore_eval.methods``); any other installed distribution can add entries to the same groups.

When ``chore_eval`` is imported from a source checkout (a ``pyproject.toml`` of ``chore-toolkit`` beside
the package folder, as in an editable install or a plain ``PYTHONPATH`` checkout), the toolkit's own
entries are read from that file, so an entry added there works at once, without re-installing; the
installed metadata of the toolkit (possibly another checkout's, or stale) is then ignored. Entries of
other distributions always come from their installed metadata.
"""

from __future__ import annotations

import functools
import tomllib
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

__all__ = ["DISTRIBUTION", "CONSOLE_SCRIPTS", "EXIT_NOTHING_DONE", "console_main", "group_entry_points",
           "source_pyproject", "toolkit_entry_points"]

#: The distribution name of this toolkit (``[project] name`` in pyproject.toml).
DISTRIBUTION = "chore-toolkit"
#: The entry-point group of console scripts (``[project.scripts]`` in pyproject.toml).
CONSOLE_SCRIPTS = "console_scripts"
#: Exit status of a console script that ran but produced nothing: no view predicted, no frame scored, or
#: the ablation's main row (g) without scores. Bad input is 2.
EXIT_NOTHING_DONE = 1


def _canonical(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def _is_toolkit(ep: EntryPoint) -> bool:
    return ep.dist is not None and _canonical(ep.dist.name) == DISTRIBUTION


def source_pyproject() -> Path | None:
    """The ``pyproject.toml`` of the checkout ``chore_eval`` is imported from, None when installed."""
    path = Path(__file__).resolve().parents[2] / "pyproject.toml"
    return path if path.is_file() else None


@functools.cache
def _source_entries(path: Path, group: str) -> tuple[EntryPoint, ...] | None:
    """The toolkit's entries of ``group`` in ``path``; None when the file is not the toolkit's."""
    try:
        project = tomllib.loads(path.read_text(encoding="utf-8")).get("project", {})
    except (OSError, tomllib.TOMLDecodeError):
        return None
    if project.get("name") != DISTRIBUTION:
        return None
    table = project.get("scripts", {}) if group == CONSOLE_SCRIPTS else \
        project.get("entry-points", {}).get(group, {})
    return tuple(EntryPoint(name=name, value=value, group=group) for name, value in table.items())


def group_entry_points(group: str) -> list[EntryPoint]:
    """Entry points of ``group``: the toolkit's own first (in the order pyproject.toml declares them),
    then those of other distributions sorted by (distribution, name). One entry per name (the first).
    ``ep.load()`` imports the object an entry names."""
    installed = entry_points(group=group)
    own = toolkit_entry_points(group)
    others = sorted((ep for ep in installed if not _is_toolkit(ep)),
                    key=lambda ep: (ep.dist.name if ep.dist is not None else "", ep.name))
    chosen: dict[str, EntryPoint] = {}
    for ep in (*own, *others):
        chosen.setdefault(ep.name, ep)
    return list(chosen.values())


def toolkit_entry_points(group: str) -> tuple[EntryPoint, ...]:
    """The toolkit's own entries of ``group`` (in the order pyproject.toml declares them): the source
    checkout's pyproject.toml, else the installed distribution's metadata."""
    pyproject = source_pyproject()
    own = None if pyproject is None else _source_entries(pyproject, group)
    if own is None:  # an installed toolkit: its metadata is the truth
        own = tuple(ep for ep in entry_points(group=group) if _is_toolkit(ep))
    return own


def toolkit_packages(*groups: str) -> tuple[str, ...]:
    """The top-level packages (sorted) that the toolkit's own entries of ``groups`` live in: the code a
    command of the toolkit runs (e.g. the console scripts' and the methods' packages)."""
    entries = [ep for group in groups for ep in toolkit_entry_points(group)]
    return tuple(sorted({ep.value.split(":")[0].split(".")[0] for ep in entries}))


def console_main(program: str):
    """The ``main(argv) -> int`` of the toolkit's console script ``program`` (e.g. ``chore-prep``), found
    by its entry point so the library does not import the package that provides it. LookupError when no
    such script is declared."""
    for ep in group_entry_points(CONSOLE_SCRIPTS):
        if ep.name == program:
            return ep.load()
    raise LookupError(f"no console script {program!r}: is the toolkit installed (pip install -e .)?")
