"""Kinect calibrations of a BEHAVE root: intrinsics with distortion, colour↔depth, extrinsics.

``calibs/intrinsics/{k}/calibration.json`` holds the colour and depth camera of Kinect k (``opencv``
entries from index 4 on are OpenCV distortion coefficients) and the rigid transforms between them
(metres). ``calibs/<Date>/config/{k}/config.json`` holds Kinect k's local-to-world transform
p_world = R·p_k + t, where the world frame is Kinect 1's colour camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from chore_eval.behave.errors import BehaveFormatError
from chore_eval.behave.readers import read_json
from chore_eval.geometry.camera import intrinsics_matrix, invert_rigid, scale_intrinsics, transform_points

__all__ = ["ViewCalibration", "load_calibration", "calibration_paths", "rigid_from_json"]

Rigid = tuple[np.ndarray, np.ndarray]


def calibration_paths(intrinsic_dir: str | Path, config_dir: str | Path, kinect: int) -> dict[str, Path]:
    """Paths of Kinect ``kinect``'s files: ``intrinsics``, ``config`` and ``pointcloud_table``."""
    intrinsic_dir, config_dir = Path(intrinsic_dir), Path(config_dir)
    return {
        "intrinsics": intrinsic_dir / str(kinect) / "calibration.json",
        "config": config_dir / str(kinect) / "config.json",
        "pointcloud_table": intrinsic_dir / str(kinect) / "pointcloud_table.npy",
    }


def _numbers(path: Path, block: Any, key: str, count: int) -> np.ndarray:
    if not isinstance(block, dict) or key not in block:
        raise BehaveFormatError(path, "bad content", f"no '{key}'")
    try:
        values = np.asarray(block[key], dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise BehaveFormatError(path, "bad content", f"'{key}' is not numeric") from None
    if values.size != count:
        raise BehaveFormatError(path, "wrong shape", f"'{key}' has {values.size} numbers, expected {count}")
    if not np.isfinite(values).all():
        raise BehaveFormatError(path, "non-finite", f"'{key}' holds NaN or inf")
    return values


def rigid_from_json(path: Path, block: Any, where: str = "") -> Rigid:
    """(R (3, 3), t (3,)) from a JSON block with ``rotation`` (9, row-major) and ``translation`` (3)."""
    prefix = f"{where}." if where else ""
    try:
        R = _numbers(path, block, "rotation", 9).reshape(3, 3)
        t = _numbers(path, block, "translation", 3)
    except BehaveFormatError as exc:
        raise BehaveFormatError(path, exc.kind, prefix + exc.detail) from None
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
        raise BehaveFormatError(path, "bad content", f"{prefix}rotation is not a rotation matrix")
    return R, t


def _camera(path: Path, data: dict, name: str) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    block = data.get(name)
    if not isinstance(block, dict):
        raise BehaveFormatError(path, "bad content", f"no '{name}' block")
    values = []
    for key in ("fx", "fy", "cx", "cy", "width", "height"):
        try:
            values.append(_numbers(path, block, key, 1)[0])
        except BehaveFormatError as exc:
            raise BehaveFormatError(path, exc.kind, f"{name}.{exc.detail}") from None
    fx, fy, cx, cy, width, height = values
    if fx <= 0 or fy <= 0 or width < 1 or height < 1:
        raise BehaveFormatError(path, "bad content", f"{name}: non-positive focal length or image size")
    opencv = block.get("opencv")
    if opencv is None:
        dist = np.zeros(8)
    else:
        try:
            dist = np.asarray(opencv, dtype=np.float64).reshape(-1)[4:]
        except (TypeError, ValueError):
            raise BehaveFormatError(path, "bad content", f"{name}.opencv is not numeric") from None
        if not np.isfinite(dist).all():
            raise BehaveFormatError(path, "non-finite", f"{name}.opencv holds NaN or inf")
    return intrinsics_matrix(fx, fy, cx, cy), dist, (int(width), int(height))


@dataclass(eq=False)
class ViewCalibration:
    """Calibration of one Kinect view (metres, OpenCV convention).

    ``color_K``/``depth_K`` (3, 3), ``*_dist`` OpenCV distortion coefficients, ``*_size`` (W, H) pixels,
    ``color_to_depth``/``depth_to_color`` and ``local_to_world``/``world_to_local`` (R (3, 3), t (3,))
    with p' = R·p + t; "local" is this Kinect's colour camera frame.
    """

    kinect: int
    color_K: np.ndarray
    color_dist: np.ndarray
    color_size: tuple[int, int]
    depth_K: np.ndarray
    depth_dist: np.ndarray
    depth_size: tuple[int, int]
    color_to_depth: Rigid
    depth_to_color: Rigid
    local_to_world: Rigid
    world_to_local: Rigid
    pointcloud_table_path: Path | None = None

    @cached_property
    def pointcloud_table(self) -> np.ndarray | None:
        """(H, W, 2) depth-camera ray table (point = [table, 1]·depth_m), or None when the file is absent."""
        path = self.pointcloud_table_path
        if path is None or not path.is_file():
            return None
        try:
            table = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise BehaveFormatError(path, "unreadable", str(exc)) from None
        if table.ndim != 3 or table.shape[2] != 2:
            raise BehaveFormatError(path, "wrong shape", f"shape {table.shape}, expected (H, W, 2)")
        return table

    def color_K_for(self, size: tuple[int, int]) -> np.ndarray:
        """(3, 3) colour intrinsics for an image of ``size`` (W, H): ``color_K``, rescaled by the width
        ratio when the image is not at the calibration's size (a resized copy of the colour image)."""
        if tuple(size) == tuple(self.color_size):
            return np.asarray(self.color_K, dtype=np.float64)
        return scale_intrinsics(self.color_K, size[0] / self.color_size[0])

    @classmethod
    def color_only(cls, K: np.ndarray, size: tuple[int, int], kinect: int = 1) -> ViewCalibration:
        """The calibration of a photo with known colour intrinsics only (an image outside BEHAVE): no
        distortion, the depth camera is the colour camera, every transform is the identity."""
        K = np.asarray(K, dtype=np.float64)
        identity = (np.eye(3), np.zeros(3))
        return cls(kinect=kinect, color_K=K, color_dist=np.zeros(8), color_size=tuple(size), depth_K=K,
                   depth_dist=np.zeros(8), depth_size=tuple(size), color_to_depth=identity,
                   depth_to_color=identity, local_to_world=identity, world_to_local=identity)

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) world points (Kinect 1 colour frame) → this Kinect's colour camera frame."""
        return transform_points(np.asarray(points, dtype=np.float64), *self.world_to_local)

    def camera_to_world(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) points in this Kinect's colour camera frame → world frame."""
        return transform_points(np.asarray(points, dtype=np.float64), *self.local_to_world)


