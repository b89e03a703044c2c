"""SMPL / SMPL-H kinematic trees, joint names, the 14 CHORE parts and pose-layout conversions.

SMPL-H joint order (52 joints, pose vector of 156 axis-angle values, joint ``j`` at ``3j:3j+3``):
0 pelvis, 1 left_hip, 2 right_hip, 3 spine1, 4 left_knee, 5 right_knee, 6 spine2, 7 left_ankle,
8 right_ankle, 9 spine3, 10 left_foot, 11 right_foot, 12 neck, 13 left_collar, 14 right_collar,
15 head, 16 left_shoulder, 17 right_shoulder, 18 left_elbow, 19 right_elbow, 20 left_wrist,
21 right_wrist, 22-36 left hand (index1-3, middle1-3, pinky1-3, ring1-3, thumb1-3), 37-51 the right
hand in the same order. SMPL (24 joints, pose 72) shares joints 0..21 and has 22 left_hand and
23 right_hand in place of the fingers; SMPL-H joint 22 (left index1) and 37 (right index1) sit
where SMPL's hand joints do, which is why the 24 evaluation joints are SMPL-H 0..22 plus 37.

"Left" is the subject's left: in the rest pose the body faces +z, y is up and left is +x.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

__all__ = [
    "SMPLH_JOINT_NAMES",
    "SMPLH_PARENTS",
    "SMPL_JOINT_NAMES",
    "SMPL_PARENTS",
    "NUM_SMPLH_JOINTS",
    "NUM_SMPL_JOINTS",
    "EVALUATION_JOINT_IDS",
    "PART_NAMES",
    "PART_FLIP_PAIRS",
    "SMPLH_JOINT_TO_PART",
    "SMPL_JOINT_TO_PART",
    "joint_to_part_map",
    "evaluation_joints",
    "body_center",
    "smpl_to_smplh_pose",
    "smplh_to_smpl_pose",
    "kinematic_levels",
]

_HAND_FINGERS = ("index", "middle", "pinky", "ring", "thumb")

SMPL_BODY_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)
SMPLH_JOINT_NAMES: tuple[str, ...] = SMPL_BODY_NAMES + tuple(
    f"{side}_{finger}{k}" for side in ("left", "right") for finger in _HAND_FINGERS for k in (1, 2, 3)
)
SMPL_JOINT_NAMES: tuple[str, ...] = SMPL_BODY_NAMES + ("left_hand", "right_hand")

NUM_SMPLH_JOINTS = 52
NUM_SMPL_JOINTS = 24

_BODY_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
# Each finger is a chain of three joints hanging off the wrist (20 left, 21 right).
SMPLH_PARENTS: np.ndarray = np.array(
    _BODY_PARENTS
    + tuple(
        wrist if k == 0 else 22 + 15 * side + 3 * finger + k - 1
        for side, wrist in ((0, 20), (1, 21))
        for finger in range(5)
        for k in range(3)
    ),
    dtype=np.int64,
)
SMPL_PARENTS: np.ndarray = np.array(_BODY_PARENTS + (20, 21), dtype=np.int64)

#: SMPL-H joint 37 (right index1), where SMPL's right hand joint 23 sits.
SMPLH_RIGHT_INDEX1 = 37
EVALUATION_JOINT_IDS: np.ndarray = np.array(list(range(23)) + [SMPLH_RIGHT_INDEX1], dtype=np.int64)

#: CHORE's 14 body parts in label order (a part label is an index into this tuple).
PART_NAMES: tuple[str, ...] = (
    "head",
    "left_foot",
    "left_forearm",
    "left_leg",
    "left_midarm",
    "left_upperarm",
    "right_foot",
    "right_forearm",
    "right_leg",
    "right_midarm",
    "right_upperarm",
    "torso",
    "upper_left_leg",
    "upper_right_leg",
)
#: CHORE's 14 body parts (the part head's classes, the labels of a prepared item).
NUM_PARTS = len(PART_NAMES)


def part_ids(*names: str) -> tuple[int, ...]:
    """The label of each CHORE part name (its index in :data:`PART_NAMES`); ValueError for others."""
    unknown = [name for name in names if name not in PART_NAMES]
    if unknown:
        raise ValueError(f"unknown part name(s) {', '.join(unknown)}; expected some of "
                         f"{', '.join(PART_NAMES)}")
    return tuple(PART_NAMES.index(name) for name in names)

PART_FLIP_PAIRS: tuple[tuple[int, int], ...] = ((1, 6), (2, 7), (3, 8), (4, 9), (5, 10), (12, 13))

# The joint that moves a vertex decides its part. CHORE's "forearm" is the hand and wrist, its
# "midarm" the forearm (the release's part file), so the elbow joint (which moves the forearm) maps to midarm.
_BODY_JOINT_TO_PART = {
    "pelvis": "torso",
    "spine1": "torso",
    "spine2": "torso",
    "spine3": "torso",
    "left_collar": "torso",
    "right_collar": "torso",
    "neck": "head",
    "head": "head",
    "left_hip": "upper_left_leg",
    "right_hip": "upper_right_leg",
    "left_knee": "left_leg",
    "right_knee": "right_leg",
    "left_ankle": "left_foot",
    "right_ankle": "right_foot",
    "left_foot": "left_foot",
    "right_foot": "right_foot",
    "left_shoulder": "left_upperarm",
    "right_shoulder": "right_upperarm",
    "left_elbow": "left_midarm",
    "right_elbow": "right_midarm",
    "left_wrist": "left_forearm",
    "right_wrist": "right_forearm",
    "left_hand": "left_forearm",
    "right_hand": "right_forearm",
}


def _part_of(joint_name: str) -> int:
    if joint_name in _BODY_JOINT_TO_PART:
        return PART_NAMES.index(_BODY_JOINT_TO_PART[joint_name])
    side = joint_name.split("_")[0]  # finger joints belong to the hand
    return PART_NAMES.index(f"{side}_forearm")


SMPLH_JOINT_TO_PART: np.ndarray = np.array([_part_of(n) for n in SMPLH_JOINT_NAMES], dtype=np.int64)
SMPL_JOINT_TO_PART: np.ndarray = np.array([_part_of(n) for n in SMPL_JOINT_NAMES], dtype=np.int64)


def joint_to_part_map(num_joints: int) -> np.ndarray:
    """(J,) part index (0..13) of each joint of a 52-joint SMPL-H or 24-joint SMPL skeleton."""
    if num_joints == NUM_SMPLH_JOINTS:
        return SMPLH_JOINT_TO_PART
    if num_joints == NUM_SMPL_JOINTS:
        return SMPL_JOINT_TO_PART
    raise ValueError(f"no joint-to-part map for a skeleton of {num_joints} joints (need 52 or 24)")


def kinematic_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joints grouped by depth in the tree (level 0 is the root); parents precede children."""
    parents = np.asarray(parents)
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        if not 0 <= parents[j] < j:
            raise ValueError(f"joint {j} has parent {parents[j]}: parents must precede their children")
        depth[j] = depth[parents[j]] + 1
    return [np.flatnonzero(depth == d) for d in range(depth.max() + 1)]


