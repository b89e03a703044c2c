"""Finding and reading SMPL / SMPL-H model files (official ``.pkl`` without chumpy, ``.npz``) and the
shipped free model; ``load_body_model`` is the toolkit's one entry point for body models.

Model directory: the ``model_dir`` argument, else the ``CHORE_BODY_MODELS`` environment variable.
Accepted names (any letter case), in the folder itself or its ``smplh/`` / ``smpl/`` sub-folder:
``SMPLH_MALE.pkl`` (smplx layout), ``SMPLH_male.pkl`` (BEHAVE), ``smplh_male.npz``,
``<gender>/model.npz`` (AMASS / MANO "extended SMPL+H" layout) for SMPL-H; ``SMPL_MALE.pkl``,
``SMPL_male.pkl``, ``basicModel_m_lbs_10_207_0_v1.0.0.pkl`` (official SMPL 1.0 download) for SMPL,
``basicModel_neutral_lbs_10_207_0_v1.0.0.pkl`` for the neutral SMPL.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import zipfile
from pathlib import Path

import numpy as np
import scipy.sparse

from chore_eval.body.keypoints import LANDMARK_NAMES, SMPL_LANDMARKS
from chore_eval.body.model import BodyModel, BodyModelData
from chore_eval.body.parts import read_part_labels
from chore_eval.body.skeleton import NUM_SMPL_JOINTS, NUM_SMPLH_JOINTS
from chore_eval.common.safe_pickle import load_pickle_dict

__all__ = [
    "BodyModelError",
    "BodyModelNotFoundError",
    "MODEL_DIR_ENV",
    "MODELS",
    "GENDERS",
    "find_model_file",
    "read_model_file",
    "load_body_model",
    "body_model_for_mesh",
    "model_name_for_mesh",
    "shared_body_model",
    "shared_body_model_for_mesh",
    "free_model_path",
    "free_model_num_vertices",
    "FREE_BUILD_LIBRARIES",
    "free_model_build_versions",
]

MODEL_DIR_ENV = "CHORE_BODY_MODELS"
MODELS = ("free", "smplh", "smpl")
GENDERS = ("neutral", "male", "female")
_DATA_DIR = Path(__file__).resolve().parent / "data"
SMPL_NUM_VERTICES = 6890

_WHERE = {
    "smplh": "SMPL-H model files come from https://mano.is.tue.mpg.de (register, download 'Extended SMPL+H "
    "model' or 'Models & Code'); BEHAVE uses SMPLH_male.pkl / SMPLH_female.pkl",
    "smpl": "SMPL model files come from https://smpl.is.tue.mpg.de (register, download SMPL for Python)",
}


class BodyModelError(ValueError):
    """A body model file is unreadable or lacks what a SMPL-family model needs."""


class BodyModelNotFoundError(FileNotFoundError):
    """No model file for the requested model and gender in the searched folders."""


#: Libraries whose versions a free-model file records (its ``build_versions`` key, a JSON object).
FREE_BUILD_LIBRARIES = ("anny", "warp-lang", "trimesh", "numpy", "scipy", "torch")


def free_model_path(gender: str = "neutral") -> Path:
    """Path of the shipped free model file for ``gender``."""
    _check_gender(gender)
    return _DATA_DIR / f"free_smplh_{gender}.npz"


def free_model_build_versions(path: str | Path | None = None) -> dict[str, str]:
    """``{library: version}`` recorded in a free-model file (default: the shipped neutral one); ``{}`` for
    a file without the record."""
    path = free_model_path("neutral") if path is None else Path(path)
    with np.load(path, allow_pickle=False) as data:
        if "build_versions" not in data.files:
            return {}
        text = str(data["build_versions"])
    try:
        versions = json.loads(text)
    except json.JSONDecodeError:
        raise BodyModelError(f"{path}: build_versions is not a JSON object: {text[:80]!r}") from None
    if not isinstance(versions, dict):
        raise BodyModelError(f"{path}: build_versions is not a JSON object: {text[:80]!r}")
    return {str(k): str(v) for k, v in versions.items()}


def _check_gender(gender: str) -> None:
    if gender not in GENDERS:
        raise ValueError(f"unknown gender {gender!r}; expected one of {', '.join(GENDERS)}")


def _candidate_names(model: str, gender: str) -> list[str]:
    g1 = {"male": "m", "female": "f", "neutral": "neutral"}[gender]
    if model == "smplh":
        return [f"smplh_{gender}.pkl", f"smplh_{gender}.npz", f"{gender}/model.npz"]
    return [
        f"smpl_{gender}.pkl",
        f"smpl_{gender}.npz",
        f"basicmodel_{g1}_lbs_10_207_0_v1.0.0.pkl",
        f"basicmodel_{g1}_lbs_10_207_0_v1.1.0.pkl",
    ]


def _resolve_dir(model_dir: str | Path | None) -> Path | None:
    if model_dir is not None:
        return Path(model_dir)
    env = os.environ.get(MODEL_DIR_ENV)
    return Path(env) if env else None


def _find_case_insensitive(folder: Path, relative: str) -> Path | None:
    current = folder
    for part in relative.split("/"):
        if not current.is_dir():
            return None
        matches = sorted(p for p in current.iterdir() if p.name.lower() == part)
        if not matches:
            return None
        current = matches[0]
    return current if current.is_file() else None


def find_model_file(model: str, gender: str, model_dir: str | Path | None = None) -> Path:
    """The user's SMPL-H or SMPL file for ``gender`` (see the module docstring for names and folders)."""
    if model not in ("smplh", "smpl"):
        raise ValueError(f"find_model_file looks for user files of 'smplh' or 'smpl', not {model!r}")
    _check_gender(gender)
    folder = _resolve_dir(model_dir)
    names = _candidate_names(model, gender)
    if folder is None:
        raise BodyModelNotFoundError(
            f"no {model.upper()} {gender} model file: no model folder given; pass --model-dir or set "
            f"{MODEL_DIR_ENV} to the folder holding {names[0]} (any letter case). {_WHERE[model]}"
        )
    searched = [folder, folder / model]
    for where in searched:
        for name in names:
            found = _find_case_insensitive(where, name)
            if found is not None:
                return found
    raise BodyModelNotFoundError(
        f"no {model.upper()} {gender} model file: looked for {', '.join(names)} (any letter case) in "
        f"{', '.join(str(p) for p in searched)}. {_WHERE[model]}"
    )


