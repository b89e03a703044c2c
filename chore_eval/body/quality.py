"""Quality checks for any SMPL-family body model (the free model and user files alike).

Each function computes one property and returns plain numbers or arrays; tests assert on them and
``chore-body info --check`` prints them for a user's own model files.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import torch

from chore_eval.body.model import BodyModel
from chore_eval.body.skeleton import PART_NAMES

__all__ = [
    "skinning_row_sum_error",
    "regressor_row_sum_error",
    "rest_reproduction_error",
    "joint_depths",
    "leg_chain_ordered",
    "elbow_bend_leak",
    "heights_for_beta0",
    "part_components",
    "mesh_height",
    "run_checks",
]

LEFT_ARM_PARTS = tuple(PART_NAMES.index(n) for n in ("left_upperarm", "left_midarm", "left_forearm"))


def skinning_row_sum_error(model: BodyModel) -> float:
    """Largest ``|Σ_j w_vj − 1|`` over vertices."""
    return float(np.abs(model.skinning_weights.sum(axis=1) - 1.0).max())


def regressor_row_sum_error(model: BodyModel) -> float:
    """Largest ``|Σ_v R_jv − 1|`` over joints."""
    return float(np.abs(model.joint_regressor.sum(axis=1) - 1.0).max())


def rest_reproduction_error(model: BodyModel) -> float:
    """Largest vertex distance (m) between the zero-pose, zero-shape output and ``template``."""
    with torch.no_grad():
        out = model(pose=torch.zeros(1, model.pose_size, dtype=torch.float64))
    return float(np.linalg.norm(out.vertices[0].numpy() - model.template, axis=1).max())


def joint_depths(model: BodyModel, betas: np.ndarray | None = None) -> np.ndarray:
    """(B, J) signed distance (m, negative inside) of each rest-pose joint to the body surface, for
    shape coefficients ``betas`` (B, l) (default: the mean shape)."""
    from chore_eval.geometry.distances import MeshQuery

    betas = np.zeros((1, model.num_betas)) if betas is None else np.atleast_2d(betas)
    with torch.no_grad():
        out = model(betas=torch.as_tensor(betas, dtype=torch.float64))
    depths = []
    for vertices, joints in zip(out.vertices.numpy(), out.joints.numpy(), strict=True):
        depths.append(MeshQuery(vertices, model.faces).signed_distance(joints))
    return np.stack(depths)


def leg_chain_ordered(model: BodyModel) -> bool:
    """Rest pose: on each side hip above knee above ankle, the foot joint below and in front of the ankle,
    the left leg at +x and the right at −x."""
    j = model.joint_regressor @ model.template
    ok = True
    for hip, knee, ankle, foot, sign in ((1, 4, 7, 10, 1.0), (2, 5, 8, 11, -1.0)):
        ok &= bool(j[hip, 1] > j[knee, 1] > j[ankle, 1] > j[foot, 1])
        ok &= bool(j[foot, 2] > j[ankle, 2])
        ok &= bool(sign * j[hip, 0] > 0 and sign * j[knee, 0] > 0 and sign * j[ankle, 0] > 0)
    return ok


def elbow_bend_leak(model: BodyModel, angle_deg: float = 90.0, tol: float = 1e-6) -> tuple[int, int]:
    """Bend the left elbow by ``angle_deg``: (vertices moved, of which outside the left-arm parts)."""
    pose = torch.zeros(1, model.pose_size, dtype=torch.float64)
    pose[0, 3 * 18 + 1] = np.radians(angle_deg)  # left elbow, about the vertical axis in the T-pose
    with torch.no_grad():
        rest = model(pose=torch.zeros_like(pose)).vertices[0].numpy()
        bent = model(pose=pose).vertices[0].numpy()
    moved = np.linalg.norm(bent - rest, axis=1) > tol
    outside = moved & ~np.isin(model.part_labels, LEFT_ARM_PARTS)
    return int(moved.sum()), int(outside.sum())


def mesh_height(vertices: np.ndarray) -> float:
    """Vertical (y) extent of a rest-pose mesh (m)."""
    return float(vertices[:, 1].max() - vertices[:, 1].min())


def heights_for_beta0(model: BodyModel, values: tuple[float, ...] = (-2.0, 0.0, 2.0)) -> np.ndarray:
    """Rest-pose height (m) for β₀ set to each of ``values`` (other β zero)."""
    betas = np.zeros((len(values), model.num_betas))
    betas[:, 0] = values
    with torch.no_grad():
        out = model(betas=torch.as_tensor(betas, dtype=torch.float64))
    return np.array([mesh_height(v) for v in out.vertices.numpy()])


def part_components(model: BodyModel) -> tuple[np.ndarray, int]:
    """Connectivity of the part labels on the mesh.

    Returns (components per part on the mesh's largest connected piece (14,), number of the other
    mesh pieces (eyeballs and the like) that mix several parts). A clean labelling gives all ones and 0.
    """
    faces = model.faces
    num_v = model.num_vertices
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    graph = scipy.sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(num_v, num_v))
    _, piece = scipy.sparse.csgraph.connected_components(graph, directed=False)
    main = np.bincount(piece).argmax()
    labels = model.part_labels
    counts = np.zeros(len(PART_NAMES), dtype=np.int64)
    for part in range(len(PART_NAMES)):
        keep = (labels == part) & (piece == main)
        if not keep.any():
            continue
        same = keep[edges[:, 0]] & keep[edges[:, 1]]
        sub = scipy.sparse.coo_matrix(
            (np.ones(int(same.sum())), (edges[same, 0], edges[same, 1])), shape=(num_v, num_v)
        )
        n, comp = scipy.sparse.csgraph.connected_components(sub, directed=False)
        counts[part] = len(np.unique(comp[keep]))
    mixed = sum(len(np.unique(labels[piece == p])) > 1 for p in np.unique(piece) if p != main)
    return counts, int(mixed)


def run_checks(model: BodyModel, rng: np.random.Generator | None = None) -> dict[str, object]:
    """All checks, as a dict of name → value (used by ``chore-body info --check``)."""
    rng = rng or np.random.default_rng(0)
    counts, mixed = part_components(model)
    depths = joint_depths(model, rng.standard_normal((4, model.num_betas)))
    return {
        "skinning_row_sum_error": skinning_row_sum_error(model),
        "regressor_row_sum_error": regressor_row_sum_error(model),
        "rest_reproduction_error_m": rest_reproduction_error(model),
        "joints_outside_surface": int((depths.max(axis=0) > 0).sum()),
        "leg_chain_ordered": leg_chain_ordered(model),
        "elbow_bend_moved_non_arm_vertices": elbow_bend_leak(model)[1],
        "height_m_beta0_-2_0_+2": [round(float(h), 3) for h in heights_for_beta0(model)],
        "parts_present": int((np.bincount(model.part_labels, minlength=len(PART_NAMES)) > 0).sum()),
        "parts_not_one_region": [PART_NAMES[p] for p in np.flatnonzero(counts != 1)],
        "separate_pieces_mixing_parts": mixed,
    }
