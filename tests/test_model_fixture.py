"""A tiny analytic prep-item generator for the model and training tests (and tests of it).

Each item is a sphere "human" and a rotated box "object" seen by the BEHAVE Kinect colour camera:
exact unsigned distances, masks by analytic ray casting into the crop, parts by direction from the
sphere centre, and the item keys of the prep interface (``chore-prep`` writes the same keys).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from chore_eval.body.skeleton import PART_FLIP_PAIRS
from chore_eval.common.atomic import write_text_atomic
from chore_eval.geometry.camera import kinect_color_intrinsics, project
from chore_eval.geometry.rotations import random_rotations
from chore_eval.model.config import ChoreConfig, tiny_config
from chore_eval.model.items import item_path, write_item

SIGMAS = np.array([0.08, 0.02, 0.003])


def sphere_udf(points: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    return np.abs(np.linalg.norm(points - center, axis=-1) - radius)


def box_udf(points: np.ndarray, center: np.ndarray, R: np.ndarray, half: np.ndarray) -> np.ndarray:
    q = np.abs((points - center) @ R) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0)
    return outside + np.abs(inside)


def sphere_parts(points: np.ndarray, center: np.ndarray) -> np.ndarray:
    """14 labels from the direction to the point, mirror-consistent (x → −x swaps left and right, so
    flip augmentation is exact on these items): 8 elevation bands, the lower six split by the sign of
    x into the left/right pairs of ``PART_FLIP_PAIRS``, then torso (11) and head (0) on top."""
    d = points - center
    band = np.clip(((np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2])) / np.pi + 0.5) * 8).astype(int), 0, 7)
    pairs = np.asarray(PART_FLIP_PAIRS)
    paired = pairs[np.minimum(band, 5), (d[:, 0] > 0).astype(int)]
    return np.where(band < 6, paired, np.where(band == 6, 11, 0))


def _ray_hits(
    dirs: np.ndarray,
    s_center: np.ndarray,
    radius: float,
    b_center: np.ndarray,
    R: np.ndarray,
    half: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Depths along unit-z rays (points t·dirs) to the sphere and the box (inf when missed)."""
    b = dirs @ s_center
    a = (dirs**2).sum(-1)
    disc = b**2 - a * (s_center @ s_center - radius**2)
    t_s = np.where(disc >= 0, (b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    o = -(b_center @ R)  # ray origin (camera centre) in box coordinates
    d = dirs @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / d, (half - o) / d
    t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
    t_b = np.where(t_near <= t_far, t_near, np.inf)
    return t_s, t_b, np.isfinite(t_s), np.isfinite(t_b)


def make_item(
    rng: np.random.Generator,
    resolution: int = 64,
    counts: tuple[int, int, int] = (200, 1000, 1000),
    z0: float = 2.2,
) -> dict[str, np.ndarray]:
    """One analytic item (float32 arrays, uint8 image) with the prep interface keys."""
    K = kinect_color_intrinsics()
    s_center = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), z0])
    radius = rng.uniform(0.22, 0.3)
    b_center = s_center + np.array(
        [rng.choice([-1, 1]) * rng.uniform(0.35, 0.45), rng.uniform(-0.1, 0.2), rng.uniform(-0.1, 0.1)]
    )
    R = random_rotations(1, rng)[0]
    half = np.array([0.15, 0.1, 0.06])
    # Surface samples of both shapes, noised per sigma set, plus 1 % uniform points in the DESIGN box.
    points, sets = [], []
    for set_id, (sigma, count) in enumerate(zip(SIGMAS, counts, strict=True)):
        n_uniform = max(1, count // 100)
        n_surface = count - n_uniform
        n_s = n_surface // 2
        dirs = rng.normal(size=(n_s, 3))
        on_sphere = s_center + radius * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        face_pts = rng.uniform(-1, 1, size=(n_surface - n_s, 3))
        axis = rng.integers(0, 3, size=len(face_pts))
        face_pts[np.arange(len(face_pts)), axis] = rng.choice([-1, 1], size=len(face_pts))
        on_box = b_center + (face_pts * half) @ R.T
        surface = np.concatenate([on_sphere, on_box]) + rng.normal(scale=sigma, size=(n_surface, 3))
        uniform = rng.uniform([-3, -0.9, 0.2], [3, 1.8, 4.0], size=(n_uniform, 3))
        points.append(np.concatenate([surface, uniform]))
        sets.append(np.full(count, set_id, dtype=np.uint8))
    points = np.concatenate(points)
    # The crop: centred on the sphere's projection, 1200 px wide in the 2048-wide image.
    cx, cy = project((s_center + b_center) / 2, K)
    crop = np.array([cx, cy, 1200.0])
    i = (np.arange(resolution) + 0.5) / resolution
    u = cx - 600 + i * 1200
    v = cy - 600 + i * 1200
    uu, vv = np.meshgrid(u, v)
    dirs = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1)
    t_s, t_b, hit_s, hit_b = _ray_hits(dirs.reshape(-1, 3), s_center, radius, b_center, R, half)
    person = (hit_s & (t_s <= t_b)).reshape(resolution, resolution)
    obj = (hit_b & (t_b < t_s)).reshape(resolution, resolution)
    image = np.zeros((5, resolution, resolution), dtype=np.uint8)
    image[0][person], image[1][person], image[2][obj] = 200, 90, 210
    image[3][person], image[4][obj] = 255, 255
    return {
        "points": points.astype(np.float32),
        "udf_human": sphere_udf(points, s_center, radius).astype(np.float32),
        "udf_object": box_udf(points, b_center, R, half).astype(np.float32),
        "parts": sphere_parts(points, s_center).astype(np.uint8),
        "point_set": np.concatenate(sets),
        "sigmas": SIGMAS,
        "scale": np.array(1.0),
        "shift": np.zeros(3),
        "body_center": s_center.astype(np.float32),
        "object_offset": (b_center - s_center).astype(np.float32),
        "object_rotation": R.astype(np.float32),
        "pca_axes": R.astype(np.float32),
        "crop": crop,
        "image": image,
        "K": K,
        # Not prep keys: the analytic shapes, for tests that need the true surfaces.
        "sphere": np.array([*s_center, radius]),
        "box": np.concatenate([b_center, R.reshape(9), half]),
    }


