"""Methods that ``chore-eval run --method NAME`` runs over a BEHAVE-format dataset or photos, their
registry, the runner and the run's records.

A method is a :class:`~chore_eval.methods.spec.MethodSpec`: a function ``run(frame, kinect, context) ->
Prediction`` that predicts one view of one frame in that view's colour camera frame
(:class:`~chore_eval.behave.predictions.Prediction`, written by
:func:`~chore_eval.behave.predictions.write_prediction`), a one-line help, and optionally its own
command-line options (``add_arguments``) with the typed options record built from them once, in the
console script (``make_options(args)``; the run hands it to every view as ``context.options``).

Methods are registered under their name in the entry-point group
:data:`~chore_eval.methods.registry.METHOD_GROUP` (``chore_eval.methods``), so any package adds one
without editing this library; ``baselines`` declares its two in the toolkit's ``pyproject.toml``::

    [project.entry-points."chore_eval.methods"]
    phosa = "baselines.methods:PHOSA"

where ``baselines/methods.py`` has ``PHOSA = MethodSpec(run=run_phosa, help=..., add_arguments=...,
make_options=...)`` (see :mod:`chore_eval.common.plugins` for how a source checkout's own entries are
found).

Built in: ``mocap``, the simulated or real FrankMocap output of each view (``k<view>.mocap.ply`` when
present, else ``k<view>.mocap.json`` posed with the body model): human only, the paper's Table 2 baseline.

The modules: what a method is and sees (:mod:`.spec`), what a run is asked to do (:mod:`.options`), the
built-in ``mocap`` and the shared body-model options (:mod:`.mocap`), the registry (:mod:`.registry`),
the run's records ``run.json`` and ``k<view>.overlap.json`` (:mod:`.records`) and the runner
(:mod:`.run`). Everything a method or a caller needs is importable from this package.
"""

from chore_eval.methods.mocap import BodyModelOptions, add_body_model_arguments, run_mocap
from chore_eval.methods.options import SPLITS, RunOptions
from chore_eval.methods.records import RunMismatchError, RunResult, run_settings
from chore_eval.methods.registry import (
    METHOD_GROUP,
    METHODS,
    add_method_arguments,
    available_methods,
    method_options,
    parse_method_options,
)
from chore_eval.methods.run import run_method
from chore_eval.methods.spec import MethodSpec, RunContext, existing_prediction

__all__ = [
    "METHOD_GROUP", "METHODS", "SPLITS", "BodyModelOptions", "MethodSpec", "RunContext", "RunMismatchError",
    "RunOptions", "RunResult", "add_body_model_arguments", "add_method_arguments", "available_methods",
    "existing_prediction", "method_options", "parse_method_options", "run_method", "run_mocap",
    "run_settings",
]
