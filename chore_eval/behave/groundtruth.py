"""One frame's ground truth in one view's colour camera frame: the single GT loader.

``chore-prep`` (training targets), ``chore-eval score`` (metrics), the held-out evaluation and the
fitter's checks all read a frame's GT here: the person fit's mesh and parameters (with the body model
that poses them, its joints and the body centre), the object fit (mesh, pose, template) and optionally
the view's masks, everything moved from BEHAVE's world frame (Kinect 1's colour camera) into the
view's colour camera frame, metres. The loader reads and transforms; the callers decide what a
mismatch means (``ViewGroundTruth.body_fit_gap``, ``ObjectGroundTruth.fit_gap``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from chore_eval.behave.calibration import ViewCalibration
from chore_eval.behave.errors import BehaveFormatError
from chore_eval.behave.layout import BehaveRoot
from chore_eval.behave.readers import read_mesh, read_object_fit, read_person_fit
from chore_eval.behave.templates import ObjectTemplate
from chore_eval.behave.views import read_view_masks
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.metrics import Reconstruction

__all__ = ["GroundTruth", "ObjectGroundTruth", "ViewGroundTruth", "load_ground_truth",
           "load_view_ground_truth"]

BodyMode = Literal["none", "optional", "required"]


@dataclass
class ObjectGroundTruth:
    """The object of one frame in a view's camera frame (metres).

    ``vertices`` (V, 3) the fit's mesh (``<object>_fit.ply``; the template posed by the fit when that
    file is absent) and ``faces`` (F, 3) its faces; ``rotation`` (3, 3) and ``translation`` (3,) the
    fit's pose of the centred template in this frame (v' = R·(v − mean(v)) + t); ``template`` the
    category's template (None when the dataset has none); ``fit_gap`` the largest distance (metres)
    between the fit's mesh and the template posed by the fit (None when there is no template, no mesh
    file or their vertex counts differ).
    """

    vertices: np.ndarray
    faces: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    template: ObjectTemplate | None
    fit_gap: float | None


@dataclass
class ViewGroundTruth:
    """One frame's GT in view ``kinect``'s colour camera frame (metres; see the module docstring).

    ``body_vertices`` (V, 3), ``body_faces`` (F, 3): ``person_fit.ply``. ``person_fit``: the fit's
    parameters as stored (``pose`` (156,) or (72,), ``betas`` (10,), ``trans`` (3,), world frame);
    ``body_model`` the model that poses them (the free model for its vertex count, SMPL-H for 6 890),
    ``joints`` (J, 3) its posed joints and ``body_center`` (3,) the mid-hip point, in this frame;
    ``body_fit_gap`` (with ``check_mesh``) the largest distance (metres) between the mesh file and the
    fit posed by the model.
    These are None when not asked for, or (``body="optional"``) when no model is available, and
    ``body_note`` says why. ``obj`` None: the frame has no object fit. ``person_mask``, ``obj_mask``
    (H, W) bool when asked for.
    """

    sequence: str
    frame: str
    kinect: int
    calibration: ViewCalibration
    gender: str
    category: str
    body_vertices: np.ndarray
    body_faces: np.ndarray
    person_fit: dict[str, np.ndarray] | None = None
    body_model: Any = None
    joints: np.ndarray | None = None
    body_center: np.ndarray | None = None
    body_fit_gap: float | None = None
    body_note: str = ""
    obj: ObjectGroundTruth | None = None
    person_mask: np.ndarray | None = None
    obj_mask: np.ndarray | None = None


def load_view_ground_truth(root: BehaveRoot, sequence: str, frame: str, kinect: int, *,
                           body: BodyMode = "optional", check_mesh: bool = False,
                           require_object: bool = False, masks: bool = False, model_dir: str | None = None,
                           part_labels: str | None = None) -> ViewGroundTruth:
    """Read one frame's GT and move it into view ``kinect``'s colour camera frame.

    ``body``: "none" reads the person mesh only; "optional" also poses ``person_fit.pkl`` with the body
    model when one matches the mesh (else ``body_note`` says why not); "required" raises ValueError
    naming the mesh when no model matches. The body is posed for its joints alone (no skinning) unless
    ``check_mesh``, which poses the vertices too and measures ``body_fit_gap`` (a posed mesh whose
    vertex count differs from the file's raises ValueError). ``require_object``: a frame without
    object fit files is an error (else ``obj`` is None). ``masks``: read the view's person and object
    masks too. User SMPL-H files are looked up in ``model_dir`` (default ``$CHORE_BODY_MODELS``);
    ``part_labels``: CHORE's part file labelling the body model's vertices (None: the skinning-based
    parts). Raises :class:`BehaveFormatError` (naming the file) for missing or broken files.
    """
    seq = root.sequence(sequence)
    ref = seq.frame(frame)
    calib = root.calibration(seq, kinect)
    person_pkl, person_ply = ref.person_fit_paths()
    person_fit = read_person_fit(person_pkl) if body != "none" else None
    human_world, human_faces = read_mesh(person_ply)
    gt = ViewGroundTruth(sequence=seq.name, frame=ref.name, kinect=kinect, calibration=calib,
                         gender=seq.gender, category=seq.object,
                         body_vertices=calib.world_to_camera(human_world), body_faces=human_faces,
                         person_fit=person_fit)
    if person_fit is not None:
        _pose_fit(gt, human_world, person_ply, body == "required", check_mesh, model_dir, part_labels)

    object_pkl, object_ply = ref.object_fit_paths()
    if require_object or object_pkl.is_file() or object_ply.is_file():
        gt.obj = _object(root, seq.object, calib, object_pkl, object_ply)
    if masks:
        gt.person_mask, gt.obj_mask = read_view_masks(ref, kinect, calib)
    return gt


def _pose_fit(gt: ViewGroundTruth, human_world: np.ndarray, person_ply: Any, required: bool, check_mesh: bool,
              model_dir: str | None, part_labels: str | None) -> None:
    """Pose the person fit with its body model: joints, body centre and the fit gap, in ``gt``'s frame."""
    from chore_eval.body import body_center, shared_body_model_for_mesh  # torch only when posing

    try:
        model = shared_body_model_for_mesh(len(human_world), gt.gender, model_dir, part_labels)
    except (ValueError, OSError) as exc:  # no model of that size/gender, or no user files
        if required:
            raise ValueError(f"{person_ply}: {exc}") from exc
        gt.body_note = str(exc)
        return
    fit = gt.person_fit
    model_vertices, joints = model.pose_arrays(fit["pose"], fit["betas"], fit["trans"], vertices=check_mesh)
    if check_mesh:
        if model_vertices.shape != human_world.shape:
            raise ValueError(f"{person_ply}: {len(human_world)} vertices but the body model has "
                             f"{len(model_vertices)}")
        gt.body_fit_gap = float(np.abs(model_vertices - human_world).max())
    calib = gt.calibration
    gt.body_model = model
    gt.joints = calib.world_to_camera(joints)
    gt.body_center = calib.world_to_camera(np.asarray(body_center(joints), dtype=np.float64))


def _object(root: BehaveRoot, category: str, calib: ViewCalibration, pkl: Any, ply: Any) -> ObjectGroundTruth:
    fit = read_object_fit(pkl)
    try:
        template = root.template(category)
    except BehaveFormatError:
        template = None  # the fit's mesh is the geometry; a template only cross-checks it
    if ply.is_file() or template is None:
        mesh_world, faces = read_mesh(ply)  # (raises naming the file when it is missing)
        fit_gap = None
        if template is not None and len(template.vertices) == len(mesh_world):
            fit_gap = float(np.abs(template.posed(fit["angle"], fit["trans"]) - mesh_world).max())
    else:
        mesh_world, faces, fit_gap = template.posed(fit["angle"], fit["trans"]), template.faces, None
    R_wl, t_wl = calib.world_to_local
    return ObjectGroundTruth(vertices=calib.world_to_camera(mesh_world), faces=faces,
                             rotation=R_wl @ axis_angle_to_matrix(fit["angle"]),
                             translation=R_wl @ fit["trans"] + t_wl, template=template, fit_gap=fit_gap)


@dataclass
class GroundTruth:
    """One frame's GT as the metrics read it, in the view's colour camera frame (metres).

    ``recon``: the person mesh (and its 24 evaluation joints when asked for and a body model poses the
    fit), the object mesh on the template's faces with its pose; ``template_points``: the centred template
    (W, 3) the object pose acts on (None without an object); ``K`` (3, 3): the colour intrinsics;
    ``note``: why the joints are missing when they were asked for.
    """

    recon: Reconstruction
    template_points: np.ndarray | None
    K: np.ndarray
    note: str = ""


def load_ground_truth(root: BehaveRoot, sequence: str, frame: str, kinect: int, *, joints: bool = True,
                      model_dir: str | None = None) -> GroundTruth:
    """The GT meshes (and with ``joints`` the evaluation joints, when a body model matches) of one frame
    in view ``kinect``'s colour camera frame; user body models from ``model_dir``. Raises
    :class:`BehaveFormatError` for missing or broken files, and when the object fit's mesh and the
    category's template differ in vertex count."""
    gt = load_view_ground_truth(root, sequence, frame, kinect, body="optional" if joints else "none",
                                model_dir=model_dir)
    recon = Reconstruction(body_vertices=gt.body_vertices, body_faces=gt.body_faces,
                           joints=None if gt.joints is None else _evaluation_joints(gt.joints))
    template_points = None
    if gt.obj is not None:
        template = gt.obj.template if gt.obj.template is not None else root.template(gt.category)
        obj_ply = root.sequence(sequence).frame(frame).object_fit_paths()[1]
        if obj_ply.is_file() and len(gt.obj.vertices) != len(template.vertices):
            raise BehaveFormatError(obj_ply, "wrong shape", f"{len(gt.obj.vertices)} vertices, the template "
                                    f"has {len(template.vertices)}")
        recon.object_vertices = gt.obj.vertices
        recon.object_faces = template.faces
        recon.object_rotation = gt.obj.rotation
        recon.object_translation = gt.obj.translation
        template_points = template.centred
    note = f"joint metrics skipped: {gt.body_note}" if gt.body_note else ""
    return GroundTruth(recon=recon, template_points=template_points, K=gt.calibration.color_K, note=note)


def _evaluation_joints(joints: np.ndarray) -> np.ndarray:
    """The 24 evaluation joints (J, 3) of posed joints (:func:`chore_eval.body.evaluation_joints`)."""
    from chore_eval.body import evaluation_joints  # torch only where a body is posed

    return evaluation_joints(joints)