def write_prep_root(
    root: Path,
    num_train: int = 6,
    num_test: int = 2,
    seed: int = 0,
    resolution: int = 64,
    variant: str = "depth-aware",
) -> Path:
    """A prep root with ``num_train`` + ``num_test`` items (one sequence per split) and split.json,
    written through chore-prep's own item writer (which validates the keys, dtypes and shapes)."""
    rng = np.random.default_rng(seed)
    splits: dict[str, list[str]] = {"train": [], "test": []}
    for n in range(num_train + num_test):
        split = "train" if n < num_train else "test"
        seq = f"Date0{1 if split == 'train' else 3}_Sub01_ball"
        if seq not in splits[split]:
            splits[split].append(seq)
        write_item(item_path(root, variant, seq, f"t{n:08.3f}", 1), make_item(rng, resolution))
    write_text_atomic(root / "split.json", json.dumps(splits))
    return root


def micro_config(**train: object) -> ChoreConfig:
    """A configuration small enough for tests: 64² crops, 2 stacks of 32 channels, 256 points, batch 2."""
    base = tiny_config()
    return base.replace(
        name="micro",
        model={
            "resolution": 64,
            "stem_channels": 16,
            "mid_channels": 32,
            "channels": 32,
            "decoder_hidden": (32, 32, 32),
            "hourglass_depth": 2,
        },
        train={
            "precision": "float32",
            "points_per_image": 256,
            "batch_size": 2,
            "checkpoint_every": 2,
            "val_every": 4,
            "val_items": 2,
            "log_every": 2,
            "lr_decay_at": (0.75,),
            **train,
        },
    )


@pytest.fixture(scope="session")
def micro_prep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_prep_root(tmp_path_factory.mktemp("prep"))


def test_item_udfs_are_exact_on_surfaces() -> None:
    rng = np.random.default_rng(3)
    item = make_item(rng, resolution=32)
    cx, cy, cz, r = item["sphere"]
    on = np.array([[cx + r, cy, cz]])
    assert sphere_udf(on, np.array([cx, cy, cz]), r)[0] == pytest.approx(0.0, abs=1e-12)
    box = item["box"]
    center, R, half = box[:3], box[3:12].reshape(3, 3), box[12:]
    corner = center + R @ half
    assert box_udf(corner[None], center, R, half)[0] == pytest.approx(0.0, abs=1e-9)
    assert box_udf(center[None], center, R, half)[0] == pytest.approx(half.min())
    # Near-surface set: distances of the order of its sigma.
    near = item["point_set"] == 2
    closest = np.minimum(item["udf_human"][near], item["udf_object"][near])
    assert np.median(closest) < 0.01


def test_item_masks_cover_both_shapes() -> None:
    item = make_item(np.random.default_rng(4), resolution=48)
    assert item["image"][3].astype(bool).sum() > 50
    assert item["image"][4].astype(bool).sum() > 10
    assert not (item["image"][3].astype(bool) & item["image"][4].astype(bool)).any()
