"""SMPL-family body models: user SMPL / SMPL-H files (read without chumpy), the shipped free SMPL-H-layout
model built from anny, torch linear blend skinning, CHORE part labels and BODY_25 keypoints."""

from chore_eval.body.files import (
    GENDERS,
    MODEL_DIR_ENV,
    MODELS,
    BodyModelError,
    BodyModelNotFoundError,
    body_model_for_mesh,
    find_model_file,
    free_model_num_vertices,
    free_model_path,
    load_body_model,
    read_model_file,
)
from chore_eval.body.keypoints import BODY25_NAMES, body25_keypoints
from chore_eval.body.model import BodyModel, BodyModelData, BodyOutput
from chore_eval.body.parts import PartLabelsError, part_labels_from_weights, read_part_labels
from chore_eval.body.skeleton import (
    EVALUATION_JOINT_IDS,
    NUM_PARTS,
    PART_FLIP_PAIRS,
    PART_NAMES,
    SMPL_JOINT_NAMES,
    SMPL_PARENTS,
    SMPLH_JOINT_NAMES,
    SMPLH_JOINT_TO_PART,
    SMPLH_PARENTS,
    body_center,
    evaluation_joints,
    smpl_to_smplh_pose,
    smplh_to_smpl_pose,
)

__all__ = [
    "GENDERS",
    "MODELS",
    "MODEL_DIR_ENV",
    "BodyModel",
    "BodyModelData",
    "BodyModelError",
    "BodyModelNotFoundError",
    "BodyOutput",
    "BODY25_NAMES",
    "EVALUATION_JOINT_IDS",
    "NUM_PARTS",
    "PART_FLIP_PAIRS",
    "PART_NAMES",
    "SMPLH_JOINT_NAMES",
    "SMPLH_JOINT_TO_PART",
    "SMPLH_PARENTS",
    "SMPL_JOINT_NAMES",
    "SMPL_PARENTS",
    "body25_keypoints",
    "body_center",
    "body_model_for_mesh",
    "evaluation_joints",
    "find_model_file",
    "free_model_num_vertices",
    "free_model_path",
    "load_body_model",
    "part_labels_from_weights",
    "PartLabelsError",
    "read_part_labels",
    "read_model_file",
    "smpl_to_smplh_pose",
    "smplh_to_smpl_pose",
]