def _dense(value: object, source: str, key: str) -> np.ndarray:
    if scipy.sparse.issparse(value):
        return np.asarray(value.toarray(), dtype=np.float64)
    array = np.asarray(value)
    if array.dtype == object:
        raise BodyModelError(f"{source}: field {key!r} is not a numeric array (got {type(value).__name__})")
    return array.astype(np.float64) if array.dtype.kind == "f" else array


def _read_npz(path: Path) -> dict[str, object]:
    try:
        with np.load(path, allow_pickle=False) as data:
            skip_posedirs = "pose_correctives" in data.files and not bool(data["pose_correctives"])
            out: dict[str, object] = {}
            for key in data.files:
                if key == "posedirs" and skip_posedirs:
                    continue
                try:
                    out[key] = data[key]
                except ValueError:  # object arrays need pickle: not read, not needed
                    continue
            return out
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        raise BodyModelError(f"{path}: unreadable .npz ({exc})") from None


@functools.lru_cache(maxsize=16)
def _read_model_file_cached(path: str, mtime: float) -> BodyModelData:
    return _parse_model(Path(path))


def read_model_file(path: str | Path) -> BodyModelData:
    """Read a SMPL / SMPL-H / free-model file (``.pkl`` through the allow-list unpickler, or ``.npz``)."""
    path = Path(path)
    try:
        mtime = path.stat().st_mtime
    except OSError as exc:
        raise BodyModelNotFoundError(f"{path}: cannot read body model file ({exc.strerror})") from None
    return _read_model_file_cached(str(path.resolve()), mtime)


_REQUIRED_FIELDS = ("v_template", "shapedirs", "J_regressor", "weights", "kintree_table", "f")


def _read_raw(path: Path) -> dict[str, object]:
    """The fields of a ``.pkl`` (allow-list unpickler) or ``.npz`` model file, as stored."""
    if path.suffix.lower() == ".pkl":
        return load_pickle_dict(path, BodyModelError, "model arrays")
    if path.suffix.lower() == ".npz":
        return _read_npz(path)
    raise BodyModelError(f"{path}: unsupported body model file type {path.suffix!r} (need .pkl or .npz)")


def _required_fields(raw: dict[str, object], source: str) -> dict[str, np.ndarray]:
    """The fields every SMPL-family file has, as dense arrays; BodyModelError names the missing ones."""
    missing = [k for k in _REQUIRED_FIELDS if k not in raw]
    if missing:
        raise BodyModelError(f"{source}: not a SMPL-family model file: missing {', '.join(missing)}")
    return {k: _dense(raw[k], source, k) for k in _REQUIRED_FIELDS}


