"""Methods that ``chore-eval run --method NAME`` runs over a BEHAVE-format dataset, and their registry.

A method is a function ``run(frame, kinect, context) -> {"person": {...}, "obj": {...} or None}`` that
predicts one view of one frame in that view's colour camera frame (the dicts are those of
:func:`chore_eval.behave.predictions.write_prediction`). A method is a :class:`MethodSpec` registered
under its name in the entry-point group :data:`METHOD_GROUP` (``chore_eval.methods``), so any package
adds one without editing this library; ``baselines`` declares its two in the toolkit's
``pyproject.toml``::

    [project.entry-points."chore_eval.methods"]
    phosa = "baselines.methods:PHOSA"

where ``baselines/methods.py`` has ``PHOSA = MethodSpec(run=run_phosa, help=..., add_arguments=...)``
(see :mod:`chore_eval.common.plugins` for how a source checkout's own entries are found).

Built in: ``mocap``, the simulated or real FrankMocap output of each view (``k<view>.mocap.ply`` when
present, else ``k<view>.mocap.json`` posed with the body model): human only, the paper's Table 2 baseline.
"""

from __future__ import annotations

import argparse
import functools
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave import BehaveFormatError, BehaveRoot, FrameRef, ViewCalibration, read_mesh, read_mocap
from chore_eval.behave.predictions import write_prediction
from chore_eval.common.parallel import parallel_map
from chore_eval.common.plugins import group_entry_points

#: The entry-point group methods are registered in.
METHOD_GROUP = "chore_eval.methods"


@dataclass
class RunContext:
    """What a method may use besides the frame: the dataset, the view's calibration, the command-line
    options (a dict of every ``chore-eval run`` option) and a generator seeded for this frame and view."""

    root: BehaveRoot
    calibration: ViewCalibration
    options: dict[str, Any]
    rng: np.random.Generator


@dataclass(frozen=True)
class MethodSpec:
    """A registered method: its per-view function, a one-line help, optional extra CLI options."""

    run: Callable[[FrameRef, int, RunContext], dict[str, Any]]
    help: str = ""
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None


# ---- the built-in FrankMocap method ------------------------------------------------------------------

@functools.lru_cache(maxsize=4)
def _body_model(name: str, gender: str, model_dir: str | None):
    from chore_eval.body import load_body_model

    return load_body_model(model=name, gender=gender, model_dir=model_dir)


def run_mocap(frame: FrameRef, kinect: int, context: RunContext) -> dict[str, Any]:
    """The view's FrankMocap estimate as a human-only prediction.

    The mesh is ``k<view>.mocap.ply`` when present; otherwise the SMPL pose (72) and betas (10) of
    ``k<view>.mocap.json`` are posed with the body model named by ``--body-model`` (translation zero: a
    regressor gives no metric depth; Procrustes takes care of the placement).
    """
    json_path = frame.view_file("mocap_json", kinect)
    ply_path = frame.view_file("mocap_ply", kinect)
    person: dict[str, Any] = {}
    if json_path.is_file():
        mocap = read_mocap(json_path)
        person.update(pose=mocap["pose"], betas=mocap["betas"], trans=np.zeros(3))
    if ply_path.is_file():
        person["vertices"], person["faces"] = read_mesh(ply_path)
    elif person:
        import torch

        model = _body_model(context.options.get("body_model", "free"), frame.sequence.gender,
                            context.options.get("model_dir"))
        with torch.no_grad():
            out = model(pose=torch.as_tensor(person["pose"][None]),
                        betas=torch.as_tensor(person["betas"][None]),
                        trans=torch.zeros(1, 3, dtype=torch.float64))
        person["vertices"] = out.vertices[0].numpy().astype(np.float64)
        person["faces"] = np.asarray(model.faces, dtype=np.int64)
    else:
        raise BehaveFormatError(json_path, "missing", "no FrankMocap output (mocap.json or mocap.ply)")
    return {"person": person, "obj": None}


