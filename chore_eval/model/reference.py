"""The committed reference checkpoints: ``tiny`` networks, and their recipe.

Files (package data, ``chore_eval/model/checkpoints/``), each ``<name>.pt``:

- ``depth-aware``, ``direct-perspective`` and ``weak-perspective``: one network per preprocessing
  variant, all trained alike on the same 752 items (the ablation's checkpoints before the -1008 ones);
- ``depth-aware-1008`` (:data:`FITTER_CHECKPOINT`, the CHORE fitter's default network): the
  depth-aware recipe on four times the data (1 008 sequences, of which the first 252 are the others'
  dataset; the same test split held out), 15 000 steps in two commands (10 000, then resumed).
- ``direct-perspective-1008`` and ``weak-perspective-1008`` (:data:`ALIKE_1008`): the same data, steps,
  seed, schedule and augmentation as ``depth-aware-1008`` on another variant, so that the variant is the
  only difference; with ``depth-aware-1008`` they are the ablation's networks (:data:`ABLATION_NAMES`).
- ``depth-aware-1008-tuned`` (:data:`TUNED_1008`, optional): ``depth-aware-1008`` fine-tuned on its
  own training items for 5 000 more steps (``chore-train --init``, a fresh Adam at 3e-4). Not the
  default: on 296 held-out views its bodies are better and its objects not
  (``reports/chore_fitter/comparison/heldout/tuned/``).

A file holds the network's weights stored as float16 (about 2 MB; the largest change of any field this
causes is stated in ``recipe.json``), its configuration, variant, seed and step. No optimiser state:
they are for inference (``ChorePredictor.from_checkpoint``), not for resuming. ``recipe.json`` holds
the commands that made each checkpoint's data and trained it, the measured training time and the
held-out numbers; ``python -m chore_eval.model.reference retrain`` runs those commands again into a work
folder, as resumable stages (:func:`retrain`; its state in ``WORK/state.json``).

Usage::

    path = reference_checkpoint("depth-aware")        # raises ReferenceError naming the file if missing
    python -m chore_eval.model.reference export RUN/checkpoints/step_0008000.pt depth-aware
    python -m chore_eval.model.reference retrain WORK [--checkpoints depth-aware,...] [--dry-run]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from chore_eval.common.stages import CommandRunner, Stage, StageRunner, command_line, run_command, run_console
from chore_eval.model.checkpoint import list_checkpoints, read_checkpoint, write_torch_atomic
from chore_eval.model.variants import DEPTH_AWARE, DIRECT_PERSPECTIVE, VARIANTS, WEAK_PERSPECTIVE

#: Folder of the committed reference checkpoints (package data).
REFERENCE_DIR = Path(__file__).resolve().parent / "checkpoints"
RECIPE_FILE = REFERENCE_DIR / "recipe.json"
#: The CHORE fitter's default network (depth-aware variant).
FITTER_CHECKPOINT = "depth-aware-1008"
#: Networks trained exactly like :data:`FITTER_CHECKPOINT` on another variant.
ALIKE_1008 = ("direct-perspective-1008", "weak-perspective-1008")
#: The ablation's network per variant: the three trained alike on the 1 008-sequence set.
ABLATION_NAMES = {DEPTH_AWARE: FITTER_CHECKPOINT, DIRECT_PERSPECTIVE: ALIKE_1008[0],
                  WEAK_PERSPECTIVE: ALIKE_1008[1]}
#: :data:`FITTER_CHECKPOINT` fine-tuned 5 000 steps more (``--chore-checkpoint``; not the default).
TUNED_1008 = "depth-aware-1008-tuned"
#: The reference checkpoints, one file per name, in the order ``retrain`` makes them (a fine-tuned
#: network after the one it starts from).
REFERENCE_NAMES = (*VARIANTS, FITTER_CHECKPOINT, *ALIKE_1008, TUNED_1008)
STORAGE_DTYPE = torch.float16  # 10 mantissa bits: weight rounding far below the fields' errors
#: ``retrain``'s state file in its work folder (:class:`~chore_eval.common.stages.StageRunner`).
STATE_FILE = "state.json"
#: Rough seconds for the progress lines' estimate only: a data command, and a training step
#: (``recipe.json``: 7 202 s for the depth-aware network's 10 000 steps on 2 shared cores).
PRIOR_SECONDS = {"data": 900.0, "train": 0.72}


class ReferenceError(FileNotFoundError):
    """A reference checkpoint or the recipe is missing; the message names the file."""


class RecipeError(ValueError):
    """A recipe that is not valid JSON of the expected layout, or runs a command that is not the
    toolkit's own; the message names the file (and the command)."""


#: ``python -m`` modules a recipe may run besides the modules of the toolkit's console scripts.
RECIPE_MODULES = ("chore_eval.model.reference",)


