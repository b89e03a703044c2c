"""Readers for the files of one BEHAVE frame: images, depth, OpenPose, FrankMocap, GT fits, meshes.

Every reader raises :class:`BehaveFormatError` naming the file and the problem. Images are returned in
RGB order; depth in metres (float32, 0 where the sensor saw nothing). Fits are read through the
allow-list unpickler and checked for shape and finiteness.
"""

from __future__ import annotations

import json
import os
import stat
import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from chore_eval.behave.errors import BehaveFormatError
from chore_eval.common.safe_pickle import PickleReadError, UnsafePickleError, load_pickle

__all__ = [
    "read_color", "read_mask", "read_mask_values", "read_depth", "read_openpose", "read_mocap",
    "read_person_fit", "read_object_fit", "read_mesh", "read_json", "read_image_size", "load_fit_pickle",
    "fit_value",
    "fit_array",
]

MASK_THRESHOLD = 127  # BEHAVE masks are jpgs: a pixel is inside when its grey value is > 127


def _require_file(path: str | Path) -> None:
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise BehaveFormatError(path, "missing") from None
    except OSError as exc:
        raise BehaveFormatError(path, "unreadable", exc.strerror or str(exc)) from None
    if not stat.S_ISREG(info.st_mode):
        raise BehaveFormatError(path, "missing", "not a regular file")
    if info.st_size == 0:
        raise BehaveFormatError(path, "empty")


def _imread(path: str | Path, flags: int) -> np.ndarray:
    path = Path(path)
    _require_file(path)
    # cv2.imread cannot report why it failed; decode from bytes so non-ASCII paths work too.
    image = cv2.imdecode(np.fromfile(path, dtype=np.uint8), flags)
    if image is None:
        raise BehaveFormatError(path, "unreadable", "not a decodable image")
    return image