def _check_skinning(fields: dict[str, np.ndarray], source: str) -> tuple[int, int]:
    """(V, J) after checking v_template (V, 3), weights (V, J) with J 52 (SMPL-H) or 24 (SMPL),
    shapedirs (V, 3, L) and J_regressor (J, V)."""
    template = fields["v_template"]
    if template.ndim != 2 or template.shape[1] != 3:
        raise BodyModelError(f"{source}: v_template has shape {template.shape}, expected (V, 3)")
    num_v = template.shape[0]
    weights = fields["weights"]
    num_j = weights.shape[1] if weights.ndim == 2 else -1
    if num_j not in (NUM_SMPLH_JOINTS, NUM_SMPL_JOINTS) or weights.shape[0] != num_v:
        raise BodyModelError(
            f"{source}: weights have shape {weights.shape}, expected ({num_v}, 52) for SMPL-H "
            f"or ({num_v}, 24) for SMPL"
        )
    shapedirs = fields["shapedirs"]
    if shapedirs.ndim != 3 or shapedirs.shape[:2] != (num_v, 3):
        raise BodyModelError(f"{source}: shapedirs have shape {shapedirs.shape}, expected ({num_v}, 3, L)")
    regressor = fields["J_regressor"]
    if regressor.shape != (num_j, num_v):
        raise BodyModelError(
            f"{source}: J_regressor has shape {regressor.shape}, expected ({num_j}, {num_v})"
        )
    return num_v, num_j


def _parents(kintree_table: np.ndarray, num_j: int, source: str) -> np.ndarray:
    """Parent joint index per joint (J,) int64 from kintree_table (2, J); -1 for the root."""
    kintree = np.asarray(kintree_table).astype(np.int64)
    if kintree.ndim != 2 or kintree.shape[1] != num_j:
        raise BodyModelError(f"{source}: kintree_table has shape {kintree.shape}, expected (2, {num_j})")
    parents = kintree[0].copy()
    parents[(parents < 0) | (parents >= num_j)] = -1
    return parents


