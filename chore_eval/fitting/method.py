"""``chore-eval run --method chore``: the CHORE fitter on every view of a BEHAVE-format split.

Per view: the masks, OpenPose and FrankMocap inputs (:func:`chore_eval.behave.views.read_view_inputs`)
and the colour image make the test-time crop and its virtual camera
(:func:`chore_eval.model.inputs.prepare_test_view`, the variant's crop rule); the network (the
checkpoint's variant and rotation target) is encoded once; :func:`chore_eval.fitting.view.fit_view`
fits the body and the object; the prediction goes out in the real camera frame, with
``k<view>.chore.json`` (the fit's record) and, with ``--chore-save-neural``, ``k<view>.neural.npz``.
A view whose prediction files and record exist is read back, not fitted again (``--chore-overwrite``
fits it again). Registered in the ``chore_eval.methods`` entry-point group as ``chore``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from chore_eval import __version__
from chore_eval.behave import (
    BehaveFormatError,
    BehaveRoot,
    FrameRef,
    ViewCalibration,
    read_color,
)
from chore_eval.behave.predictions import Prediction, prediction_paths
from chore_eval.behave.templates import TemplateLibrary
from chore_eval.behave.views import read_view_inputs, read_view_masks
from chore_eval.common.argtypes import count, counts, non_negative
from chore_eval.common.atomic import save_npz_atomic, write_json_atomic
from chore_eval.common.parallel import torch_threads
from chore_eval.common.safe_pickle import load_pickle
from chore_eval.fitting.fields import FieldQuery, predictor_fields
from chore_eval.fitting.fit_config import (
    INIT_MODES,
    PROFILES,
    RESCUE_MASK_ANCHOR,
    ROTATION_INITS,
    TRANSLATION_INITS,
    FitConfig,
    FitQuirks,
    fit_profile,
)
from chore_eval.fitting.fit_frame import camera_from_view
from chore_eval.fitting.start import FitTemplate, fit_template
from chore_eval.fitting.view import ViewFit, ViewProblem, fit_record, fit_view, neural_points, to_prediction
from chore_eval.methods import BodyModelOptions, MethodSpec, RunContext, existing_prediction
from chore_eval.model import reference
from chore_eval.model.checkpoint import checkpoint_file, model_from_checkpoint, read_checkpoint
from chore_eval.model.inputs import prepare_test_view
from chore_eval.model.predictor import ChorePredictor
from chore_eval.model.release_input import TEST_INPUT_CHOICES, resolve_test_input
from chore_eval.render.silhouette import LOW_OVERLAP_IOU

DEVICES = ("auto", "cpu", "cuda")
#: torch threads of the optimisation (H1–O3) by default: its thousands of small kernels per view gain
#: little from a second thread and stall at every kernel when a thread loses its core
#: (``docs/performance.md``). The encoder keeps torch's threads.
FIT_THREADS = 1


def default_checkpoint() -> Path | None:
    """The fitter's committed reference checkpoint (:data:`chore_eval.model.reference.FITTER_CHECKPOINT`,
    depth-aware, trained on 1 008 sequences), or None when this installation has none."""
    try:
        return reference.reference_checkpoint(reference.FITTER_CHECKPOINT)
    except reference.ReferenceError:
        return None


@dataclass(frozen=True)
class ChoreOptions:
    """Options of ``--method chore`` (``docs/fitter.md#command-line-options``); ``None`` counts and modes keep
    the profile's.

    ``checkpoint`` the network (its variant and rotation target come from it); ``profile``
    ``fast``/``fast-paper``/``release``; ``device`` and ``precision`` for the network; ``test_input``
    the network input (:data:`chore_eval.model.release_input.TEST_INPUT_CHOICES`: ``auto`` is the
    release's for release weights, the toolkit's otherwise; the release's runs in float32); ``init``
    ``rays``/``neural``; ablation switches ``rotation_init``, ``translation_init``, ``ocent``,
    ``contact``, ``silhouette``; ``human_steps`` (H1, H2, H3) and ``object_steps`` (O1, O2, O3);
    ``body_points`` (0 = every vertex), ``object_points``, ``sil_resolution``; ``pose_prior`` a user
    Gaussian file; ``release_quirks`` every :class:`FitQuirks` switch at the release's value;
    ``save_neural`` also write ``k<view>.neural.npz``; ``overwrite`` refit views already written;
    ``threads`` torch threads of the optimisation (the encoder keeps torch's).
    """

    checkpoint: str | None = None
    profile: str = "fast"
    device: str = "auto"
    precision: str = "auto"
    test_input: str = "auto"
    init: str | None = None
    rotation_init: str = "field"
    translation_init: str = "field"
    ocent: bool = True
    contact: bool = True
    silhouette: bool = True
    human_steps: tuple[int, int, int] | None = None
    object_steps: tuple[int, int, int] | None = None
    body_points: int | None = None
    object_points: int | None = None
    sil_resolution: int | None = None
    pose_prior: str | None = None
    release_quirks: bool = False
    save_neural: bool = False
    overwrite: bool = False
    body: BodyModelOptions = field(default_factory=BodyModelOptions)
    mask_anchor: float = 0.0
    rescue: float | None = None
    threads: int = FIT_THREADS

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"unknown --chore-profile {self.profile!r}; choose one of {', '.join(PROFILES)}")
        if self.device not in DEVICES:
            raise ValueError(f"unknown --chore-device {self.device!r}; choose one of {', '.join(DEVICES)}")
        if self.device == "cuda" and not torch.cuda.is_available():
            raise ValueError("--chore-device cuda: torch sees no CUDA device (torch.cuda.is_available() is "
                             "False); use --chore-device auto or cpu")
        if self.test_input not in TEST_INPUT_CHOICES:
            raise ValueError(f"unknown --chore-test-input {self.test_input!r}; choose one of "
                             f"{', '.join(TEST_INPUT_CHOICES)}")
        if self.test_input == "release":
            network_precision(self.test_input, self.precision)  # bfloat16 with it: an error up front
        if self.checkpoint is not None and not Path(self.checkpoint).exists():
            raise ValueError(f"{self.checkpoint}: no such checkpoint file or folder (--chore-checkpoint)")
        if self.checkpoint is not None:
            checkpoint_file(self.checkpoint)  # a release folder without a checkpoint: CheckpointError
        if self.threads < 1:
            raise ValueError(f"--chore-threads must be at least 1, got {self.threads}")

    def fit_config(self) -> FitConfig:
        """The profile with this run's overrides applied."""
        config = fit_profile(self.profile)
        human: dict[str, Any] = {}
        obj: dict[str, Any] = {}
        if self.human_steps is not None:
            human.update(zip(("global_steps", "pose_steps", "kpt_steps"), self.human_steps, strict=True))
        if self.body_points is not None:
            human["body_points"] = self.body_points or None
        if self.object_steps is not None:
            obj.update(zip(("udf_steps", "sil_steps", "contact_steps"), self.object_steps, strict=True))
        if self.object_points is not None:
            obj["object_points"] = self.object_points
        if self.sil_resolution is not None:
            obj.update(sil_resolution=self.sil_resolution, sil_resolution_large=None)
        if self.mask_anchor:
            config = config.replace(weights={"mask_anchor": self.mask_anchor})
        if self.rescue is not None:
            config = config.replace(weights={"rescue_anchor": self.rescue})
        return config.replace(
            human=human, obj=obj, init=self.init or config.init, pose_prior_file=self.pose_prior,
            quirks=FitQuirks.release() if self.release_quirks else config.quirks,
            ablation={"rotation_init": self.rotation_init, "translation_init": self.translation_init,
                      "ocent": self.ocent, "contact": self.contact, "silhouette": self.silhouette})

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ChoreOptions:
        checkpoint = args.chore_checkpoint or default_checkpoint()
        return cls(checkpoint=None if checkpoint is None else str(checkpoint), profile=args.chore_profile,
                   device=args.chore_device, precision=args.chore_precision,
                   test_input=args.chore_test_input, init=args.chore_init,
                   rotation_init=args.chore_rotation_init, translation_init=args.chore_translation_init,
                   ocent=not args.chore_no_ocent, contact=not args.chore_no_contact,
                   silhouette=not args.chore_no_silhouette, human_steps=args.chore_human_steps,
                   object_steps=args.chore_object_steps, body_points=args.chore_body_points,
                   object_points=args.chore_object_points, sil_resolution=args.chore_sil_resolution,
                   pose_prior=args.chore_pose_prior, release_quirks=args.chore_release_quirks,
                   save_neural=args.chore_save_neural, overwrite=args.chore_overwrite,
                   body=BodyModelOptions.from_args(args), mask_anchor=args.chore_mask_anchor,
                   rescue=args.chore_rescue, threads=args.chore_threads)


# ---- cached per process ------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Network:
    predictor: ChorePredictor
    variant: str
    rotation_target: str
    path: str
    test_input: str = "toolkit"


def network_precision(test_input: str, requested: str) -> str:
    """The precision the network runs in for a resolved ``test_input``: the release's input runs in
    float32 (``auto`` may pick bfloat16, which moves outputs far more than 1e-4); ValueError for an
    explicit ``bfloat16`` with it."""
    if test_input != "release":
        return requested
    if requested == "bfloat16":
        raise ValueError("--chore-precision bfloat16: the release's test input runs in float32; use "
                         "--chore-precision auto or float32, or --chore-test-input toolkit")
    return "float32"


@functools.lru_cache(maxsize=2)
def _network(path: str, device: str, precision: str, test_input: str = "auto") -> _Network:
    checkpoint = read_checkpoint(path)
    resolved = resolve_test_input(test_input, checkpoint.weights_format)
    predictor = ChorePredictor.from_record(checkpoint, device=device,
                                           precision=network_precision(resolved, precision))
    # A release experiment folder is recorded as the .tar file chosen from it.
    recorded = str(checkpoint.path) if "release" in checkpoint.state else path
    return _Network(predictor, checkpoint.variant, checkpoint.rotation_target, recorded, resolved)


@functools.lru_cache(maxsize=32)
def _template(source: BehaveRoot | TemplateLibrary, name: str) -> FitTemplate:
    """The fit template of ``name`` from a run's template source (``context.root``: the dataset, or the
    photos' :class:`TemplateLibrary`), prepared once per source and process."""
    return fit_template(source.template(name))


@functools.lru_cache(maxsize=4)
def _pose_prior(path: str) -> tuple[np.ndarray, np.ndarray]:
    return load_pose_prior(path)


def load_pose_prior(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A user-supplied Gaussian pose prior: (mean (63,), factor (63, 63)) with the prior's value
    ‖(θ − mean)·factor‖² over the 63 body-pose values. Reads CHORE/IP-Net's ``body_prior.pkl`` layout
    (``mean``, ``precision``: the factor) through the allow-list unpickler, or an ``.npz`` with ``mean``
    and ``factor``. Never shipped: the user's own file under its own licence."""
    path = Path(path)
    if not path.is_file():
        raise BehaveFormatError(path, "missing", "no pose prior file")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                values = {k: np.asarray(data[k]) for k in data.files}
        except Exception as exc:  # a truncated zip, a pickle inside, not an npz at all
            raise BehaveFormatError(path, "unreadable",
                                    f"not a readable .npz ({type(exc).__name__})") from None
        mean, factor = values.get("mean"), values.get("factor")
    else:
        values = load_pickle(path)
        if not isinstance(values, dict):
            raise BehaveFormatError(path, "bad content", "expected a dict with 'mean' and 'precision'")
        mean, factor = values.get("mean"), values.get("precision")
    try:
        mean = np.asarray(mean, dtype=np.float64).reshape(63)
        factor = np.asarray(factor, dtype=np.float64).reshape(63, 63)
    except (TypeError, ValueError):
        raise BehaveFormatError(path, "bad content", "expected a mean of 63 values and a 63x63 factor "
                                "('mean' and 'precision', or 'mean' and 'factor' in an .npz)") from None
    return mean, factor


# ---- one view ----------------------------------------------------------------------------------------

def record_path(output: Path, frame: FrameRef, kinect: int, kind: str = "chore.json") -> Path:
    """``k<view>.<kind>`` beside the view's prediction files."""
    person = prediction_paths(output, frame.sequence, frame, kinect)["person_pkl"]
    return person.with_name(f"k{kinect}.{kind}")


def _resumed(context: RunContext, frame: FrameRef, kinect: int, options: ChoreOptions) -> Prediction | None:
    if options.overwrite or context.output is None:
        return None
    if not record_path(context.output, frame, kinect).is_file():
        return None
    if options.save_neural and not record_path(context.output, frame, kinect, "neural.npz").is_file():
        return None
    return existing_prediction(context.output, frame, kinect)


@dataclass(frozen=True)
class PreparedFit:
    """One view read and prepared (see :func:`view_problem`): its fit ``problem``, the ``network`` that
    encoded it and the torch ``threads`` of the optimisation."""

    problem: ViewProblem
    network: _Network
    threads: int = FIT_THREADS

    def fit(self, rng: np.random.Generator, fields: FieldQuery | None = None) -> ViewFit:
        """Run :func:`~chore_eval.fitting.view.fit_view` on ``threads`` torch threads (``fields``
        replaces the network's, e.g. to count queries)."""
        with torch_threads(self.threads):
            return fit_view(self.problem, rng, fields)


def view_problem(root: BehaveRoot | TemplateLibrary, frame: FrameRef, kinect: int,
                 calibration: ViewCalibration, options: ChoreOptions) -> PreparedFit:
    """Read one view's inputs, cut its test-time crop (the checkpoint variant's rule), build its fit
    camera and encode it (``docs/fitter.md#one-view-end-to-end``, steps 1 and 2): its
    :class:`~chore_eval.fitting.view.ViewProblem` with the network and the run's threads."""
    if options.checkpoint is None:
        raise ValueError("no --chore-checkpoint given and this installation has no reference checkpoint "
                         f"({reference.reference_path(reference.FITTER_CHECKPOINT)})")
    config = options.fit_config()
    net = _network(options.checkpoint, options.device, options.precision, options.test_input)
    inputs = read_view_inputs(frame, kinect, calibration)
    color = read_color(frame.view_file("color", kinect))
    if color.shape[:2] != inputs.person_mask.shape:  # masks stored at another size: follow the masks
        color = cv2.resize(color, inputs.person_mask.shape[::-1], interpolation=cv2.INTER_AREA)
    model = options.body.load(frame.sequence.gender)
    mocap = model.pose_arrays(inputs.pose, inputs.betas)
    mocap_b25 = model.body25(mocap.vertices, mocap.joints)
    masks = (inputs.person_mask, inputs.obj_mask)
    if net.test_input == "release":  # soft masks: the files' grey values
        masks = read_view_masks(frame, kinect, values=True)
    view = prepare_test_view(color, *masks, inputs.K, inputs.openpose, mocap.vertices, mocap_b25,
                             net.predictor.resolution, config.z0, net.variant,
                             crop_anchor=config.quirks.crop_anchor, test_input=net.test_input,
                             mean_center=isinstance(root, TemplateLibrary))
    camera = camera_from_view(view, config.z0)
    encoded = net.predictor.encode_prepared(view)
    fields = predictor_fields(net.predictor, encoded, all_heads=config.quirks.all_heads)
    prior = _pose_prior(config.pose_prior_file) if config.pose_prior_file else None
    template = _template(root, frame.sequence.object)
    problem = ViewProblem(fields=fields, camera=camera, model=model, template=template,
                          person_mask=inputs.person_mask, obj_mask=inputs.obj_mask, openpose=inputs.openpose,
                          mocap_pose=inputs.pose, mocap_betas=inputs.betas, config=config,
                          rotation_target=net.rotation_target, pose_prior=prior)
    return PreparedFit(problem, net, options.threads)


def run_chore(frame: FrameRef, kinect: int, context: RunContext) -> Prediction:
    """Fit one view (see the module docstring)."""
    options: ChoreOptions = context.options or ChoreOptions()
    done = _resumed(context, frame, kinect, options)
    if done is not None:
        return done
    start = time.perf_counter()
    view = view_problem(context.root, frame, kinect, context.calibration, options)
    fit = view.fit(context.rng)
    prediction = to_prediction(fit, view.problem.model.faces, view.problem.template)
    if context.output is not None:
        net = view.network
        record = fit_record(fit)
        record.update(view={"sequence": frame.sequence.name, "frame": frame.name, "kinect": kinect},
                      checkpoint={"path": net.path, "variant": net.variant,
                                  "rotation_target": net.rotation_target,
                                  "precision": net.predictor.precision.to_dict(),
                                  "test_input": net.test_input},
                      body_model=dataclasses.asdict(options.body), toolkit_version=__version__,
                      seconds=round(time.perf_counter() - start, 3))
        if options.save_neural:
            save_npz_atomic(record_path(context.output, frame, kinect, "neural.npz"), **neural_points(fit))
        write_json_atomic(record_path(context.output, frame, kinect), record)
    return prediction


# ---- command line ------------------------------------------------------------------------------------

_triple = counts(3, "step counts")


def _human_steps(text: str) -> tuple[int, int, int]:
    if "," not in text:  # one number: H3's steps, H1 and H2 as the release (10 each)
        return _triple(f"10,10,{text}")
    return _triple(text)


def add_chore_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``--chore-*`` options (the body model options are shared with the other methods)."""
    fast = fit_profile("fast")
    add = parser.add_argument
    add("--chore-checkpoint", default=None, metavar="CKPT",
        help="trained CHORE network: a chore-train checkpoint, or the CHORE release's experiment folder "
             "(experiments/chore-release of chore-pretrained.zip) or one of its .tar files; its variant and "
             "rotation target are read from it (default: the committed depth-aware-1008 reference "
             "checkpoint, a depth-aware network trained on 1 008 synthetic sequences, when installed)")
    add("--chore-profile", choices=PROFILES, default="fast",
        help="fitter profile: fast (default, at most about 30 s per view on 2 CPU cores), fast-paper (for "
             "the paper-size network), release (CHORE's step counts and quirks)")
    add("--chore-device", choices=DEVICES, default="auto", help="device of the network (default auto)")
    add("--chore-precision", choices=("auto", "float32", "bfloat16"), default="auto",
        help="network arithmetic (default auto: bfloat16 only where the CPU/GPU has it natively; "
             "float32 with the release's test input)")
    add("--chore-test-input", choices=TEST_INPUT_CHOICES, default="auto",
        help="how the network's input is cut: release (CHORE's data/test_data.py: soft masks, sliced "
             "crop, plain bilinear resize, vertex-mean zoom, float32), toolkit (the input the toolkit's "
             "own checkpoints were trained with: binary masks, anti-aliased warp), or auto (default: "
             "release for the authors' weights, toolkit otherwise)")
    add("--chore-init", choices=INIT_MODES, default=None,
        help="field estimates from mask rays near z0 (rays) or from the neural reconstruction (neural; "
             "default: the profile's, rays for fast, neural for release)")
    add("--chore-rotation-init", choices=ROTATION_INITS, default="field",
        help="object rotation start: the rotation field (default), identity (ablation d), or field-best4 "
             "(the best of the four 180° turns about the template's axes)")
    add("--chore-translation-init", choices=TRANSLATION_INITS, default="field",
        help="object translation start: predicted body centre + offset (default) or the fitted body centre "
             "(body, ablation e)")
    add("--chore-no-ocent", action="store_true", help="drop the object-centre term (ablation e)")
    add("--chore-no-contact", action="store_true", help="drop the contact term (ablation f)")
    add("--chore-no-silhouette", action="store_true", help="skip the silhouette phase O2")
    add("--chore-human-steps", type=_human_steps, default=None, metavar="N|H1,H2,H3",
        help=f"steps of the human phases (one number: H3; default fast "
             f"{fast.human.global_steps},{fast.human.pose_steps},{fast.human.kpt_steps})")
    add("--chore-object-steps", type=_triple, default=None, metavar="O1,O2,O3",
        help=f"steps of the object phases (default fast {fast.obj.udf_steps},{fast.obj.sil_steps},"
             f"{fast.obj.contact_steps})")
    add("--chore-body-points", type=count, default=None, metavar="N",
        help=f"body vertices queried per human step, stratified per part (0 = all; default fast "
             f"{fast.human.body_points})")
    add("--chore-object-points", type=count, default=None, metavar="N",
        help=f"template surface samples of the object terms (default fast {fast.obj.object_points})")
    add("--chore-sil-resolution", type=count, default=None, metavar="R",
        help=f"silhouette render side in pixels (default fast {fast.obj.sil_resolution}, "
             f"{fast.obj.sil_resolution_large} for large open templates)")
    add("--chore-pose-prior", default=None, metavar="FILE",
        help="your Gaussian body-pose prior (CHORE/IP-Net body_prior.pkl layout, or .npz mean/factor); "
             "none is shipped")
    add("--chore-release-quirks", action="store_true",
        help="every release quirk at the release's value (accumulation, decay, dropped betas[2:], "
             "s0·t0, origin at the centre, SVD noise, all heads, the vertex-mean test crop, squared "
             "contact distances instead of fast's hinge at the contact threshold)")
    add("--chore-mask-anchor", type=non_negative(float), default=0.0, metavar="W",
        help="weight of a term in O2 and O3 that keeps the object's projected centre on its mask's centroid "
             "(default 0: off, as the release). When the network's object offset starts the object off its "
             "mask, the silhouette has no overlap to pull with and the contact term drags the object to the "
             "body (e.g. 1000; see k<view>.overlap.json)")
    add("--chore-rescue", type=non_negative(float), default=None, metavar="W",
        help=f"mask-anchor weight of the overlap rescue (default {RESCUE_MASK_ANCHOR:g} with the fast "
             f"profiles, 0 with release, which has none; 0: off): an object fit whose silhouette ends with "
             f"an IoU below {LOW_OVERLAP_IOU} with its mask is fitted again (O1-O3, same start) with "
             "--chore-mask-anchor W, and the fit with the higher IoU is kept; a fit that lands is left as it "
             "is (k<view>.overlap.json 'rescue'). Off while --chore-mask-anchor anchors every fit")
    add("--chore-save-neural", action="store_true",
        help="also write k<view>.neural.npz (the points the estimates were taken on; ablation row a)")
    add("--chore-threads", type=count, default=FIT_THREADS, metavar="N",
        help=f"torch threads of the optimisation in each process (default {FIT_THREADS}: its small "
             "kernels stall when a second thread loses its core; the encoder keeps torch's threads; use "
             "--workers to fit views side by side)")
    add("--chore-overwrite", action="store_true",
        help="fit views again whose prediction files exist (default: resume, keep them)")


def preflight_chore(options: ChoreOptions) -> None:
    """Read the checkpoint (its configuration and weights) and the pose prior once, before the first
    view; CheckpointError / BehaveFormatError name the file that cannot be read."""
    if options.checkpoint is not None:
        model_from_checkpoint(options.checkpoint)
    if options.pose_prior:
        load_pose_prior(options.pose_prior)


CHORE = MethodSpec(run=run_chore, help="the CHORE fitter (body and object fitted to the network's fields)",
                   add_arguments=add_chore_arguments, make_options=ChoreOptions.from_args,
                   preflight=preflight_chore)
