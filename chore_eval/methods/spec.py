"""What a method is and what it sees: :class:`MethodSpec` (its per-view function, help, options and
preflight), :class:`RunContext` (what a view may use besides its frame) and
:func:`existing_prediction` (the view a resumed run already wrote)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave import BehaveFormatError, BehaveRoot, FrameRef, ViewCalibration
from chore_eval.behave.predictions import (
    Prediction,
    PredictionMissingError,
    prediction_paths,
    read_prediction,
)
from chore_eval.behave.templates import TemplateLibrary

__all__ = ["MethodSpec", "RunContext", "existing_prediction"]


@dataclass
class RunContext:
    """What a method may use besides the frame: where templates come from (``root.template(name)``: the
    dataset, or for photos their :class:`~chore_eval.behave.templates.TemplateLibrary`), the view's
    calibration (for photos a colour camera only), the method's typed options
    (``MethodSpec.make_options(args)``, None when it has none), the folder the predictions go to (for
    :func:`existing_prediction`) and a generator seeded for this frame and view.

    A method that reads its view through ``frame.view_file``, :func:`chore_eval.behave.views.read_view_inputs`
    and ``root.template`` runs on photos unchanged: a photo is a frame whose files are CHORE's demo files
    (:meth:`chore_eval.behave.demo_layout.DemoImage.frame`)."""

    root: BehaveRoot | TemplateLibrary
    calibration: ViewCalibration
    options: Any
    rng: np.random.Generator
    output: Path | None = None


@dataclass(frozen=True)
class MethodSpec:
    """A registered method: its per-view function, a one-line help, optional extra CLI options and the
    function that turns the parsed options into the method's typed options record. ``preflight(options)``
    reads the files every view needs (a checkpoint, a table, a prior) once, before the first view, and
    raises ValueError naming the file that cannot be read: the run ends there, not view by view."""

    run: Callable[[FrameRef, int, RunContext], Prediction]
    help: str = ""
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None
    make_options: Callable[[argparse.Namespace], Any] | None = None
    preflight: Callable[[Any], None] | None = None


def existing_prediction(output: Path | None, frame: FrameRef, kinect: int) -> Prediction | None:
    """The prediction already written for this view under ``output`` (a resumed run), or None when
    there is none, only part of its files, or an unreadable leftover (then it is recomputed)."""
    if output is None:
        return None
    paths = prediction_paths(output, frame.sequence, frame, kinect)
    if not all(path.is_file() for path in paths.values()):
        return None
    try:
        return read_prediction(output, frame.sequence, frame, kinect)
    except (PredictionMissingError, BehaveFormatError, ValueError):
        return None