def reference_path(name: str) -> Path:
    """Where the package keeps the reference checkpoint ``name`` (one of :data:`REFERENCE_NAMES`),
    whether or not the file is there."""
    if name not in REFERENCE_NAMES:
        raise ValueError(f"unknown reference checkpoint {name!r}; choose one of {list(REFERENCE_NAMES)}")
    return REFERENCE_DIR / f"{name}.pt"


def reference_checkpoint(name: str = DEPTH_AWARE) -> Path:
    """Path of the committed reference checkpoint ``name`` (one of :data:`REFERENCE_NAMES`)."""
    path = reference_path(name)
    if not path.is_file():
        raise ReferenceError(f"{path}: no committed {name} reference checkpoint "
                             f"(make one with `python -m chore_eval.model.reference retrain`)")
    return path


def export_checkpoint(source: str | Path, destination: str | Path,
                      dtype: torch.dtype = STORAGE_DTYPE) -> Path:
    """Write the inference part of training checkpoint ``source`` to ``destination`` (atomically):
    weights cast to ``dtype`` (floating tensors only), configuration, variant, seed and step; the bytes
    depend on these only (:func:`~chore_eval.model.checkpoint.write_torch_atomic`)."""
    checkpoint = read_checkpoint(source)
    state = checkpoint.state
    weights = {k: v.to(dtype) if v.is_floating_point() else v for k, v in state["model"].items()}
    slim = {"model": weights, "config": state["config"], "variant": checkpoint.variant,
            "seed": checkpoint.seed, "step": checkpoint.step, "total_steps": state.get("total_steps"),
            "toolkit_version": state.get("toolkit_version"), "weights_dtype": str(dtype).split(".")[-1]}
    return write_torch_atomic(destination, slim)


def recipe_programs() -> tuple[set[str], set[str]]:
    """(console scripts, ``python -m`` modules) a recipe may run: the toolkit's own console scripts
    (``chore-synth``, ``chore-prep``, ``chore-train``, ``chore-eval``, ``chore-body``), their modules, and
    :data:`RECIPE_MODULES`."""
    from chore_eval.common.plugins import CONSOLE_SCRIPTS, toolkit_entry_points

    scripts = toolkit_entry_points(CONSOLE_SCRIPTS)
    return {ep.name for ep in scripts}, {ep.value.split(":")[0] for ep in scripts} | set(RECIPE_MODULES)


def check_recipe_line(line: str, path: str | Path) -> None:
    """RecipeError unless the recipe line ``line`` runs one of :func:`recipe_programs` (a console script,
    or ``python -m MODULE``): a recipe beside a checkpoint someone sent must not run anything else."""
    scripts, modules = recipe_programs()
    try:
        words = shlex.split(line)
    except ValueError as exc:
        raise RecipeError(f"{path}: cannot parse the command {line!r} ({exc})") from None
    if words and (words[0] in scripts or (words[0] == "python" and len(words) > 2 and words[1] == "-m"
                                          and words[2] in modules)):
        return
    raise RecipeError(f"{path}: refused the command {line!r}: a recipe may only run the toolkit's own "
                      f"commands ({', '.join(sorted(scripts))}, or python -m one of "
                      f"{', '.join(sorted(modules))})")


def read_recipe(path: str | Path = RECIPE_FILE) -> dict[str, Any]:
    """The recipe: ``{"data": [commands], "checkpoints": {variant: {"train": [commands], ...}}}``, every
    command checked by :func:`check_recipe_line` (RecipeError names the file and the command)."""
    path = Path(path)
    if not path.is_file():
        raise ReferenceError(f"{path}: no recipe for the reference checkpoints")
    try:
        recipe = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise RecipeError(f"{path}: not valid JSON ({exc})") from None
    try:
        lines = [*recipe.get("data", []), *(line for entry in recipe.get("checkpoints", {}).values()
                                            for key in ("data", "train") for line in entry.get(key, []))]
    except AttributeError:
        raise RecipeError(f"{path}: expected {{'data': [commands], 'checkpoints': {{name: {{'train': "
                          "[commands]}}}}}}") from None
    for line in lines:
        if not isinstance(line, str):
            raise RecipeError(f"{path}: a command is {type(line).__name__}, expected a string")
        check_recipe_line(line, path)
    return recipe


def _entries(names: tuple[str, ...], recipe: dict[str, Any]) -> list[dict[str, Any]]:
    """The recipe's entries for ``names``; ValueError naming any the recipe lacks."""
    unknown = [n for n in names if n not in recipe["checkpoints"]]
    if unknown:
        raise ValueError(f"the recipe has no checkpoint for {unknown}")
    return [recipe["checkpoints"][n] for n in names]