def load_calibration(intrinsic_dir: str | Path, config_dir: str | Path, kinect: int) -> ViewCalibration:
    """Read Kinect ``kinect``'s intrinsics and extrinsics; :class:`BehaveFormatError` names a bad file."""
    paths = calibration_paths(intrinsic_dir, config_dir, kinect)
    intr_path, config_path = paths["intrinsics"], paths["config"]
    data = read_json(intr_path)
    if not isinstance(data, dict):
        raise BehaveFormatError(intr_path, "bad content", "expected a JSON object")
    color_K, color_dist, color_size = _camera(intr_path, data, "color")
    depth_K, depth_dist, depth_size = _camera(intr_path, data, "depth")
    color_to_depth = rigid_from_json(intr_path, data.get("color_to_depth"), "color_to_depth")
    if "depth_to_color" in data:
        depth_to_color = rigid_from_json(intr_path, data["depth_to_color"], "depth_to_color")
    else:
        depth_to_color = invert_rigid(*color_to_depth)
    local_to_world = rigid_from_json(config_path, read_json(config_path))
    return ViewCalibration(
        kinect=kinect, color_K=color_K, color_dist=color_dist, color_size=color_size, depth_K=depth_K,
        depth_dist=depth_dist, depth_size=depth_size, color_to_depth=color_to_depth,
        depth_to_color=depth_to_color, local_to_world=local_to_world,
        world_to_local=invert_rigid(*local_to_world), pointcloud_table_path=paths["pointcloud_table"],
    )
