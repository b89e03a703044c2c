"""Checkpoints: model, optimiser, scheduler, step, configuration and toolkit version in one file.

Everything stored is a tensor, number, string, list or dict, so ``torch.load(weights_only=True)``
reads it. Files are written atomically (temporary name, then rename), so a killed run never leaves a
half-written checkpoint.
"""

from __future__ import annotations

import io
import pickle
import re
from pathlib import Path
from typing import Any

import torch

from chore_eval import __version__
from chore_eval.common.atomic import write_bytes_atomic
from chore_eval.model.config import ChoreConfig, config_from_dict
from chore_eval.model.network import ChoreNet

_NAME = re.compile(r"^step_(\d{7,})\.pt$")


class CheckpointError(ValueError):
    """A checkpoint that cannot be read; the message names the file."""


def checkpoint_path(folder: str | Path, step: int) -> Path:
    return Path(folder) / f"step_{step:07d}.pt"


def write_torch_atomic(path: str | Path, obj: Any) -> Path:
    """``torch.save`` of ``obj`` to ``path``, atomically, in bytes that depend on ``obj`` only: saved to a
    path, torch names the zip archive's folder after the file (here a random temporary name); in memory
    it names it ``archive``."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    write_bytes_atomic(path, buffer.getvalue())
    return Path(path)


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> Path:
    """Write ``state`` (plus the toolkit version) to ``path`` atomically."""
    return write_torch_atomic(path, {**state, "toolkit_version": __version__})


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; raises CheckpointError naming the file."""
    path = Path(path)
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except pickle.UnpicklingError as exc:  # a foreign pickle: torch's advice to unpickle it is not ours
        raise CheckpointError(f"{path}: not a readable checkpoint (refused by the weights-only unpickler: "
                              f"{_unpickler_reason(exc)})") from None
    except Exception as exc:  # corrupt file, …
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: "
                              f"{' '.join(str(exc).split())})") from None
    if not isinstance(state, dict) or "model" not in state or "config" not in state:
        raise CheckpointError(f"{path}: not a CHORE checkpoint (needs 'model' and 'config')")
    return state


def _unpickler_reason(exc: Exception) -> str:
    """The unpickler's own reason from torch's message ("Unsupported operand 149", "Unsupported global:
    ..."), without its advice to load the file with ``weights_only=False``."""
    text = str(exc)
    marker = "WeightsUnpickler error:"
    reason = text.split(marker, 1)[1].split("Check the documentation", 1)[0] if marker in text else \
        text.splitlines()[0] if text else type(exc).__name__
    return " ".join(reason.split())


def list_checkpoints(folder: str | Path) -> list[tuple[int, Path]]:
    """(step, path) of the ``step_*.pt`` files in ``folder``, in step order."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return sorted(found)


def prune_checkpoints(folder: str | Path, keep: int) -> None:
    """Delete all but the newest ``keep`` step checkpoints."""
    for _, path in list_checkpoints(folder)[:-keep] if keep > 0 else []:
        path.unlink(missing_ok=True)


def model_from_checkpoint(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[ChoreNet, ChoreConfig]:
    """The network of a checkpoint (eval mode, on ``device``) and its configuration."""
    state = load_checkpoint(path, map_location=device)
    try:
        config = config_from_dict(state["config"])
        model = ChoreNet(config.model)
        model.load_state_dict(state["model"])
    except (ValueError, RuntimeError, TypeError) as exc:
        raise CheckpointError(f"{path}: configuration and weights do not match ({exc})") from None
    return model.to(device).eval(), config
