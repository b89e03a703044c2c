"""Exact horizontal-flip augmentation: a training sample seen in the mirrored camera frame (x → −x).

Mirroring the camera frame is an isometry, so every unsigned distance is unchanged. With zero skew a
point's pixel moves from u to 2·K[0, 2] − u under both projections (perspective u = fx·x/z + K[0, 2],
orthographic u = fx·x/z0 + K[0, 2]), so the mirrored crop is centred at 2·K[0, 2] − cx and holds the
original crop's columns in reverse order (exact for ``align_corners=False`` pixel centres). The mirrored
person is a person whose left is the original's right, so left/right part labels swap
(``PART_FLIP_PAIRS``); centres and offsets negate their x; a rotation R becomes F·R·F with
F = diag(−1, 1, 1); PCA axes (one per row) negate their x entry, which is exact for any object:
the mirrored points' axes are A·F and their projections p·F·(a·F)ᵀ = p·aᵀ are unchanged, so the
data-based sign rule (:func:`chore_eval.geometry.pca.pca_sign_rule`) keeps every sign. The ``matrix``
rotation target is exact only for templates that are symmetric under their own x mirror (F·T = T);
mirroring any other template makes its mirror image.
"""

from __future__ import annotations

import torch

from chore_eval.body.skeleton import PART_FLIP_PAIRS, PART_NAMES

_MIRROR = torch.tensor([-1.0, 1.0, 1.0])  # the diagonal of F


def part_flip_permutation(num_parts: int) -> torch.Tensor:
    """(num_parts,) int64: the mirrored label of each part label (left ↔ right, others unchanged)."""
    permutation = torch.arange(num_parts)
    for left, right in PART_FLIP_PAIRS:
        permutation[left], permutation[right] = right, left
    return permutation


def mirror_rotation(rotation: torch.Tensor) -> torch.Tensor:
    """(…, 3, 3) rotation → F·R·F, F = diag(−1, 1, 1): the same rotation seen in the mirrored frame."""
    mirror = _MIRROR.to(rotation)
    return rotation * mirror[:, None] * mirror[None, :]


def mirror_pca_axes(axes: torch.Tensor) -> torch.Tensor:
    """(3, 3) PCA axes (one per row, :func:`chore_eval.geometry.pca.pca_axes`) of the mirrored points: A·F."""
    return axes * _MIRROR.to(axes)


def mirror_sample(
    sample: dict[str, torch.Tensor], rotation_target: str, num_parts: int = len(PART_NAMES)
) -> dict[str, torch.Tensor]:
    """A sample of ``data.ItemSet.sample`` (image (5, R, R), points (N, 3), K (3, 3), crop (3,) [cx, cy,
    side], udf (N, 2), parts (N,), rotation (9,), body_center (3,), object_offset (3,)) mirrored.

    ``rotation_target`` is "pca" or "matrix" (what ``rotation`` holds); part labels lie in
    0..num_parts − 1. Raises ValueError when K has skew, where no image mirror matches the point mirror.
    """
    K = sample["K"]
    if float(K[0, 1]) != 0.0:
        raise ValueError(f"horizontal flip needs intrinsics without skew, got K[0, 1] = {float(K[0, 1])}")
    mirror = _MIRROR.to(sample["points"])
    crop = sample["crop"].clone()
    crop[0] = 2 * K[0, 2] - crop[0]
    rotation = sample["rotation"].reshape(3, 3)
    if rotation_target == "pca":
        rotation = mirror_pca_axes(rotation)
    elif rotation_target == "matrix":
        rotation = mirror_rotation(rotation)
    else:
        raise ValueError(f"unknown rotation target {rotation_target!r}")
    return {
        **sample,
        "image": sample["image"].flip(-1),
        "points": sample["points"] * mirror,
        "crop": crop,
        "parts": part_flip_permutation(num_parts)[sample["parts"]],
        "rotation": rotation.reshape(9),
        "body_center": sample["body_center"] * mirror,
        "object_offset": sample["object_offset"] * mirror,
    }