def _add_mocap_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--body-model", choices=("free", "smplh", "smpl"), default="free",
                        help="body model that poses mocap.json when a view has no mocap.ply (default: free)")
    parser.add_argument("--model-dir", default=None,
                        help="folder with the user's SMPL/SMPL-H model files (for --body-model smpl/smplh)")
    parser.add_argument("--part-labels", default=None, metavar="FILE",
                        help="CHORE's per-vertex part file (smpl_parts_dense.pkl; yours, not shipped) for "
                             "methods that use body parts (phosa's part interaction, the CHORE fitter) "
                             "with a 6890-vertex --body-model smplh/smpl (default: the skinning-based parts)")


METHODS: dict[str, MethodSpec] = {
    "mocap": MethodSpec(run=run_mocap, help="FrankMocap human only (the paper's Table 2 baseline)",
                        add_arguments=_add_mocap_arguments),
}


@functools.cache
def available_methods() -> dict[str, MethodSpec]:
    """Name → spec of the built-in methods (:data:`METHODS`) and of every entry point in
    :data:`METHOD_GROUP`, in that order (cached per process). An entry that fails to load, or names
    neither a :class:`MethodSpec` nor a function, is left out with a warning on stderr."""
    methods = dict(METHODS)
    for ep in group_entry_points(METHOD_GROUP):
        if ep.name in methods:
            continue
        try:
            spec = ep.load()
        except Exception as exc:  # a broken plugin must not take the other methods down
            print(f"chore-eval: warning: method {ep.name!r} ({ep.value}) failed to load: "
                  f"{type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        if not isinstance(spec, MethodSpec):
            if not callable(spec):
                print(f"chore-eval: warning: method {ep.name!r} ({ep.value}) is neither a MethodSpec nor "
                      "a function", file=sys.stderr)
                continue
            spec = MethodSpec(run=spec)
        methods[ep.name] = spec
    return methods


# ---- running a method over a dataset -------------------------------------------------------------------

@dataclass
class RunResult:
    """Counts and the views that could not be predicted (with the reason)."""

    written: int = 0
    failures: list[dict[str, str]] = field(default_factory=list)


@functools.lru_cache(maxsize=4)
def _root(path: str) -> BehaveRoot:
    return BehaveRoot(path)


def _run_task(args: tuple[str, str, str, str, str, int, dict[str, Any], int]) -> int:
    name, gt_root, pred_root, sequence, frame_name, kinect, options, seed = args
    root = _root(gt_root)
    seq = root.sequence(sequence)
    frame = seq.frame(frame_name)
    rng = np.random.default_rng([seed, zlib.crc32(f"{sequence}/{frame_name}/k{kinect}".encode())])
    context = RunContext(root=root, calibration=root.calibration(seq, kinect), options=options, rng=rng)
    prediction = available_methods()[name].run(frame, kinect, context)
    write_prediction(pred_root, sequence, frame_name, kinect, person=prediction.get("person"),
                     obj=prediction.get("obj"))
    return 1


def run_method(name: str, gt_root: str | Path, pred_root: str | Path, split: str = "test", kinect: int = 1,
               options: dict[str, Any] | None = None, seed: int = 0,
               workers: int | None = None) -> RunResult:
    """Run method ``name`` on every frame of ``split`` ("test", "train" or "all") seen by ``kinect`` and
    write the predictions under ``pred_root``. Failing views are recorded, the run goes on."""
    methods = available_methods()
    if name not in methods:
        raise ValueError(f"unknown method {name!r}; available: {', '.join(sorted(methods))}")
    root = BehaveRoot(gt_root)
    if split != "all" and not root.split():
        raise ValueError(f"{root.path}: no split.json, so no '{split}' split; use --split all")
    tasks = [(name, str(root.path), str(pred_root), seq.name, frame.name, kinect, dict(options or {}), seed)
             for seq in root.sequences() if (split == "all" or seq.split == split) and kinect in seq.kinects
             for frame in seq.frames()]
    result = RunResult()
    for index, outcome in parallel_map(_run_task, tasks, workers=workers, desc=f"running {name}",
                                       unit="view"):
        if isinstance(outcome, Exception):
            reason = outcome.reason(root.path) if isinstance(outcome, BehaveFormatError) else \
                f"{type(outcome).__name__}: {outcome}"
            task = tasks[index]
            result.failures.append({"sequence": task[3], "frame": task[4], "kinect": str(kinect),
                                    "reason": reason})
        else:
            result.written += outcome
    result.failures.sort(key=lambda f: (f["sequence"], f["frame"]))
    return result
