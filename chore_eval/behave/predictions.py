"""Predictions laid out like the BEHAVE frames they reconstruct, and RHOBIN-challenge ``results.pkl`` files.

Layout (one folder per frame, one file pair per view and part, all in that view's colour camera frame,
metres)::

    PRED_ROOT/<sequence>/<frame>/k<view>.person.pkl   {"pose": (156,) or (72,), "betas": (10,), "trans": (3,)}
    PRED_ROOT/<sequence>/<frame>/k<view>.person.ply   the posed body mesh
    PRED_ROOT/<sequence>/<frame>/k<view>.object.pkl   {"rotation": (3, 3), "translation": (3,), "scale": ()}
    PRED_ROOT/<sequence>/<frame>/k<view>.object.ply   the posed object template

The object pose acts on the template centred on its vertex mean (BEHAVE convention):
v' = scale·R·(v − mean(v)) + translation. Either file of a pair may be missing (a ``.ply`` alone is a
mesh without parameters; a ``.pkl`` alone is posed by the scorer); a view without any person file has no
prediction, and a view without object files is a human-only prediction. Every ``.pkl`` is read through the
allow-list unpickler. ``PRED_ROOT/run.json`` is the record of the run that wrote the folder (written by
:mod:`chore_eval.methods.records`, read by :func:`read_run_record`).

In memory a view's prediction is a :class:`Prediction` of a :class:`PersonPrediction` and an optional
:class:`ObjectPrediction`: what every method returns, what the writer takes and the readers give back.
The records check their shapes when made (ValueError naming the field).
"""

from __future__ import annotations

import json
import pickle
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave.errors import BehaveFormatError
from chore_eval.behave.readers import fit_array, fit_value, load_fit_pickle, read_mesh
from chore_eval.behave.templates import ObjectTemplate
from chore_eval.behave.writer import write_mesh
from chore_eval.common.atomic import write_bytes_atomic

__all__ = [
    "PersonPrediction", "ObjectPrediction", "Prediction", "PredictionMissingError", "prediction_paths",
    "write_prediction", "read_prediction", "RUN_RECORD", "read_run_record",
    "read_rhobin_results", "rhobin_image_id",
]

#: The record of the run that wrote a prediction folder (its method, dataset, settings and counts).
RUN_RECORD = "run.json"


