"""Oracle views: a BEHAVE-format view with exact fields computed from its GT meshes, to test and benchmark
the fitter without a trained network (``tests/test_fit_oracle.py``, ``benchmarks/bench_fit.py``,
``reports/chore_fitter/``).

The GT body and object are moved into the fit frame of a depth-aware virtual camera
(:func:`fit_frame_points`: each point keeps its real pixel under ``K_eff``, as for a pixel-aligned
network, and moves in depth by the body centre's shift) and
:class:`~chore_eval.fitting.fields.OracleFields` is built on them. The fitter starts from the view's
own inputs: its masks, its OpenPose keypoints and its FrankMocap estimate (on a ``chore-synth``
dataset: the GT perturbed to 6–8 cm v2v, FrankMocap's error). With ``ratio="exact"`` the zoom is
z0 / (GT body-centre depth), so the GT body centre lands at depth z0 as the network's training target
says; ``ratio="crop-rule"`` uses the test-time crop rule on the FrankMocap mesh, as a real run does
(its error then shows in the depth term).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from chore_eval.behave import BehaveRoot
from chore_eval.behave.groundtruth import load_view_ground_truth
from chore_eval.behave.predictions import PersonPrediction, Prediction
from chore_eval.behave.views import read_view_inputs
from chore_eval.body import body_center
from chore_eval.body.model import BodyModel
from chore_eval.fitting.fields import OracleFields
from chore_eval.fitting.fit_config import FitConfig
from chore_eval.fitting.fit_frame import FitCamera, fit_camera, map_back, map_to_fit
from chore_eval.fitting.start import FitTemplate, fit_template
from chore_eval.fitting.view import ViewFit, ViewProblem, fit_view, object_prediction, to_prediction
from chore_eval.geometry.camera import backproject, project
from chore_eval.geometry.pca import pca_axes
from chore_eval.metrics.protocols import get_protocol
from chore_eval.metrics.reconstruction import Reconstruction, score_reconstruction
from chore_eval.model.crop import camera_crop_side, training_crop
from chore_eval.model.inputs import crop_side_at_test_time
from chore_eval.model.variants import DEFAULT_Z0, DEPTH_AWARE


@dataclass
class OracleView:
    """One view with exact fields. ``fields``/``camera`` in the fit frame (``shift`` carries real-camera
    points there); ``person_mask``, ``obj_mask`` (visible), ``openpose`` (25, 3), ``mocap_pose`` (72,),
    ``mocap_betas`` (10,) the view's inputs; ``model`` the body model of the GT; ``template`` the
    category's; ``gt`` the GT reconstruction in the real camera frame (for scoring)."""

    fields: OracleFields
    camera: FitCamera
    shift: np.ndarray
    person_mask: np.ndarray
    obj_mask: np.ndarray
    openpose: np.ndarray
    mocap_pose: np.ndarray
    mocap_betas: np.ndarray
    model: BodyModel
    template: FitTemplate
    gt: Reconstruction
    category: str


    def problem(self, config: FitConfig) -> ViewProblem:
        """The view's :class:`~chore_eval.fitting.view.ViewProblem` fitted with ``config``."""
        return ViewProblem(fields=self.fields, camera=self.camera, model=self.model, template=self.template,
                           person_mask=self.person_mask, obj_mask=self.obj_mask, openpose=self.openpose,
                           mocap_pose=self.mocap_pose, mocap_betas=self.mocap_betas, config=config)


def fit_frame_points(camera: FitCamera, points: np.ndarray, shift: np.ndarray, mode: str = "pixel"
                     ) -> np.ndarray:
    """Real-camera points (N, 3) in the fit frame of a depth-aware ``camera``: ``rigid`` adds the
    translation ``shift`` (:func:`~chore_eval.fitting.fit_frame.map_to_fit` of the body centre); ``pixel``
    keeps each point's real pixel exactly under ``K_eff`` and moves its depth by ``shift``'s z, which is
    what a pixel-aligned network sees (its surfaces lie on the rays of the pixels showing them). The two
    agree at the body centre and differ at second order elsewhere (1–4 px on 512-wide views)."""
    points = np.asarray(points, dtype=np.float64)
    if mode == "rigid":
        return points + shift
    if mode != "pixel":
        raise ValueError(f"unknown fit-frame mode {mode!r}; choose pixel or rigid")
    return backproject(project(points, camera.K), points[:, 2] + shift[2], camera.K_eff)


