"""The three network checkpoints the ablation needs, where they are found, and how they are retrained.

Variants: ``depth-aware`` (rows d–g), ``weak-perspective`` (row b), ``direct-perspective`` (row c).
A checkpoint folder holds, per variant, either ``<variant>.pt`` or a ``chore-train`` run folder
``<variant>/`` (its newest ``checkpoints/step_*.pt`` is used). The reference checkpoints ship with the
package in ``chore_eval/model/checkpoints/``.

**Recipe.** Next to each checkpoint, ``<variant>.provenance.json`` (or ``<variant>.json``) records how
it was made: ``"command"`` is the ``chore-train`` command line (the ``provenance.json`` that
``chore-train`` writes has exactly this key) and ``"prep_command"`` the ``chore-prep`` one; without
``"prep_command"``, the ``"command"`` of ``prep.provenance.json`` in the same folder (the
``provenance.json`` that ``chore-prep`` writes) is used, so the two files the tools write can be
committed as they are. ``--retrain``
runs them again with their paths re-targeted: the ``chore-prep`` input becomes the ablation's dataset
(``--variant all`` enforced, so all three variants come from one set of items) and its output
``OUT/items``; the ``chore-train`` input becomes ``OUT/items`` and its output ``OUT/training/<variant>``.
Every other option (configuration, steps, seed, resolution, point counts) is kept.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chore_eval.common.provenance import file_sha256
from chore_eval.model.variants import DEPTH_AWARE, DIRECT_PERSPECTIVE, WEAK_PERSPECTIVE

VARIANTS = (DEPTH_AWARE, WEAK_PERSPECTIVE, DIRECT_PERSPECTIVE)  # the ablation's order (rows g, b, c)
#: Options ``chore-train --resume`` refuses (the run keeps its configuration); each takes one value.
TRAIN_OVERRIDES = ("--batch", "--points", "--lr", "--precision", "--flip", "--checkpoint-every",
                   "--val-every", "--val-items", "--config", "--variant")
RECIPE_NAMES = ("{variant}.provenance.json", "{variant}.json")
PREP_RECIPE = "prep.provenance.json"


class CheckpointSetError(ValueError):
    """A checkpoint or recipe that cannot be used; the message names the file and what to do."""


def package_checkpoints() -> Path:
    """The folder of the committed reference checkpoints (``chore_eval/model/checkpoints``)."""
    import chore_eval.model

    return Path(chore_eval.model.__file__).resolve().parent / "checkpoints"


def newest_run_checkpoint(run_dir: Path) -> Path | None:
    """The newest ``step_*.pt`` of a ``chore-train`` run folder, None when it has none."""
    from chore_eval.model.checkpoint import list_checkpoints

    found = list_checkpoints(run_dir / "checkpoints")
    return found[-1][1] if found else None


def find_checkpoint(folder: Path, variant: str) -> Path | None:
    """``folder/<variant>.pt``, else the newest checkpoint of the run folder ``folder/<variant>/``."""
    direct = folder / f"{variant}.pt"
    if direct.is_file():
        return direct
    run_dir = folder / variant
    return newest_run_checkpoint(run_dir) if run_dir.is_dir() else None


def checkpoint_variant(path: Path) -> str:
    """The preprocessing variant a checkpoint was trained on (its ``variant`` entry)."""
    from chore_eval.model.checkpoint import load_checkpoint

    state = load_checkpoint(path)
    variant = state.get("variant")
    if variant not in VARIANTS:
        raise CheckpointSetError(f"{path}: the checkpoint names no known variant ({variant!r})")
    return str(variant)


@dataclass(frozen=True)
class Resolved:
    """Where one variant's checkpoint is (None with the reason when it is not there)."""

    variant: str
    path: Path | None
    reason: str = ""
    digest: str = ""


def resolve(folder: Path, variant: str, check_variant: bool = True) -> Resolved:
    """The checkpoint of ``variant`` in ``folder``; a file of another variant is a CheckpointSetError."""
    path = find_checkpoint(folder, variant)
    if path is None:
        return Resolved(variant, None, f"no {variant} checkpoint in {folder} (looked for {variant}.pt and "
                                       f"{variant}/checkpoints/step_*.pt)")
    if check_variant:
        found = checkpoint_variant(path)
        if found != variant:
            raise CheckpointSetError(f"{path}: a {found} checkpoint where the {variant} one was expected")
    return Resolved(variant, path, digest=file_sha256(path))