def read_color(path: str | Path) -> np.ndarray:
    """The colour image at ``path`` (jpg or png) as an (H, W, 3) uint8 RGB array."""
    image = _imread(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _header_size(head: bytes) -> tuple[int, int] | None:
    """(W, H) from the first bytes of a PNG or baseline/progressive JPEG, None when not found there."""
    if head.startswith(b"\x89PNG\r\n\x1a\n") and len(head) >= 24:
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if not head.startswith(b"\xff\xd8"):
        return None
    at = 2
    while at + 9 <= len(head):
        if head[at] != 0xFF:
            return None
        marker = head[at + 1]
        if marker in _JPEG_SOF:
            return int.from_bytes(head[at + 7:at + 9], "big"), int.from_bytes(head[at + 5:at + 7], "big")
        at += 2 + int.from_bytes(head[at + 2:at + 4], "big")
    return None


def read_image_size(path: str | Path) -> tuple[int, int]:
    """(W, H) of the image at ``path`` from its header (the file is decoded only when the header does not
    say, e.g. a JPEG with a large metadata block first)."""
    _require_file(path)
    with open(path, "rb") as handle:
        size = _header_size(handle.read(1 << 16))
    if size is None:
        image = _imread(path, cv2.IMREAD_GRAYSCALE)
        size = int(image.shape[1]), int(image.shape[0])
    return size


def read_mask(path: str | Path) -> np.ndarray:
    """The binary mask at ``path`` as an (H, W) bool array (grey value > 127)."""
    return read_mask_values(path) > MASK_THRESHOLD


def read_mask_values(path: str | Path) -> np.ndarray:
    """The mask at ``path`` as its (H, W) uint8 grey values (a JPEG mask's soft edges kept)."""
    return _imread(path, cv2.IMREAD_GRAYSCALE)


def read_depth(path: str | Path) -> np.ndarray:
    """The uint16 millimetre depth png at ``path`` as an (H, W) float32 array in metres (0 = no depth)."""
    image = _imread(path, cv2.IMREAD_UNCHANGED)
    if image.ndim != 2 or image.dtype != np.uint16:
        raise BehaveFormatError(path, "wrong shape",
                                f"expected a single-channel uint16 png, got {image.dtype} {image.shape}")
    return image.astype(np.float32) / np.float32(1000.0)


def read_json(path: str | Path) -> Any:
    """Parse the JSON file at ``path``."""
    path = Path(path)
    _require_file(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BehaveFormatError(path, "unreadable", f"invalid JSON ({exc})") from None


def fit_value(path: Path, data: Any, key: str) -> Any:
    """``data[key]`` of a fit file's content (a dict); BehaveFormatError naming ``path`` otherwise."""
    if not isinstance(data, dict):
        raise BehaveFormatError(path, "bad content", f"expected a dict, got {type(data).__name__}")
    if key not in data:
        raise BehaveFormatError(path, "bad content", f"no key '{key}'")
    return data[key]


def fit_array(path: Path, data: Any, key: str, sizes: tuple[int, ...]) -> np.ndarray:
    """``data[key]`` as a flat float64 array whose length is one of ``sizes``, finite; else an error."""
    raw = fit_value(path, data, key)
    try:
        value = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise BehaveFormatError(path, "bad content", f"'{key}' is not numeric") from None
    squeezed = value.reshape(-1) if value.ndim > 1 and max(value.shape) == value.size else value
    if squeezed.ndim != 1 or squeezed.shape[0] not in sizes:
        wanted = " or ".join(f"({s},)" for s in sizes)
        raise BehaveFormatError(path, "wrong shape", f"'{key}' has shape {value.shape}, expected {wanted}")
    if not np.isfinite(squeezed).all():
        raise BehaveFormatError(path, "non-finite", f"'{key}' holds NaN or inf")
    return squeezed


def load_fit_pickle(path: str | Path) -> Any:
    """Load a fit pickle through the allow-list, translating its errors into :class:`BehaveFormatError`."""
    _require_file(path)
    try:
        return load_pickle(path)
    except UnsafePickleError as exc:
        detail = str(exc).removeprefix(f"{Path(path)}: ").removeprefix("refused pickle: ")
        raise BehaveFormatError(path, "refused pickle", detail) from None
    except PickleReadError as exc:
        detail = str(exc).removeprefix(f"{Path(path)}: ").removeprefix("unreadable pickle ")
        raise BehaveFormatError(path, "unreadable", detail.strip("()")) from None


def read_person_fit(path: str | Path) -> dict[str, np.ndarray]:
    """The GT SMPL-H fit ``person_fit.pkl``: pose (156,) or (72,), betas (10,), trans (3,) in metres.

    Arrays are float64 and finite; the fit lives in BEHAVE's world frame (Kinect 1's colour camera).
    """
    path = Path(path)
    data = load_fit_pickle(path)
    return {
        "pose": fit_array(path, data, "pose", (156, 72)),
        "betas": fit_array(path, data, "betas", (10,)),
        "trans": fit_array(path, data, "trans", (3,)),
    }


def read_object_fit(path: str | Path) -> dict[str, np.ndarray]:
    """The GT object fit ``<object>_fit.pkl``: angle (3,) axis-angle radians, trans (3,) metres (world)."""
    path = Path(path)
    data = load_fit_pickle(path)
    return {"angle": fit_array(path, data, "angle", (3,)), "trans": fit_array(path, data, "trans", (3,))}


def read_openpose(path: str | Path) -> np.ndarray:
    """OpenPose BODY_25 keypoints from ``k*.color.json`` as a (25, 3) float64 array (x px, y px, conf).

    Reads BEHAVE's ``body_joints`` (flat 75 numbers); a raw OpenPose file (``people[0].pose_keypoints_2d``)
    is accepted too, and a file with no detected person gives all-zero rows.
    """
    path = Path(path)
    data = read_json(path)
    if isinstance(data, dict) and "body_joints" in data:
        values = data["body_joints"]
    elif isinstance(data, dict) and "people" in data:
        people = data["people"]
        values = people[0].get("pose_keypoints_2d", []) if people else [0.0] * 75
    else:
        raise BehaveFormatError(path, "bad content", "no 'body_joints' (or OpenPose 'people') entry")
    joints = fit_array(path, {"body_joints": values}, "body_joints", (75,))
    return joints.reshape(25, 3)


def read_mocap(path: str | Path) -> dict[str, np.ndarray]:
    """The FrankMocap estimate ``k*.mocap.json``: SMPL pose (72,) and betas (10,) (float64)."""
    path = Path(path)
    data = read_json(path)
    return {"pose": fit_array(path, data, "pose", (72,)), "betas": fit_array(path, data, "betas", (10,))}


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A .ply or .obj mesh as (vertices (V, 3) float64, faces (F, 3) int64), vertex order kept as stored."""
    import trimesh  # lazily: it costs seconds to import and listing a dataset never needs it

    path = Path(path)
    _require_file(path)
    suffix = path.suffix.lower()
    if suffix not in (".ply", ".obj"):
        raise BehaveFormatError(path, "unreadable", "expected a .ply or .obj mesh")
    # No processing, no texture fix-ups: both would merge or reorder vertices and break correspondences.
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # trimesh's texture guessing on bare UVs
            if suffix == ".ply":
                # trimesh's PLY parser without the Trimesh/Scene wrapping: 0.5 ms instead of 17 ms
                # for a 13 718-vertex body, the same arrays.
                with open(path, "rb") as stream:
                    fields = trimesh.exchange.ply.load_ply(stream, fix_texture=False, skip_materials=True)
                raw_faces = fields.get("faces")
                if raw_faces is not None and len(raw_faces) and np.shape(raw_faces)[-1:] != (3,):
                    raw_faces = trimesh.geometry.triangulate_quads(raw_faces)
                raw_vertices = fields.get("vertices")
            else:
                mesh = trimesh.load(
                    path, force="mesh", process=False, skip_materials=True, maintain_order=True
                )
                raw_vertices, raw_faces = getattr(mesh, "vertices", None), getattr(mesh, "faces", None)
    except Exception as exc:  # trimesh raises many types for broken files
        raise BehaveFormatError(path, "unreadable", f"{type(exc).__name__}: {exc}") from None
    vertices = np.asarray(np.zeros((0, 3)) if raw_vertices is None else raw_vertices, dtype=np.float64)
    faces = np.asarray(np.zeros((0, 3)) if raw_faces is None else raw_faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise BehaveFormatError(path, "wrong shape", "no vertices")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise BehaveFormatError(path, "wrong shape", "no triangle faces")
    if not np.isfinite(vertices).all():
        raise BehaveFormatError(path, "non-finite", "vertices hold NaN or inf")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise BehaveFormatError(path, "bad content", "face indices out of range")
    return vertices, faces
