"""BODY_25 (OpenPose) keypoints from a posed SMPL-family body: skeleton joints plus vertex landmarks.

BODY_25 order: 0 nose, 1 neck, 2 right shoulder, 3 right elbow, 4 right wrist, 5 left shoulder,
6 left elbow, 7 left wrist, 8 mid-hip, 9 right hip, 10 right knee, 11 right ankle, 12 left hip,
13 left knee, 14 left ankle, 15 right eye, 16 left eye, 17 right ear, 18 left ear, 19 left big toe,
20 left small toe, 21 left heel, 22 right big toe, 23 right small toe, 24 right heel.
Keypoints 1..14 are SMPL joints (mid-hip is the midpoint of the two hip joints, as OpenPose defines
it); the face and foot keypoints are single mesh vertices, chosen per model (``landmarks``).
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["BODY25_NAMES", "LANDMARK_NAMES", "SMPL_LANDMARKS", "body25_keypoints"]

BODY25_NAMES: tuple[str, ...] = (
    "nose",
    "neck",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "mid_hip",
    "right_hip",
    "right_knee",
    "right_ankle",
    "left_hip",
    "left_knee",
    "left_ankle",
    "right_eye",
    "left_eye",
    "right_ear",
    "left_ear",
    "left_big_toe",
    "left_small_toe",
    "left_heel",
    "right_big_toe",
    "right_small_toe",
    "right_heel",
)
# Vertex ids on the 6890-vertex SMPL / SMPL-H mesh used for these landmarks by the SMPL-X project's
# OpenPose mapping (public vertex indices; no model data).
SMPL_LANDMARKS: dict[str, int] = {
    "nose": 332,
    "right_eye": 6260,
    "left_eye": 2800,
    "right_ear": 4071,
    "left_ear": 583,
    "left_big_toe": 3216,
    "left_small_toe": 3226,
    "left_heel": 3387,
    "right_big_toe": 6617,
    "right_small_toe": 6624,
    "right_heel": 6787,
}
# BODY_25 slots filled by SMPL joints (same ids in SMPL and SMPL-H); -1 marks mid-hip.
_JOINT_SLOTS = {
    1: 12,
    2: 17,
    3: 19,
    4: 21,
    5: 16,
    6: 18,
    7: 20,
    8: -1,
    9: 2,
    10: 5,
    11: 8,
    12: 1,
    13: 4,
    14: 7,
}
#: BODY_25 slots filled by landmark vertices (named as the BODY_25 keypoint they stand for).
_LANDMARK_SLOTS = {slot: BODY25_NAMES[slot] for slot in (0, *range(15, 25))}
#: The joints of the slots ``_JOINT_SLOTS`` fills, in slot order.
_JOINT_IDS = [j for j in _JOINT_SLOTS.values() if j >= 0]
#: Row of each BODY_25 slot in [joints[_JOINT_IDS], mid-hip, landmark vertices in slot order].
_SLOT_ROWS = [
    _JOINT_IDS.index(_JOINT_SLOTS[slot]) if _JOINT_SLOTS.get(slot, -1) >= 0
    else len(_JOINT_IDS) if slot in _JOINT_SLOTS
    else len(_JOINT_IDS) + 1 + list(_LANDMARK_SLOTS).index(slot)
    for slot in range(25)
]
#: The landmark vertices a model needs for BODY_25 (``BodyModelData.landmarks`` keys), in slot order.
LANDMARK_NAMES: tuple[str, ...] = tuple(_LANDMARK_SLOTS.values())


def body25_keypoints(
    vertices: np.ndarray | torch.Tensor, joints: np.ndarray | torch.Tensor, landmarks: dict[str, int]
) -> np.ndarray | torch.Tensor:
    """(..., 25, 3) BODY_25 keypoints from (..., V, 3) vertices and (..., J, 3) joints (same frame).

    ``landmarks`` maps each name of ``LANDMARK_NAMES`` to a vertex id. Works on numpy and torch.
    """
    missing = [n for n in LANDMARK_NAMES if n not in landmarks]
    if missing:
        raise ValueError(f"BODY_25 landmarks missing: {', '.join(missing)}")
    # One gather per source (a selection per slot would cost autograd a full-size zero tensor each):
    # rows [the named joints, mid-hip, the landmark vertices], put in slot order by one index.
    vertex_ids = [landmarks[name] for name in _LANDMARK_SLOTS.values()]
    as_torch = isinstance(vertices, torch.Tensor)
    if not as_torch:
        joints, vertices = np.asarray(joints), np.asarray(vertices)
    mid_hip = 0.5 * (joints[..., 1:2, :] + joints[..., 2:3, :])
    parts = [joints[..., _JOINT_IDS, :], mid_hip, vertices[..., vertex_ids, :]]
    rows = torch.cat(parts, dim=-2) if as_torch else np.concatenate(parts, axis=-2)
    return rows[..., _SLOT_ROWS, :]