# ---- recipes -------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Recipe:
    """The recorded ``chore-prep`` and ``chore-train`` argument lists (program names dropped)."""

    variant: str
    prep: tuple[str, ...]
    train: tuple[str, ...]
    source: Path


def _argv(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or len(value) < 2 or not all(isinstance(v, str) for v in value):
        raise CheckpointSetError(f"{where}: expected a command line as a list of strings")
    return tuple(value[1:])  # the program name as recorded (chore-train, train.py, …) is not used


def read_recipe(folder: Path, variant: str) -> Recipe:
    """The recipe next to ``variant``'s checkpoint in ``folder`` (see the module docstring)."""
    for pattern in RECIPE_NAMES:
        path = folder / pattern.format(variant=variant)
        if path.is_file():
            break
    else:
        names = " or ".join(pattern.format(variant=variant) for pattern in RECIPE_NAMES)
        raise CheckpointSetError(f"{folder}: no recipe for the {variant} checkpoint ({names}), so "
                                 "--retrain does not know how it was trained")
    record = _read_json(path)
    if "command" not in record:
        raise CheckpointSetError(f"{path}: a recipe needs 'command' (the chore-train command line)")
    if "prep_command" in record:
        prep, where = record["prep_command"], f"{path} prep_command"
    else:
        shared = folder / PREP_RECIPE
        if not shared.is_file():
            raise CheckpointSetError(f"{path}: no 'prep_command' and no {shared.name} beside it, so "
                                     "--retrain does not know how the items were made")
        prep, where = _read_json(shared).get("command"), f"{shared} command"
    return Recipe(variant, _argv(prep, where), _argv(record["command"], f"{path} command"), path)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CheckpointSetError(f"{path}: unreadable recipe ({exc})") from None
    if not isinstance(record, dict):
        raise CheckpointSetError(f"{path}: a recipe is a JSON object")
    return record


def _option_values(argv: tuple[str, ...], names: tuple[str, ...]) -> list[int]:
    return [i for i, token in enumerate(argv) if token in names]


def retarget(argv: tuple[str, ...], positional: str, output: str, output_flags: tuple[str, ...],
             where: str) -> list[str]:
    """``argv`` with its first argument (the input folder) and the value of ``output_flags`` replaced.
    The recorded commands put the input first, as the README writes them; anything else is refused."""
    if not argv or argv[0].startswith("-"):
        raise CheckpointSetError(f"{where}: the command does not start with its input folder")
    out = [positional, *argv[1:]]
    flags = _option_values(tuple(out), output_flags)
    if len(flags) != 1 or flags[0] + 1 >= len(out):
        raise CheckpointSetError(f"{where}: the command has no single {'/'.join(output_flags)} OUT")
    out[flags[0] + 1] = output
    return out


def set_option(argv: list[str], flag: str, value: str) -> list[str]:
    """``argv`` with ``flag value`` set (replaced where present, appended otherwise)."""
    out = list(argv)
    for i in _option_values(tuple(out), (flag,)):
        if i + 1 < len(out):
            out[i + 1] = value
            return out
    return [*out, flag, value]


def drop_options(argv: list[str], flags: tuple[str, ...]) -> list[str]:
    """``argv`` without the one-value options ``flags`` (and their values)."""
    out, skip = [], False
    for token in argv:
        if skip:
            skip = False
        elif token in flags:
            skip = True
        elif not any(token.startswith(f + "=") for f in flags):
            out.append(token)
    return out


def prep_command(recipe: Recipe, behave_root: Path, items: Path) -> list[str]:
    """The recorded ``chore-prep`` arguments on ``behave_root`` into ``items``, all three variants."""
    argv = retarget(recipe.prep, str(behave_root), str(items), ("-o", "--out"),
                    f"{recipe.source} prep_command")
    return set_option(argv, "--variant", "all")


def train_command(recipe: Recipe, items: Path, run_dir: Path, resume: bool) -> list[str]:
    """The recorded ``chore-train`` arguments on ``items`` into ``run_dir`` (variant enforced);
    ``resume`` continues a run that has checkpoints (its configuration options are then dropped)."""
    argv = retarget(recipe.train, str(items), str(run_dir), ("-o", "--output"), f"{recipe.source} command")
    argv = set_option([token for token in argv if token != "--resume"], "--variant", recipe.variant)
    if resume:
        argv = [*drop_options(argv, TRAIN_OVERRIDES), "--resume"]
    return argv