def _faces(f: np.ndarray, num_v: int, source: str) -> np.ndarray:
    """Triangles (F, 3) int64, each index a vertex in 0..V-1."""
    faces = np.asarray(f).astype(np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= num_v:
        raise BodyModelError(
            f"{source}: faces 'f' have shape {faces.shape} or indices outside 0..{num_v - 1}"
        )
    return faces


def _posedirs(raw: dict[str, object], num_v: int, num_j: int, source: str) -> np.ndarray | None:
    """Pose correctives (9(J−1), 3V) from the file's posedirs (V, 3, 9(J−1)); None when absent or all zero."""
    if "posedirs" not in raw:
        return None
    pd = _dense(raw["posedirs"], source, "posedirs")
    expected = 9 * (num_j - 1)
    if pd.shape != (num_v, 3, expected):
        raise BodyModelError(f"{source}: posedirs have shape {pd.shape}, expected ({num_v}, 3, {expected})")
    return pd.reshape(num_v * 3, expected).T if np.any(pd) else None


def _landmarks(raw: dict[str, object], num_v: int) -> dict[str, int] | None:
    """BODY_25 landmark vertex ids: the file's own, else SMPL's for a 6890-vertex mesh; None when any
    of ``LANDMARK_NAMES`` is missing."""
    landmarks = None
    if "landmark_names" in raw and "landmark_ids" in raw:
        landmarks = {
            str(n): int(i)
            for n, i in zip(np.asarray(raw["landmark_names"]), np.asarray(raw["landmark_ids"]), strict=True)
        }
    elif num_v == SMPL_NUM_VERTICES:
        landmarks = dict(SMPL_LANDMARKS)
    if landmarks is not None and any(n not in landmarks for n in LANDMARK_NAMES):
        return None
    return landmarks


def _parse_model(path: Path) -> BodyModelData:
    source = str(path)
    raw = _read_raw(path)
    fields = _required_fields(raw, source)
    num_v, num_j = _check_skinning(fields, source)
    parents = _parents(fields["kintree_table"], num_j, source)
    faces = _faces(fields["f"], num_v, source)
    posedirs = _posedirs(raw, num_v, num_j, source)
    gender = str(np.asarray(raw["gender"])) if "gender" in raw else ""
    is_free = "free_model_version" in raw
    name = "free" if is_free else ("smplh" if num_j == NUM_SMPLH_JOINTS else "smpl")
    template, shapedirs = fields["v_template"], fields["shapedirs"]
    regressor, weights = fields["J_regressor"], fields["weights"]
    for array in (template, shapedirs, posedirs, regressor, weights, parents, faces):
        if array is not None:
            array.flags.writeable = False  # shared through the cache; BodyModel takes copies
    return BodyModelData(
        name=name,
        gender=gender,
        template=template,
        shapedirs=shapedirs,
        posedirs=posedirs,
        regressor=regressor,
        weights=weights,
        parents=parents,
        faces=faces,
        landmarks=_landmarks(raw, num_v),
        source=source,
    )


def load_body_model(
    model: str = "free",
    gender: str = "neutral",
    model_dir: str | Path | None = None,
    part_labels: str | Path | None = None,
) -> BodyModel:
    """The body model ``model`` ("free" | "smplh" | "smpl") for ``gender`` ("neutral" | "male" | "female").

    "free" reads the shipped free model; "smplh" and "smpl" look for the user's files in ``model_dir`` or
    ``$CHORE_BODY_MODELS``. ``part_labels``: CHORE's per-vertex part file (``smpl_parts_dense.pkl``) to
    use instead of the skinning-based labels (``parts.read_part_labels``; it must label this model's
    vertices). Raises ``BodyModelNotFoundError`` (naming the files and folders searched),
    ``BodyModelError`` (a file that is not a usable model) or ``PartLabelsError``.
    """
    if model not in MODELS:
        raise ValueError(f"unknown body model {model!r}; expected one of {', '.join(MODELS)}")
    _check_gender(gender)
    if model == "free":
        path = free_model_path(gender)
        if not path.is_file():
            raise BodyModelNotFoundError(
                f"{path}: the shipped free body model file is missing; rebuild it with "
                "`chore-body build-free chore_eval/body/data`"
            )
    else:
        path = find_model_file(model, gender, model_dir)
    data = read_model_file(path)
    if model == "smplh" and data.parents.shape[0] != NUM_SMPLH_JOINTS:
        raise BodyModelError(f"{path}: has {data.parents.shape[0]} joints; a SMPL-H model has 52")
    if model == "smpl" and data.parents.shape[0] != NUM_SMPL_JOINTS:
        raise BodyModelError(f"{path}: has {data.parents.shape[0]} joints; a SMPL model has 24")
    if not data.gender:
        data = dataclasses.replace(data, gender=gender)
    body = BodyModel(data)
    if part_labels is not None:
        body.use_part_labels(read_part_labels(part_labels, body.num_vertices), str(part_labels))
    return body


@functools.cache
def _free_num_vertices() -> int:
    with np.load(free_model_path("neutral"), allow_pickle=False) as data:
        return int(data["v_template"].shape[0])


def free_model_num_vertices() -> int:
    """Vertex count of the shipped free model (the same for every gender)."""
    return _free_num_vertices()


def model_name_for_mesh(num_vertices: int) -> str:
    """The body model ("free" | "smplh") whose meshes have ``num_vertices``: the free model when it
    matches, else SMPL-H (6890 vertices). Raises BodyModelError for any other count."""
    if num_vertices == _free_num_vertices():
        return "free"
    if num_vertices == SMPL_NUM_VERTICES:
        return "smplh"
    raise BodyModelError(
        f"no body model with {num_vertices} vertices: the free model has {_free_num_vertices()}, "
        f"SMPL-H has {SMPL_NUM_VERTICES}"
    )


def body_model_for_mesh(
    num_vertices: int,
    gender: str,
    model_dir: str | Path | None = None,
    part_labels: str | Path | None = None,
) -> BodyModel:
    """The model whose meshes have ``num_vertices`` (:func:`model_name_for_mesh`), freshly loaded;
    ``part_labels`` as in :func:`load_body_model` (a 6890-vertex file cannot label the free model:
    PartLabelsError). Readers of ground-truth fits use :func:`shared_body_model_for_mesh`."""
    _check_gender(gender)
    return load_body_model(model_name_for_mesh(num_vertices), gender, model_dir, part_labels=part_labels)


@functools.lru_cache(maxsize=16)
def _shared_body_model(model: str, gender: str, model_dir: str | None, part_labels: str | None) -> BodyModel:
    return load_body_model(model, gender, model_dir, part_labels=part_labels)


def shared_body_model(
    model: str = "free",
    gender: str = "neutral",
    model_dir: str | Path | None = None,
    part_labels: str | Path | None = None,
) -> BodyModel:
    """:func:`load_body_model`, built once per process and shared by every caller: the process-wide
    model cache (each worker of a pool builds its own). Keyed by the folder searched (``model_dir`` or
    ``$CHORE_BODY_MODELS`` at the time of the call) and the part-label file. Treat the model as
    read-only (no ``.to()``, no changed buffers); load a private one with :func:`load_body_model` to move
    it to another device."""
    folder = None if model == "free" else _resolve_dir(model_dir)
    return _shared_body_model(model, gender, None if folder is None else str(folder),
                              None if part_labels is None else str(part_labels))


def shared_body_model_for_mesh(
    num_vertices: int,
    gender: str,
    model_dir: str | Path | None = None,
    part_labels: str | Path | None = None,
) -> BodyModel:
    """The shared model (:func:`shared_body_model`) whose meshes have ``num_vertices``."""
    _check_gender(gender)
    return shared_body_model(model_name_for_mesh(num_vertices), gender, model_dir, part_labels)
