"""The three network checkpoints the ablation needs, and where they are found.

Variants: ``depth-aware`` (rows d–g), ``weak-perspective`` (row b), ``direct-perspective`` (row c).
A checkpoint folder holds, per variant, ``<name>.pt`` with the variant's reference name
(:data:`chore_eval.model.reference.ABLATION_NAMES`, e.g. ``weak-perspective-1008.pt``), else
``<variant>.pt``, else a ``chore-train`` run folder ``<variant>/`` (its newest ``checkpoints/step_*.pt``);
the first found is used. The reference checkpoints ship with the package
(:data:`chore_eval.model.reference.REFERENCE_DIR`), next to ``recipe.json``, the commands that made
them; ``--retrain`` runs that recipe's entries of the reference names
(:func:`chore_eval.model.reference.recipe_commands`) into ``OUT/training`` and uses the checkpoints it
exports to ``OUT/training/checkpoints/``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from chore_eval.common.provenance import file_sha256
from chore_eval.model.reference import ABLATION_NAMES, REFERENCE_DIR
from chore_eval.model.variants import DEPTH_AWARE, DIRECT_PERSPECTIVE, WEAK_PERSPECTIVE

#: The checkpoint variants the ablation needs, in its order (rows g, b, c).
ABLATION_VARIANTS = (DEPTH_AWARE, WEAK_PERSPECTIVE, DIRECT_PERSPECTIVE)


class CheckpointSetError(ValueError):
    """A checkpoint that cannot be used; the message names the file."""


def newest_run_checkpoint(run_dir: Path) -> Path | None:
    """The newest ``step_*.pt`` of a ``chore-train`` run folder, None when it has none."""
    from chore_eval.model.checkpoint import list_checkpoints

    found = list_checkpoints(run_dir / "checkpoints")
    return found[-1][1] if found else None


def checkpoint_stems(variant: str) -> tuple[str, str]:
    """The names a checkpoint of ``variant`` goes by, in the order they are looked for: its reference
    name (:data:`ABLATION_NAMES`), then the variant's own."""
    return ABLATION_NAMES[variant], variant


def find_checkpoint(folder: Path, variant: str) -> Path | None:
    """``folder/<ABLATION_NAMES[variant]>.pt``, else ``folder/<variant>.pt``, else the newest checkpoint
    of the run folder ``folder/<variant>/``."""
    for stem in checkpoint_stems(variant):
        if (folder / f"{stem}.pt").is_file():
            return folder / f"{stem}.pt"
    run_dir = folder / variant
    return newest_run_checkpoint(run_dir) if run_dir.is_dir() else None


@dataclass(frozen=True)
class Resolved:
    """Where one variant's checkpoint is (None with the reason when it is not there), its SHA-256 and
    the training steps it records (None when it records none)."""

    variant: str
    path: Path | None
    reason: str = ""
    digest: str = ""
    steps: int | None = None


def resolve(folder: Path, variant: str) -> Resolved:
    """The checkpoint of ``variant`` in ``folder``; a file of another variant is a CheckpointSetError."""
    from chore_eval.model.checkpoint import read_checkpoint

    path = find_checkpoint(folder, variant)
    if path is None:
        return Resolved(variant, None, f"no {variant} checkpoint in {folder} (looked for "
                                       f"{ABLATION_NAMES[variant]}.pt, {variant}.pt and "
                                       f"{variant}/checkpoints/step_*.pt)")
    checkpoint = read_checkpoint(path)
    found = checkpoint.variant
    if found not in ABLATION_VARIANTS:
        raise CheckpointSetError(f"{path}: the checkpoint names no known variant ({found!r})")
    if found != variant:
        raise CheckpointSetError(f"{path}: a {found} checkpoint where the {variant} one was expected")
    return Resolved(variant, path, digest=file_sha256(path), steps=checkpoint.step)


def training_note(resolved: Resolved, reference: Resolved | None) -> str:
    """A sentence for a row whose checkpoint trained fewer steps than the reference (row g's) one: its
    differences to g then mix the variant's effect with the shorter training. '' otherwise."""
    if reference is None or resolved.steps is None or reference.steps is None \
            or resolved.steps >= reference.steps:
        return ""
    return (f"its {resolved.variant} checkpoint trained {resolved.steps} steps, row g's {reference.variant} "
            f"one {reference.steps}: the difference to g mixes the variant with the shorter training and "
            "favours g")


def default_folder() -> Path:
    """The committed reference checkpoints' folder."""
    return REFERENCE_DIR