def _commands(lines: list[str], work: str | Path) -> list[list[str]]:
    """Recipe lines as argument lists, ``{work}`` replaced by ``work`` and ``python`` by this interpreter."""
    commands = [[part.replace("{work}", str(work)) for part in shlex.split(line)] for line in lines]
    return [[sys.executable, *c[1:]] if c[0] == "python" else c for c in commands]


def data_commands(work: str | Path, names: tuple[str, ...] = REFERENCE_NAMES,
                  recipe: dict[str, Any] | None = None) -> list[list[str]]:
    """The commands that make the data of the checkpoints ``names``, each distinct line once, in order:
    a checkpoint's own ``data`` list, else the recipe's shared one."""
    recipe = read_recipe() if recipe is None else recipe
    lines = (line for e in _entries(names, recipe) for line in e.get("data", recipe["data"]))
    return _commands(list(dict.fromkeys(lines)), work)


def train_commands(work: str | Path, name: str, recipe: dict[str, Any] | None = None) -> list[list[str]]:
    """Checkpoint ``name``'s training and export commands (export to ``{work}/checkpoints/<name>.pt``)."""
    recipe = read_recipe() if recipe is None else recipe
    return _commands(_entries((name,), recipe)[0]["train"], work)


def recipe_commands(work: str | Path, names: tuple[str, ...] = REFERENCE_NAMES,
                    recipe: dict[str, Any] | None = None) -> list[list[str]]:
    """Everything ``retrain`` runs for ``names``: :func:`data_commands`, then each checkpoint's
    :func:`train_commands`."""
    recipe = read_recipe() if recipe is None else recipe
    return [*data_commands(work, names, recipe), *(c for n in names for c in train_commands(work, n, recipe))]


def _resumable(command: list[str]) -> list[str] | None:
    """``command`` made safe to run again: a finished ``chore-synth`` is skipped (None); a ``chore-train``
    whose run folder holds checkpoints continues with ``--resume`` (and the command's ``--steps``, so a
    recipe may extend a run), or is skipped once its newest checkpoint has reached those steps;
    ``chore-prep`` resumes by itself."""
    module = command[2] if len(command) > 2 and command[1] == "-m" else ""
    if module == "chore_eval.cli.synth" and (Path(command[3]) / "split.json").is_file():
        return None
    if module == "chore_eval.cli.train":
        out = Path(command[command.index("-o") + 1])
        existing = list_checkpoints(out / "checkpoints")
        if existing:
            steps = command[command.index("--steps"):][:2] if "--steps" in command else []
            if steps and existing[-1][0] >= int(steps[1]):
                return None
            return [command[0], "-m", module, command[3], "-o", str(out), "--resume", *steps]
    return command


@dataclass(frozen=True)
class RetrainStage:
    """One stage of ``retrain``: its commands, the stages it reads (its data, and the checkpoint a
    fine-tuning starts from) and what it makes."""

    commands: list[list[str]]
    reads: tuple[str, ...]
    output: Path


def retrain_plan(work: str | Path, names: tuple[str, ...] = REFERENCE_NAMES,
                 recipe: dict[str, Any] | None = None) -> dict[str, RetrainStage]:
    """The stages of ``retrain`` by name, in running order: one ``data/<folder>`` per :func:`data_commands`
    line (the folder it writes, relative to ``work``), then one ``train/<name>`` per checkpoint (its
    :func:`train_commands`, reading its data stages and, for a fine-tuning (``--init
    {work}/checkpoints/<other>.pt``), ``train/<other>``; making ``work/checkpoints/<name>.pt``)."""
    recipe = read_recipe() if recipe is None else recipe
    plan: dict[str, RetrainStage] = {}
    data_stage: dict[str, str] = {}  # command line → its stage
    for command in data_commands(work, names, recipe):
        target = _data_target(command)
        name = "data/" + Path(os.path.relpath(target, work)).as_posix()
        name = name if name not in plan else f"{name}#{len(plan) + 1}"
        plan[name] = RetrainStage([command], (), target)
        data_stage[shlex.join(command)] = name
    for checkpoint in names:
        commands = train_commands(work, checkpoint, recipe)
        reads = tuple(data_stage[shlex.join(c)] for c in data_commands(work, (checkpoint,), recipe))
        reads += tuple(f"train/{n}" for n in _init_names(commands, work) if f"train/{n}" in plan)
        output = Path(work) / "checkpoints" / f"{checkpoint}.pt"
        plan[f"train/{checkpoint}"] = RetrainStage(commands, reads, output)
    return plan


def _init_names(commands: list[list[str]], work: str | Path) -> list[str]:
    """The reference checkpoints that ``commands`` fine-tune from (``--init WORK/checkpoints/<name>.pt``)."""
    folder = Path(work) / "checkpoints"
    return [Path(c[c.index("--init") + 1]).stem for c in commands
            if "--init" in c[:-1] and Path(c[c.index("--init") + 1]).parent == folder]


