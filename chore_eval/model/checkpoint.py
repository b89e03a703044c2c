"""Checkpoints: model, optimiser, scheduler, step, configuration and toolkit version in one file.

Everything stored is a tensor, number, string, list or dict, so ``torch.load(weights_only=True)``
reads it. Files are written atomically (temporary name, then rename), so a killed run never leaves a
half-written checkpoint.

:func:`read_checkpoint` reads a file once into a :class:`Checkpoint` record (variant, rotation target,
configuration, step, seed, weights format, and the stored state); :meth:`Checkpoint.network` builds its
network. The readers (:func:`read_checkpoint`, :func:`load_checkpoint`, the layout as stored, and
:func:`model_from_checkpoint`) also take the CHORE release's
weights: its experiment folder (``experiments/chore-release`` of ``chore-pretrained.zip``; the file is
chosen as the release chooses it, :func:`release_checkpoint_file`) or one of its trainer's ``.tar``
files (``{training_time, epoch, model_state_dict, optimizer_state_dict}``, names prefixed ``module.``).
The format is told by the file's keys; a release file is returned in the toolkit's layout, its weights
renamed by :mod:`chore_eval.model.release_weights` and its configuration that module's
``release_config`` (``weights_format`` ``chore-release``).
"""

from __future__ import annotations

import io
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from chore_eval import __version__
from chore_eval.common.atomic import write_bytes_atomic
from chore_eval.model.config import ChoreConfig, config_from_dict
from chore_eval.model.network import ChoreNet
from chore_eval.model.release_weights import (
    RELEASE_VARIANT,
    ReleaseWeightsError,
    is_release_state,
    release_config,
    release_model_config,
    release_to_toolkit,
    strip_ddp_prefix,
)
from chore_eval.model.variants import DEPTH_AWARE

_NAME = re.compile(r"^step_(\d{7,})\.pt$")
#: The release trainer's file names: ``checkpoint_{h}h:{m}m:{s}s_{training seconds}.tar``.
_RELEASE_NAME = re.compile(r"^checkpoint_\d+h:\d+m:\d+s_(\d+(?:\.\d*)?(?:[eE][+-]?\d+)?)\.tar$")


class CheckpointError(ValueError):
    """A checkpoint that cannot be read; the message names the file."""


@dataclass(frozen=True)
class Checkpoint:
    """One checkpoint, read once (:func:`read_checkpoint`).

    ``path``: the file read (for a release experiment folder, the ``.tar`` chosen from it);
    ``config``: its configuration; ``variant``: the variant it records (:data:`DEFAULT_VARIANT` when it
    records none); ``step`` and ``seed``: its training step and seed (None when not recorded, e.g. the
    release's files); ``state``: everything stored, in the toolkit's layout (``model``: the weights,
    ``config``: the configuration as stored, ``optimizer``, ``scheduler``, ``total_steps``, ...).
    """

    path: Path
    config: ChoreConfig
    variant: str
    step: int | None
    seed: int | None
    state: dict[str, Any]

    @property
    def rotation_target(self) -> str:
        """What its rotation head predicts: "pca" or "matrix" (``config.train.rotation_target``)."""
        return self.config.train.rotation_target

    @property
    def weights_format(self) -> str:
        """Where its weights came from: "toolkit" or "chore-release" (``config.weights_format``)."""
        return self.config.weights_format

    def network(self, device: str | torch.device = "cpu") -> ChoreNet:
        """Its network with its weights (strict), in eval mode, on ``device``; CheckpointError naming the
        file when configuration and weights do not match."""
        try:
            model = ChoreNet(self.config.model)
        except (ValueError, TypeError) as exc:
            raise CheckpointError(f"{self.path}: not a valid configuration ({exc})") from None
        weights = self.state["model"]
        if not isinstance(weights, dict):
            raise CheckpointError(f"{self.path}: its weights are {_holds(weights)}, not a state dict")
        problem = _strict_mismatch(model, weights)
        if problem:
            raise CheckpointError(f"{self.path}: configuration and weights do not match ({problem})")
        model.load_state_dict(weights)
        return model.to(device).eval()


#: The variant of a checkpoint that records none (the toolkit's first files were all depth-aware).
DEFAULT_VARIANT = DEPTH_AWARE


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


def _val_min_choice(experiment: Path) -> str | None:
    """The checkpoint file name the experiment's ``val_min=*`` file records (the release's trainer
    writes ``np.save`` of [epoch, validation loss, file name]), or None when there is none."""
    files = sorted(experiment.glob("val_min=*"))
    if not files:
        return None
    if len(files) > 1:
        names = ", ".join(f.name for f in files)
        raise CheckpointError(f"{experiment}: {len(files)} val_min files ({names}); the release keeps one, "
                              "naming the checkpoint to use: remove the others")
    try:
        record = np.load(files[0], allow_pickle=False)
        return str(record[2])
    except Exception as exc:  # not an .npy, an object array, too short
        raise CheckpointError(f"{files[0]}: not the release's val_min record [epoch, loss, checkpoint file] "
                              f"({type(exc).__name__}: {exc})") from None