def evaluation_joints(joints: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """The 24 evaluation joints (SMPL-H 0..22 plus 37) from (..., 52, 3) joints; (..., 24, 3) passes."""
    if joints.shape[-2] == NUM_SMPL_JOINTS:
        return joints
    if joints.shape[-2] != NUM_SMPLH_JOINTS:
        raise ValueError(f"expected (..., 52, 3) SMPL-H joints, got shape {tuple(joints.shape)}")
    return joints[..., EVALUATION_JOINT_IDS, :]


def body_center(joints: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """Mid-hip point (mean of joints 1 and 2) of (..., J, 3) SMPL or SMPL-H joints, in their frame."""
    return 0.5 * (joints[..., 1, :] + joints[..., 2, :])


def smpl_to_smplh_pose(pose72: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """(..., 72) SMPL pose to (..., 156) SMPL-H: joints 0..22 kept (SMPL's left hand 22 becomes the left
    index1), SMPL's right hand 23 becomes SMPL-H joint 37 (right index1), the other fingers zero.

    As the BEHAVE/RHOBIN challenge evaluators do (``smpl2smplh_pose``): the two hand joints sit where
    SMPL's do, so both hands keep their rotation. Inverse of :func:`smplh_to_smpl_pose` on its image.
    """
    if pose72.shape[-1] != 72:
        raise ValueError(f"expected a (..., 72) SMPL pose, got shape {tuple(pose72.shape)}")
    right = 3 * SMPLH_RIGHT_INDEX1
    if isinstance(pose72, torch.Tensor):
        out = pose72.new_zeros(pose72.shape[:-1] + (156,))
    else:
        pose72 = np.asarray(pose72)
        out = np.zeros(pose72.shape[:-1] + (156,), dtype=pose72.dtype)
    out[..., :69] = pose72[..., :69]
    out[..., right : right + 3] = pose72[..., 69:72]
    return out


def smplh_to_smpl_pose(pose156: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """(..., 156) SMPL-H pose to (..., 72) SMPL: joints 0..22, then joint 37 as SMPL's right hand."""
    if pose156.shape[-1] != 156:
        raise ValueError(f"expected a (..., 156) SMPL-H pose, got shape {tuple(pose156.shape)}")
    right = 3 * SMPLH_RIGHT_INDEX1
    parts = [pose156[..., :69], pose156[..., right : right + 3]]
    if isinstance(pose156, torch.Tensor):
        return torch.cat(parts, dim=-1)
    return np.concatenate(parts, axis=-1)


def moved_fit(
    pose: np.ndarray, trans: np.ndarray, R: np.ndarray, t: np.ndarray, root: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(pose', trans') of the same posed body after the rigid motion x ↦ R·x + t (e.g. world → camera).

    LBS rotates the body about its root joint ``root`` (3,), the rest-pose root of the fit's shape
    (``joints[0]`` of the zero pose), and adds ``trans`` afterwards; so the global orientation composes
    with R and ``trans' = R·(root + trans) + t − root``. ``pose`` (3J,) axis-angle; the other joints'
    values are kept.
    """
    moved = np.array(pose, dtype=np.float64, copy=True)
    moved[:3] = (Rotation.from_matrix(R) * Rotation.from_rotvec(moved[:3])).as_rotvec()
    return moved, R @ (root + trans) + t - root