def _data_target(command: list[str]) -> Path:
    """The folder a data command writes: the one after ``-o``, else its first argument."""
    if "-o" in command[:-1]:
        return Path(command[command.index("-o") + 1])
    first = 3 if len(command) > 3 and command[1] == "-m" else 1
    return Path(command[min(first, len(command) - 1)])


def run_resumable(runner: CommandRunner, commands: list[list[str]]) -> str:
    """Run each of ``commands`` made safe to run again (``_resumable``) with ``runner``; a note of
    what was skipped."""
    skipped = 0
    for command in commands:
        resumable = _resumable(command)
        if resumable is None:
            skipped += 1
            continue
        run_command(runner, resumable[0], resumable[1:])
    return f"{skipped} of {len(commands)} commands had finished" if skipped else ""


def retrain(work: str | Path, names: tuple[str, ...] = REFERENCE_NAMES, dry_run: bool = False,
            runner: CommandRunner = run_console, recipe: dict[str, Any] | None = None) -> None:
    """Run the recipe's commands for ``names`` into ``work``, one stage of :func:`retrain_plan` at a time on
    a :class:`~chore_eval.common.stages.StageRunner` (state in ``work/state.json``): a re-run skips a
    stage that finished with the same commands (and, for training, the same data stages' fingerprints) and
    continues the others where they stopped (``_resumable``). ``dry_run``: print the commands it would
    run and write nothing. StageError (a ValueError) names a stage that failed."""
    work = Path(work)
    plan = retrain_plan(work, names, recipe)
    stage_runner = StageRunner(work / STATE_FILE, "retrain", prior_seconds=PRIOR_SECONDS,
                               stop_on_failure=True)
    stage_runner.load()
    stages = [_retrain_stage(name, step, stage_runner, runner) for name, step in plan.items()]
    if dry_run:
        _print_plan(plan, stages, stage_runner)
        return
    work.mkdir(parents=True, exist_ok=True)
    stage_runner.run(stages)


def _retrain_stage(name: str, step: RetrainStage, stage_runner: StageRunner, runner: CommandRunner) -> Stage:
    """The stage ``name`` of :func:`retrain_plan` (its fingerprint: its commands and its data stages')."""
    def inputs() -> dict[str, Any]:
        data = {n: stage_runner.recorded_fingerprint(n) for n in step.reads}
        return {"commands": step.commands, "data": data}

    training = name.startswith("train/")
    units = training_steps(step.commands) if training else 1
    return Stage(name, "train" if training else "data", units, inputs,
                 lambda: run_resumable(runner, step.commands), step.output, depends=step.reads)


def _print_plan(plan: dict[str, RetrainStage], stages: list[Stage], stage_runner: StageRunner) -> None:
    """Print the commands a run would run: ``# NAME: finished`` for a stage it would skip (one whose data
    stages would run again does not count), else each command left to run (``_resumable``)."""
    pending: set[str] = set()
    for stage, step in zip(stages, plan.values(), strict=True):
        if not pending.intersection(step.reads) and stage_runner.finished(stage):
            print(f"# {stage.name}: finished", flush=True)
            continue
        pending.add(stage.name)
        for command in filter(None, map(_resumable, step.commands)):
            print(command_line(command[0], command[1:]), flush=True)


def training_steps(commands: list[list[str]]) -> int:
    """The most training steps any of ``commands`` names with ``--steps`` (1 when none does)."""
    return max((int(c[c.index("--steps") + 1]) for c in commands if "--steps" in c[:-1]
                and c[c.index("--steps") + 1].isdigit()), default=1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m chore_eval.model.reference", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    export = sub.add_parser("export", help="write a training checkpoint's weights as a reference checkpoint")
    export.add_argument("source", type=Path, help="training checkpoint (RUN/checkpoints/step_*.pt)")
    export.add_argument("destination", help="a reference name (writes the package's file) or a .pt path")
    again = sub.add_parser("retrain", help="run the recorded recipe into a work folder")
    again.add_argument("work", type=Path, help="folder for the data, items, runs and checkpoints")
    again.add_argument("--checkpoints", default=",".join(REFERENCE_NAMES),
                       help=f"comma-separated reference checkpoints to retrain (default: all of "
                            f"{','.join(REFERENCE_NAMES)})")
    again.add_argument("--dry-run", action="store_true", help="print the commands without running them")
    args = parser.parse_args(argv)
    try:
        if args.command == "export":
            dest = (reference_path(args.destination) if args.destination in REFERENCE_NAMES
                    else Path(args.destination))
            print(export_checkpoint(args.source, dest))
        else:
            retrain(args.work, tuple(n for n in args.checkpoints.split(",") if n), args.dry_run)
    except (ReferenceError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
