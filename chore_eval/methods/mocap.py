"""The built-in method ``mocap`` (the simulated or real FrankMocap output of each view: human only, the
paper's Table 2 baseline) and the body-model options every method shares (:class:`BodyModelOptions`,
:func:`add_body_model_arguments`)."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave import BehaveFormatError, FrameRef, read_mesh, read_mocap
from chore_eval.behave.predictions import PersonPrediction, Prediction
from chore_eval.methods.spec import RunContext

__all__ = ["BodyModelOptions", "add_body_model_arguments", "run_mocap"]


@dataclass(frozen=True)
class BodyModelOptions:
    """Which body model poses parameters: ``body_model`` "free" | "smplh" | "smpl", with the user's
    model files in ``model_dir`` (None: ``$CHORE_BODY_MODELS``) and CHORE's per-vertex part file
    ``part_labels`` (None: the skinning-based parts)."""

    body_model: str = "free"
    model_dir: str | None = None
    part_labels: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BodyModelOptions:
        """The options of :func:`add_body_model_arguments`. A ``--part-labels`` file is resolved and
        checked against the body model here, once, before any view (its error names the file)."""
        options = cls(body_model=args.body_model, model_dir=args.model_dir)
        if not args.part_labels:
            return options
        from chore_eval.body import load_body_model

        options = dataclasses.replace(options, part_labels=str(Path(args.part_labels).expanduser().resolve()))
        gender = "neutral" if options.body_model == "free" else "male"  # official SMPL-H: no neutral
        load_body_model(options.body_model, gender, options.model_dir, part_labels=options.part_labels)
        return options

    def load(self, gender: str):
        """The shared body model (:func:`chore_eval.body.shared_body_model`) for ``gender``."""
        from chore_eval.body import shared_body_model

        return shared_body_model(self.body_model, gender, self.model_dir, self.part_labels)


def add_body_model_arguments(parser: argparse.ArgumentParser) -> None:
    """``--body-model`` and ``--model-dir`` (:class:`BodyModelOptions`), shared by the methods."""
    parser.add_argument("--body-model", choices=("free", "smplh", "smpl"), default="free",
                        help="body model that poses mocap.json when a view has no mocap.ply (default: free)")
    parser.add_argument("--model-dir", default=None,
                        help="folder with the user's SMPL/SMPL-H model files (for --body-model smpl/smplh)")
    parser.add_argument("--part-labels", default=None, metavar="FILE",
                        help="CHORE's per-vertex part file (smpl_parts_dense.pkl; yours, not shipped) for "
                             "methods that use body parts (phosa's part interaction, the CHORE fitter) "
                             "with a 6890-vertex --body-model smplh/smpl (default: the skinning-based parts)")


def run_mocap(frame: FrameRef, kinect: int, context: RunContext) -> Prediction:
    """The view's FrankMocap estimate as a human-only prediction.

    The mesh is ``k<view>.mocap.ply`` when present; otherwise the SMPL pose (72) and betas (10) of
    ``k<view>.mocap.json`` are posed with the body model of ``context.options``
    (:class:`BodyModelOptions`; translation zero: a regressor gives no metric depth, and Procrustes
    takes care of the placement).
    """
    json_path = frame.view_file("mocap_json", kinect)
    ply_path = frame.view_file("mocap_ply", kinect)
    params: dict[str, Any] = {}
    if json_path.is_file():
        mocap = read_mocap(json_path)
        params = {"pose": mocap["pose"], "betas": mocap["betas"], "trans": np.zeros(3)}
    if ply_path.is_file():
        vertices, faces = read_mesh(ply_path)
    elif params:
        model = context.options.load(frame.sequence.gender)
        vertices = model.pose_arrays(params["pose"], params["betas"], params["trans"]).vertices
        faces = model.faces
    else:
        raise BehaveFormatError(json_path, "missing", "no FrankMocap output (mocap.json or mocap.ply)")
    return Prediction(person=PersonPrediction(**params, vertices=vertices, faces=faces))