def release_checkpoint_file(folder: str | Path) -> Path:
    """The ``.tar`` the CHORE release's trainer and generator load from an experiment folder
    (``experiments/<name>``, or its ``checkpoints`` folder): the file under ``checkpoints/`` that the
    folder's ``val_min=*`` record names, when that file exists, else the one with the longest training
    time ``t`` of ``checkpoint_{h}h:{m}m:{s}s_{t}.tar``. Raises CheckpointError naming the folder."""
    folder = Path(folder)
    experiment, checkpoints = folder, folder / "checkpoints"
    if not checkpoints.is_dir() and folder.name == "checkpoints":
        experiment, checkpoints = folder.parent, folder
    found = sorted((float(m.group(1)), p.name) for p in checkpoints.glob("*.tar")
                   if (m := _RELEASE_NAME.match(p.name))) if checkpoints.is_dir() else []
    if not found:
        raise CheckpointError(f"{folder}: a folder with no checkpoint (expected the CHORE release's "
                              "checkpoints/checkpoint_{h}h:{m}m:{s}s_{t}.tar, or pass a .pt/.tar file)")
    chosen = _val_min_choice(experiment)
    if chosen is not None and (checkpoints / chosen).is_file():
        return checkpoints / chosen
    return checkpoints / found[-1][1]


def checkpoint_file(path: str | Path) -> Path:
    """The file a checkpoint argument means: ``path`` itself, or for a folder the release's choice
    (:func:`release_checkpoint_file`). Raises CheckpointError when there is none."""
    path = Path(path)
    if path.is_dir():
        return release_checkpoint_file(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint")
    return path


def _holds(state: Any) -> str:
    """A few words on what a loaded object is, for error messages."""
    if not isinstance(state, dict):
        return f"a {type(state).__name__}"
    keys = sorted(map(str, state))
    return f"a dict of {len(keys)} keys ({', '.join(keys[:5])}{', …' if len(keys) > 5 else ''})"


def _from_release(state: dict[str, Any], path: Path) -> dict[str, Any]:
    """A release trainer file in the toolkit's checkpoint layout (weights renamed, the release's
    configuration, its variant; ``release`` records epoch, training time and the file)."""
    weights = state["model_state_dict"]
    if not isinstance(weights, dict) or not is_release_state(strip_ddp_prefix(weights)):
        raise CheckpointError(f"{path}: has 'model_state_dict' but not the CHORE release network's weights "
                              f"(holds {_holds(weights)})")
    try:
        stripped = strip_ddp_prefix(weights)
        model = release_model_config(stripped)
        mapped = release_to_toolkit(stripped, model)
        config = release_config(model)
    except (ReleaseWeightsError, ValueError) as exc:
        raise CheckpointError(f"{path}: not the CHORE release network's weights: {exc}") from None
    return {"model": mapped, "config": config.to_dict(), "variant": RELEASE_VARIANT,
            "release": {"file": str(path), "epoch": state.get("epoch"),
                        "training_time": state.get("training_time")}}


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True`` (a toolkit ``.pt``, a CHORE release ``.tar`` or
    experiment folder: the module docstring); raises CheckpointError naming the file."""
    path = checkpoint_file(path)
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
    if isinstance(state, dict) and "model" in state and "config" in state:
        return state
    if isinstance(state, dict) and "model_state_dict" in state:
        return _from_release(state, path)
    raise CheckpointError(f"{path}: not a CHORE checkpoint (a toolkit checkpoint has 'model' and 'config', "
                          f"a CHORE release one 'model_state_dict'; this holds {_holds(state)})")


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


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> Checkpoint:
    """The :class:`Checkpoint` of a file (or a release experiment folder), read once with
    :func:`load_checkpoint`; CheckpointError naming the file when it or its configuration cannot be
    read."""
    file = checkpoint_file(path)
    state = load_checkpoint(file, map_location=map_location)
    try:
        config = config_from_dict(state["config"])
    except (ValueError, TypeError, AttributeError, KeyError) as exc:
        raise CheckpointError(f"{file}: not a valid configuration ({exc})") from None
    return Checkpoint(path=file, config=config, variant=str(state.get("variant") or DEFAULT_VARIANT),
                      step=_integer(state.get("step")), seed=_integer(state.get("seed")), state=state)


def _integer(value: Any) -> int | None:
    """A stored step or seed as an int (None when absent or not an integer)."""
    return value if isinstance(value, int) else None


def model_from_checkpoint(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[ChoreNet, ChoreConfig]:
    """The network of a checkpoint (eval mode, on ``device``) and its configuration. The file is read
    onto the CPU (the release's tensors were saved on ``cuda:0``) and the network then moved."""
    checkpoint = read_checkpoint(path, map_location="cpu")
    return checkpoint.network(device), checkpoint.config


def _names(names: list[str]) -> str:
    return ", ".join(names[:3]) + (", …" if len(names) > 3 else "")


def _strict_mismatch(model: torch.nn.Module, weights: dict[str, Any]) -> str:
    """What keeps ``weights`` from a strict load into ``model`` (counts and the first names), or ''."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(weights))
    unexpected = sorted(set(weights) - set(expected))
    shapes = sorted(k for k in set(expected) & set(weights)
                    if not isinstance(weights[k], torch.Tensor) or weights[k].shape != expected[k].shape)
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing keys: {_names(missing)}")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected keys: {_names(unexpected)}")
    if shapes:
        first = shapes[0]
        got = getattr(weights[first], "shape", type(weights[first]).__name__)
        problems.append(f"{len(shapes)} shape mismatches: {_names(shapes)} "
                        f"({first} is {tuple(got)}, the network's {tuple(expected[first].shape)})")
    return "; ".join(problems)