def oracle_view(root: BehaveRoot | str, sequence: str, frame: str, kinect: int = 1, ratio: str = "exact",
                z0: float = DEFAULT_Z0, rotation_target: str = "pca", mode: str = "pixel") -> OracleView:
    """Build the :class:`OracleView` of (sequence, frame, Kinect ``kinect``); the GT body must be the free
    model's (a ``chore-synth`` dataset) or match a model ``load_body_model`` finds. ``mode`` how the GT
    enters the fit frame (:func:`fit_frame_points`)."""
    root = root if isinstance(root, BehaveRoot) else BehaveRoot(root)
    seq = root.sequence(sequence)
    calib = root.calibration(seq, kinect)
    inputs = read_view_inputs(seq.frame(frame), kinect, calib)
    person_mask, obj_mask, openpose, K = inputs.person_mask, inputs.obj_mask, inputs.openpose, inputs.K
    gt_view = load_view_ground_truth(root, sequence, frame, kinect, body="required", check_mesh=True,
                                     require_object=True)
    model, body_real, body_faces = gt_view.body_model, gt_view.body_vertices, gt_view.body_faces
    center_real = gt_view.body_center
    template_raw = gt_view.obj.template if gt_view.obj.template is not None else root.template(seq.object)
    R_obj = gt_view.obj.rotation
    obj_real = template_raw.centred @ R_obj.T + gt_view.obj.translation

    crop = training_crop(person_mask, obj_mask)
    S = camera_crop_side(K)
    if ratio == "exact":
        r = z0 / center_real[2]
    elif ratio == "crop-rule":
        verts, joints = model.pose_arrays(inputs.pose, inputs.betas)
        side = crop_side_at_test_time(openpose, verts, model.body25(verts, joints), K, z0)
        r = side / S
    else:
        raise ValueError(f"unknown ratio {ratio!r}; choose exact or crop-rule")
    camera = fit_camera(K, np.array([crop[0], crop[1], r * S]), S, DEPTH_AWARE, z0)
    shift = map_to_fit(camera, center_real)
    target = pca_axes(obj_real) if rotation_target == "pca" else R_obj  # rotation targets are rigid
    fields = OracleFields(fit_frame_points(camera, body_real, shift, mode), body_faces,
                          np.asarray(model.part_labels), fit_frame_points(camera, obj_real, shift, mode),
                          template_raw.faces, fit_frame_points(camera, center_real[None], shift, mode)[0],
                          target)
    gt = Reconstruction(body_vertices=body_real, body_faces=body_faces, object_vertices=obj_real,
                        object_faces=template_raw.faces, object_rotation=R_obj,
                        object_translation=gt_view.obj.translation)
    return OracleView(fields=fields, camera=camera, shift=shift, person_mask=person_mask, obj_mask=obj_mask,
                      openpose=openpose, mocap_pose=inputs.pose, mocap_betas=inputs.betas, model=model,
                      template=fit_template(template_raw), gt=gt, category=seq.object)


def score_against_gt(view: OracleView, prediction: Prediction, seed: int = 0) -> dict[str, float]:
    """The toolkit's metrics of a prediction with meshes (``to_prediction``, real camera frame) against the
    view's GT under the ``chore-paper`` protocol (combined Procrustes on body + object vertices, 10 000
    samples): Chamfer and v2v in metres, the rotation error in degrees; plus ``chamfer_object_body`` the
    object Chamfer after the body-only Procrustes. (For a symmetric object, e.g. a ball, the combined
    Procrustes pairs vertices of a rotation the data cannot tell, so it can move a well placed object.)"""
    person, obj = prediction.person, prediction.obj
    pred = Reconstruction(body_vertices=person.vertices, body_faces=person.faces)
    if obj is not None:
        pred.object_vertices, pred.object_faces = obj.vertices, obj.faces
        pred.object_rotation, pred.object_translation = obj.rotation, obj.translation
    scores: dict[str, float] = {}
    for protocol in (get_protocol("body-only", seed), get_protocol("chore-paper", seed)):
        out = score_reconstruction(pred, view.gt, protocol, np.random.default_rng(seed), K=view.camera.K,
                                   template_points=view.template.vertices if obj is not None else None,
                                   contacts=False)
        if protocol.alignment == "body" and "chamfer_object" in out:
            scores["chamfer_object_body"] = out["chamfer_object"]
        else:
            scores.update(out)
    return {k: float(v) for k, v in scores.items() if isinstance(v, float) and np.isfinite(v)}


@dataclass
class OracleFit:
    """An oracle view's fit and its scores against the GT (``score_against_gt``): ``fit`` the
    :class:`~chore_eval.fitting.view.ViewFit`, ``prediction`` the fit in the real camera frame (what
    ``scores`` scored), ``init_scores`` of the start (FrankMocap's body at the predicted centre, the
    object's initial pose), ``seconds`` wall time."""

    fit: ViewFit
    prediction: Prediction
    scores: dict[str, float]
    init_scores: dict[str, float]
    seconds: float


def start_prediction(fit: ViewFit, model: BodyModel, template: FitTemplate) -> Prediction:
    """The fit's starting point as a prediction (real camera frame): the initial body moved by the map
    back of its own centre, the object at its initial pose (first candidate) moved the same way."""
    h = fit.human_init
    vertices, joints = model.pose_arrays(h.pose, h.betas, h.trans)
    t_fix = map_back(fit.camera, body_center(joints))
    person = PersonPrediction(vertices=vertices + t_fix, faces=np.asarray(model.faces))
    obj = None
    if fit.object_init is not None:
        o = fit.object_init
        obj = object_prediction(fit.camera, t_fix, o.R, o.t, o.s, template,
                                fit.config.quirks.object_pixel_map_back)
    return Prediction(person=person, obj=obj)


def oracle_fit(view: OracleView, config: FitConfig, rng: np.random.Generator, seed: int = 0) -> OracleFit:
    """Fit an :class:`OracleView` with ``config`` (a :class:`~chore_eval.fitting.fit_config.FitConfig`)
    and score the fit and its start against the GT."""
    start = time.perf_counter()
    fit = fit_view(view.problem(config), rng)
    seconds = time.perf_counter() - start
    prediction = to_prediction(fit, view.model.faces, view.template)
    scores = score_against_gt(view, prediction, seed)
    init_scores = score_against_gt(view, start_prediction(fit, view.model, view.template), seed)
    return OracleFit(fit, prediction, scores, init_scores, seconds)