def read_run_record(pred_root: str | Path) -> dict[str, Any] | None:
    """The ``run.json`` of the prediction folder ``pred_root``, None when it has none or it is
    unreadable."""
    try:
        record = json.loads((Path(pred_root) / RUN_RECORD).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


ROTATION_TOLERANCE = 1e-3


class PredictionMissingError(ValueError):
    """A view has no prediction files at all."""


def _name(value: Any) -> str:
    return str(getattr(value, "name", value))


def prediction_paths(pred_root: str | Path, sequence: Any, frame: Any, kinect: int) -> dict[str, Path]:
    """Paths of the four files of one view: keys person_pkl, person_ply, object_pkl, object_ply."""
    folder = Path(pred_root) / _name(sequence) / _name(frame)
    return {f"{part}_{ext}": folder / f"k{int(kinect)}.{'object' if part == 'object' else 'person'}.{ext}"
            for part in ("person", "object") for ext in ("pkl", "ply")}


def _array(value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.size != int(np.prod(shape)):
        raise ValueError(f"{what}: expected {shape} values, got shape {array.shape}")
    array = array.reshape(shape)
    if not np.isfinite(array).all():
        raise ValueError(f"{what}: holds NaN or inf")
    return array


def _check_rotation(R: np.ndarray, where: str) -> None:
    if not (np.allclose(R @ R.T, np.eye(3), atol=ROTATION_TOLERANCE) and np.linalg.det(R) > 0):
        raise ValueError(f"{where}: 'rotation' is not a rotation matrix (det {np.linalg.det(R):.4f})")


def _mesh(vertices: Any, faces: Any, what: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    if vertices is None:
        if faces is not None:
            raise ValueError(f"{what}: faces without vertices")
        return None, None
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not np.isfinite(vertices).all():
        raise ValueError(f"{what} vertices: expected finite (V, 3) values, got shape {vertices.shape}")
    if faces is not None:
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
            raise ValueError(f"{what} faces: expected (F, 3) integers, got {faces.shape} {faces.dtype}")
        faces = faces.astype(np.int64, copy=False)
    return vertices, faces


def _set_mesh(record: Any, what: str, has_parameters: bool, parameters: str) -> None:
    """Check and store a frozen record's (vertices, faces); it needs them or its ``parameters``."""
    vertices, faces = _mesh(record.vertices, record.faces, what)
    if vertices is None and not has_parameters:
        raise ValueError(f"the {what} prediction needs {parameters} or vertices")
    object.__setattr__(record, "vertices", vertices)
    object.__setattr__(record, "faces", faces)


@dataclass(frozen=True)
class PersonPrediction:
    """A predicted body in the view's colour camera frame (metres): body-model parameters, a mesh, or
    both. ``pose`` (72,) SMPL or (156,) SMPL-H axis-angle (radians) with ``betas`` (10,) and ``trans``
    (3,) (zeros when not given), posed by the scorer with the GT's body model; ``vertices`` (V, 3) with
    ``faces`` (F, 3) int64 (None: a results.pkl mesh, scored with the GT body's faces). float64."""

    pose: np.ndarray | None = None
    betas: np.ndarray | None = None
    trans: np.ndarray | None = None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.pose is not None:
            pose = np.asarray(self.pose, dtype=np.float64).reshape(-1)
            if pose.size not in (72, 156):
                raise ValueError(f"person pose: expected 72 or 156 values, got {pose.size}")
            if self.betas is None:
                raise ValueError("person pose: given without betas")
            object.__setattr__(self, "pose", _array(pose, pose.shape, "person pose"))
            object.__setattr__(self, "betas", _array(self.betas, (10,), "person betas"))
            trans = np.zeros(3) if self.trans is None else self.trans
            object.__setattr__(self, "trans", _array(trans, (3,), "person trans"))
        elif self.betas is not None or self.trans is not None:
            raise ValueError("person betas/trans: given without a pose")
        _set_mesh(self, "person", self.pose is not None, "a pose (with betas)")

    @property
    def has_parameters(self) -> bool:
        """Whether pose, betas and trans are known (a scorer can pose the body and its joints)."""
        return self.pose is not None


@dataclass(frozen=True)
class ObjectPrediction:
    """A predicted object in the view's colour camera frame (metres): a pose of the category's template,
    a mesh, or both. ``rotation`` (3, 3), ``translation`` (3,) and ``scale`` act on the template centred
    on its vertex mean: v' = scale·R·(v − mean(v)) + translation; ``vertices`` (V, 3) with ``faces``
    (F, 3) int64 (None: the template's faces). float64."""

    rotation: np.ndarray | None = None
    translation: np.ndarray | None = None
    scale: float = 1.0
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.rotation is not None:
            R = _array(self.rotation, (3, 3), "object rotation")
            _check_rotation(R, "object prediction")
            if self.translation is None:
                raise ValueError("object rotation: given without a translation")
            object.__setattr__(self, "rotation", R)
            object.__setattr__(self, "translation", _array(self.translation, (3,), "object translation"))
        elif self.translation is not None:
            raise ValueError("object translation: given without a rotation")
        scale = float(self.scale)
        if not np.isfinite(scale) or scale <= 0:
            raise ValueError(f"object scale: expected a positive number, got {self.scale}")
        object.__setattr__(self, "scale", scale)
        _set_mesh(self, "object", self.rotation is not None, "a pose (rotation, translation)")

    @property
    def has_pose(self) -> bool:
        """Whether rotation and translation are known (the object-pose metrics need them)."""
        return self.rotation is not None

    def mesh(self, template: ObjectTemplate | None) -> tuple[np.ndarray, np.ndarray]:
        """(V, 3) vertices and (F, 3) faces of the predicted object: its own vertices (with its faces, or
        the template's), else the category's ``template`` posed by the prediction. ValueError when it
        has no vertices and no template is given."""
        if self.vertices is not None:
            faces = self.faces if self.faces is not None else None if template is None else template.faces
            if faces is None:
                raise ValueError("the object prediction has vertices but no faces, and no template")
            return self.vertices, faces
        if template is None:
            raise ValueError("the object prediction has no mesh and no template to pose")
        return self.scale * template.centred @ self.rotation.T + self.translation, template.faces


@dataclass(frozen=True)
class Prediction:
    """One view's prediction: the person and the object (None: a human-only prediction), both in that
    view's colour camera frame; ``source`` says where it was read from (empty for a fresh one);
    ``rescue`` the fitter's overlap rescue record (:meth:`chore_eval.fitting.rescue.OverlapRescue.to_json`,
    None when the method has none or the prediction was read back), which the run writes to
    ``k<view>.overlap.json``, not to the prediction files."""

    person: PersonPrediction
    obj: ObjectPrediction | None = None
    source: str = ""
    rescue: dict[str, Any] | None = None

    @property
    def human_only(self) -> bool:
        return self.obj is None


def write_prediction(pred_root: str | Path, sequence: Any, frame: Any, kinect: int,
                     person: PersonPrediction | None = None,
                     obj: ObjectPrediction | None = None) -> list[Path]:
    """Write one view's prediction (camera frame of view ``kinect``, metres); returns the files written.

    Parameters go to the ``.pkl`` files, meshes (vertices with faces) to the ``.ply`` files.
    ``sequence`` and ``frame`` are names or objects with a ``name``. Every file is written atomically.
    """
    paths = prediction_paths(pred_root, sequence, frame, kinect)
    written: list[Path] = []
    if person is None and obj is None:
        raise ValueError("write_prediction needs a person, an object or both")
    if person is not None:
        if person.has_parameters:
            params = {"pose": person.pose, "betas": person.betas, "trans": person.trans}
            write_bytes_atomic(paths["person_pkl"], pickle.dumps(params, protocol=4))
            written.append(paths["person_pkl"])
        if person.vertices is not None:
            written.append(_write_mesh(paths["person_ply"], person.vertices, person.faces))
    if obj is not None:
        if obj.has_pose:
            params = {"rotation": obj.rotation, "translation": obj.translation,
                      "scale": np.float64(obj.scale)}
            write_bytes_atomic(paths["object_pkl"], pickle.dumps(params, protocol=4))
            written.append(paths["object_pkl"])
        if obj.vertices is not None:
            written.append(_write_mesh(paths["object_ply"], obj.vertices, obj.faces))
    return written


def _write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray | None) -> Path:
    if faces is None:
        raise ValueError(f"{path.name}: a mesh needs its faces to be written")
    return write_mesh(path, vertices, faces)


def _read_person(pkl: Path, ply: Path) -> PersonPrediction | None:
    out: dict[str, Any] = {}
    if pkl.is_file():
        data = load_fit_pickle(pkl)
        out["pose"] = fit_array(pkl, data, "pose", (156, 72))
        out["betas"] = fit_array(pkl, data, "betas", (10,))
        out["trans"] = fit_array(pkl, data, "trans", (3,))
    if ply.is_file():
        out["vertices"], out["faces"] = read_mesh(ply)
    return PersonPrediction(**out) if out else None


def _pkl_array(path: Path, data: Any, key: str, shape: tuple[int, ...]) -> np.ndarray:
    """``data[key]`` as a finite float64 array of ``shape``; BehaveFormatError naming the file otherwise."""
    value = fit_value(path, data, key)
    try:
        return _array(value, shape, f"'{key}'")
    except (TypeError, ValueError) as exc:
        raise BehaveFormatError(path, "bad content", str(exc)) from None


def _read_object(pkl: Path, ply: Path) -> ObjectPrediction | None:
    out: dict[str, Any] = {}
    if pkl.is_file():
        data = load_fit_pickle(pkl)
        R = _pkl_array(pkl, data, "rotation", (3, 3))
        try:
            _check_rotation(R, "'rotation'")
        except ValueError as exc:
            raise BehaveFormatError(pkl, "bad content", str(exc)) from None
        out["rotation"] = R
        out["translation"] = _pkl_array(pkl, data, "translation", (3,))
        out["scale"] = float(_pkl_array(pkl, data, "scale", ())) if "scale" in data else 1.0
    if ply.is_file():
        out["vertices"], out["faces"] = read_mesh(ply)
    return ObjectPrediction(**out) if out else None


def read_prediction(pred_root: str | Path, sequence: Any, frame: Any, kinect: int) -> Prediction:
    """Read one view's prediction.

    Raises :class:`PredictionMissingError` when the view has no person file, and
    :class:`~chore_eval.behave.errors.BehaveFormatError` (naming the file) when a file is unreadable.
    """
    paths = prediction_paths(pred_root, sequence, frame, kinect)
    person = _read_person(paths["person_pkl"], paths["person_ply"])
    if person is None:
        raise PredictionMissingError(f"no prediction {paths['person_pkl'].with_suffix('.{pkl,ply}')}")
    obj = _read_object(paths["object_pkl"], paths["object_ply"])
    return Prediction(person=person, obj=obj, source=str(paths["person_pkl"].parent))


_IMAGE_ID = re.compile(r"^(?P<seq>.+?)[/_](?P<frame>t\d+\.\d+)[/_]k(?P<kinect>\d+)$")


def rhobin_image_id(sequence: Any, frame: Any, kinect: int) -> str:
    """The image id this toolkit uses in per-image ``results.pkl`` files: ``<sequence>/<frame>/k<view>``."""
    return f"{_name(sequence)}/{_name(frame)}/k{int(kinect)}"


def _rhobin_entry(where: str, person: dict[str, Any], obj: dict[str, Any] | None) -> Prediction:
    try:
        params: dict[str, Any] = {}
        if person.get("pose") is not None:
            params = {"pose": person["pose"], "betas": _array(person["betas"], (10,), "betas"),
                      "trans": _array(person.get("trans", np.zeros(3)), (3,), "trans")}
        if person.get("vertices") is None and not params:
            raise ValueError("no 'pose'/'betas' and no 'vertices'")
        out_person = PersonPrediction(**params, vertices=person.get("vertices"))
        out_obj = None
        if obj is not None:
            scale = float(obj.get("scale", 1.0))
            # The challenge poses (R·v + t)·s; the layout's s·R·v + t' needs t' = s·t.
            translation = scale * _array(obj["translation"], (3,), "obj_trans")
            out_obj = ObjectPrediction(rotation=_array(obj["rotation"], (3, 3), "obj_rot"),
                                       translation=translation, scale=scale)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    return Prediction(person=out_person, obj=out_obj, source=where)


def read_rhobin_results(path: str | Path, kinect: int = 1) -> dict[tuple[str, str, int], Prediction]:
    """Load a RHOBIN-challenge ``results.pkl`` (allow-list unpickler): {(sequence, frame, view): Prediction}.

    Two layouts are accepted, both in the scored view's colour camera frame:

    - per sequence (CVPR'23 challenge): ``{seq: {"frames": [frame names], "poses" (T, 72|156), "betas" (T,
      10), "trans" (T, 3), "obj_rots" (T, 3, 3), "obj_trans" (T, 3), "obj_scales" optional (T,)}}``; the
      frames are those of view ``kinect``;
    - per image (CVPR'24 challenge): ``{image_id: {"pose", "betas", "trans" | "vertices", "obj_rot",
      "obj_trans"}}`` with image ids ``<sequence>/<frame>/k<view>`` (``_`` separators accepted too).

    Entries without object keys are human-only. A malformed entry raises ValueError naming the file and key.

    Object pose: the challenge's evaluator (``compute_overts_pred``) poses the template as
    (R·v + t)·s, CHORE's s·(R·v + t) (the scale acts about the camera centre), so with s ≈ 1.1 and
    t ≈ 2.2 m the object sits ~20 cm deeper than the layout's s·R·v + t would put it. The returned
    predictions are in the layout's convention: translation = s·t. The CVPR'24 per-image evaluator
    has no scale; an ``obj_scale`` there (accepted as an extension) follows the same rule.
    """
    path = Path(path)
    data = load_fit_pickle(path)
    if not isinstance(data, dict):
        raise BehaveFormatError(path, "bad content", f"expected a dict, got {type(data).__name__}")
    out: dict[tuple[str, str, int], Prediction] = {}
    for key, entry in data.items():
        where = f"{path}: entry {key!r}"
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: expected a dict, got {type(entry).__name__}")
        if "frames" in entry:
            frames = [str(f) for f in entry["frames"]]
            has_obj = "obj_rots" in entry
            for i, frame in enumerate(frames):
                try:
                    person = {"pose": entry["poses"][i], "betas": entry["betas"][i],
                              "trans": entry["trans"][i]}
                    obj = None
                    if has_obj:
                        scales = entry.get("obj_scales")
                        obj = {"rotation": entry["obj_rots"][i], "translation": entry["obj_trans"][i],
                               "scale": 1.0 if scales is None else scales[i]}
                except (KeyError, IndexError, TypeError) as exc:
                    raise ValueError(f"{where}, frame {frame}: missing or short array ({exc})") from None
                out[(str(key), frame, int(kinect))] = _rhobin_entry(f"{where}, frame {frame}", person, obj)
        else:
            match = _IMAGE_ID.match(str(key))
            if match is None:
                raise ValueError(f"{where}: image id is not '<sequence>/<frame>/k<view>'")
            obj = None
            if "obj_rot" in entry:
                obj = {"rotation": entry["obj_rot"], "translation": entry.get("obj_trans"),
                       "scale": entry.get("obj_scale", 1.0)}
            ident = (match["seq"], match["frame"], int(match["kinect"]))
            out[ident] = _rhobin_entry(where, entry, obj)
    return out
