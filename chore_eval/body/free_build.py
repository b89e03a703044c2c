"""Build the free SMPL-H-layout body model from the `anny` package (MakeHuman assets, CC0).

Only ``chore-body build-free`` and the rebuild test import this module; normal use reads the shipped
``data/free_smplh_<gender>.npz`` and needs neither ``anny`` nor ``warp-lang``.

Recipe (every step deterministic for a seed):

1. Sample adult phenotypes per gender (``sample_phenotypes``) from anny's own population model
   (``anny.shape_distribution.SimpleShapeDistribution``: height, weight, muscle and proportions drawn
   from Beta distributions conditioned on age, calibrated on WHO height-for-age data), with the
   morphological age uniform in 20..60 years and anny's ``gender`` (0 = male, 1 = female) uniform in
   [0, 0.15] for male, [0.85, 1] for female, [0, 1] for neutral.
2. Take anny's rest mesh and bone heads of each sample, moved so the pelvis (anny's root bone head) is
   at the origin and rotated into SMPL's frame (y up, facing +z, subject's left at +x):
   (x, y, z)_smpl = (x, z, −y)_anny.
3. Merge anny's 104 bones into the 52 SMPL-H joints (``ANNY_TO_SMPLH``): a vertex's weight for a joint
   is the sum of its anny weights over the bones that joint drives. Each joint sits at the head of its
   first anny bone (``SMPLH_PIVOTS``); the foot joint at the mean head of the five proximal toe bones;
   spine1..3, whose anny heads lie just under the skin of the back, are moved forward to 35 % of the
   torso's depth (``_centre_spine``).
4. Re-pose every sample from anny's A-pose into SMPL's T-pose with this toolkit's own skinning:
   the collar takes 30 % of the arm's elevation, the shoulder the rest so the upper arm points
   along ±x, the elbow straightens the forearm onto ±x.
5. Fit one sparse, non-negative joint regressor (rows sum to 1) over all T-posed samples: each joint
   from a ring of vertices around it (the body's cross-section through the joint, ``_fit_regressor``).
6. Per gender: template = mean T-posed sample, 10 shape directions = the leading principal components
   scaled by their standard deviation (so β ~ N(0, 1) spans the sampled population); the sign of
   each direction is fixed so that +β₀ is taller and every other direction's largest entry is positive.
7. BODY_25 landmark vertices, picked geometrically on the neutral template (``pick_landmarks``).
8. Faces: anny's quads split along their shorter diagonal (``triangulate_quads``), with the 56 quads whose
   diagonals are equally long split as recorded in ``TIED_QUAD_DIAGONALS``.
"""

from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
import torch
from scipy.spatial.transform import Rotation

from chore_eval.body.files import FREE_BUILD_LIBRARIES
from chore_eval.body.lbs import linear_blend_skinning
from chore_eval.body.skeleton import NUM_SMPLH_JOINTS, SMPLH_JOINT_NAMES, SMPLH_PARENTS, kinematic_levels

__all__ = [
    "ANNY_TO_SMPLH",
    "SMPLH_PIVOTS",
    "GENDERS",
    "FREE_MODEL_VERSION",
    "sample_phenotypes",
    "build_free_model",
    "free_model_arrays",
    "write_free_model",
    "anny_quads",
    "triangulate_quads",
    "TIED_QUAD_DIAGONALS",
    "installed_build_versions",
    "build_version_differences",
    "free_model_faces",
]

FREE_MODEL_VERSION = 1
GENDERS = ("neutral", "male", "female")
NUM_BETAS = 10
REGRESSOR_SUPPORT = 160
COLLAR_SHARE = 0.3
SPINE_DEPTH = 0.35
AGE_RANGE = (20.0, 60.0)
GENDER_RANGES = {"neutral": (0.0, 1.0), "male": (0.0, 0.15), "female": (0.85, 1.0)}
#: Diagonals whose squared lengths agree to this relative tolerance are equally long. On anny 0.6.2's mesh
#: the 56 ties agree to 1e-14 (float64 rounding) and the closest other pair differs by 3e-5.
DIAGONAL_TIE_RTOL = 1e-9
#: The diagonal (vertex pair, smaller id first) along which the shipped model splits each of anny's quads
#: whose two diagonals are exactly as long: the eyeballs' symmetric grids (vertices 13 574-13 717), whose
#: MakeHuman coordinates (4 decimals) make both diagonals equal. anny itself splits every quad along the
#: shorter diagonal by comparing float64 lengths, so these ties fall to the last bit of its coordinate
#: transform (a matrix product whose rounding depends on the CPU's MKL code path: with
#: MKL_ENABLE_INSTRUCTIONS=SSE4_2 a fresh anny cache splits 6 of them the other way, 24 face entries).
TIED_QUAD_DIAGONALS = frozenset({
    (13574, 13592), (13575, 13583), (13576, 13584), (13576, 13586), (13577, 13587), (13577, 13639),
    (13577, 13641), (13578, 13642), (13579, 13587), (13579, 13643), (13580, 13588), (13580, 13590),
    (13581, 13591), (13591, 13609), (13595, 13603), (13597, 13607), (13601, 13637), (13603, 13613),
    (13604, 13614), (13605, 13615), (13606, 13616), (13609, 13645), (13610, 13628), (13618, 13636),
    (13629, 13639), (13631, 13641), (13633, 13641), (13635, 13643), (13646, 13664), (13647, 13655),
    (13648, 13656), (13648, 13658), (13649, 13659), (13649, 13711), (13649, 13713), (13650, 13714),
    (13651, 13659), (13651, 13715), (13652, 13660), (13652, 13662), (13653, 13663), (13663, 13681),
    (13667, 13675), (13669, 13679), (13673, 13709), (13675, 13685), (13676, 13686), (13677, 13687),
    (13678, 13688), (13681, 13717), (13682, 13700), (13690, 13708), (13701, 13711), (13703, 13713),
    (13705, 13713), (13707, 13715),
})

_ANNY_TO_SMPLH_SIDED = {
    "pelvis": "pelvis",
    "upperleg01": "hip",
    "upperleg02": "hip",
    "lowerleg01": "knee",
    "lowerleg02": "knee",
    "foot": "ankle",
    "clavicle": "collar",
    "shoulder01": "collar",
    "upperarm01": "shoulder",
    "upperarm02": "shoulder",
    "lowerarm01": "elbow",
    "lowerarm02": "elbow",
    "wrist": "wrist",
    "metacarpal1": "wrist",
    "metacarpal2": "wrist",
    "metacarpal3": "wrist",
    "metacarpal4": "wrist",
    "eye": "head",
}
# anny's finger1 is the thumb, finger2..5 index, middle, ring, pinky.
_FINGERS = {
    "finger1": "thumb",
    "finger2": "index",
    "finger3": "middle",
    "finger4": "ring",
    "finger5": "pinky",
}
_CENTRAL = {
    "root": "pelvis",
    "spine05": "pelvis",
    "spine04": "spine1",
    "spine03": "spine1",
    "spine02": "spine2",
    "spine01": "spine3",
    "neck01": "neck",
    "neck02": "neck",
    "neck03": "neck",
    "head": "head",
}


def _smplh_joint_of(bone: str) -> int:
    """SMPL-H joint index that drives anny bone ``bone`` (e.g. ``"lowerarm02.L"``)."""
    if bone in _CENTRAL:
        return SMPLH_JOINT_NAMES.index(_CENTRAL[bone])
    base, _, side = bone.partition(".")
    side_name = {"L": "left", "R": "right"}[side]
    if base.startswith("toe"):
        return SMPLH_JOINT_NAMES.index(f"{side_name}_foot")
    if base.startswith("finger"):
        finger, _, k = base.partition("-")
        return SMPLH_JOINT_NAMES.index(f"{side_name}_{_FINGERS[finger]}{k}")
    joint = _ANNY_TO_SMPLH_SIDED[base]
    if joint in ("pelvis", "head"):
        return SMPLH_JOINT_NAMES.index(joint)
    return SMPLH_JOINT_NAMES.index(f"{side_name}_{joint}")


def _pivots() -> dict[str, tuple[str, ...]]:
    pivots: dict[str, tuple[str, ...]] = {
        "pelvis": ("root",),
        "spine1": ("spine04",),
        "spine2": ("spine02",),
        "spine3": ("spine01",),
        "neck": ("neck01",),
        "head": ("head",),
    }
    for s, side in (("L", "left"), ("R", "right")):
        pivots.update(
            {
                f"{side}_hip": (f"upperleg01.{s}",),
                f"{side}_knee": (f"lowerleg01.{s}",),
                f"{side}_ankle": (f"foot.{s}",),
                f"{side}_foot": tuple(f"toe{t}-1.{s}" for t in range(1, 6)),
                f"{side}_collar": (f"clavicle.{s}",),
                f"{side}_shoulder": (f"upperarm01.{s}",),
                f"{side}_elbow": (f"lowerarm01.{s}",),
                f"{side}_wrist": (f"wrist.{s}",),
            }
        )
        for finger, name in _FINGERS.items():
            for k in (1, 2, 3):
                pivots[f"{side}_{name}{k}"] = (f"{finger}-{k}.{s}",)
    return pivots


ANNY_TO_SMPLH = _smplh_joint_of
SMPLH_PIVOTS: dict[str, tuple[str, ...]] = _pivots()
_ANNY_TO_SMPL_FRAME = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def sample_phenotypes(
    anny_model: Any, gender: str, count: int, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """``count`` adult anny phenotypes for ``gender``, each (count,) in [0, 1] (see the module docstring)."""
    from anny.shape_distribution import SimpleShapeDistribution

    lo, hi = GENDER_RANGES[gender]
    dtype = anny_model.dtype
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(rng.integers(2**31 - 1)))
        dist = SimpleShapeDistribution(
            anny_model,
            morphological_age_distribution=torch.distributions.Uniform(
                torch.tensor(AGE_RANGE[0], dtype=dtype), torch.tensor(AGE_RANGE[1], dtype=dtype)
            ),
            gender_distribution=torch.distributions.Uniform(
                torch.tensor(lo, dtype=dtype), torch.tensor(hi, dtype=dtype)
            ),
        )
        _, phenotypes = dist.sample(count)
    return {k: v.detach().numpy().astype(np.float64) for k, v in phenotypes.items()}


def _anny_rest(
    model: Any, phenotypes: dict[str, np.ndarray], chunk: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """Rest vertices (N, V, 3) and bone heads (N, 104, 3) of anny samples, in SMPL's frame (float64)."""
    count = len(next(iter(phenotypes.values())))
    verts, heads = [], []
    with torch.no_grad():
        for start in range(0, count, chunk):
            kwargs = {
                k: torch.as_tensor(v[start : start + chunk], dtype=torch.float64)
                for k, v in phenotypes.items()
            }
            rest = model(phenotype_kwargs=kwargs)
            root = rest["rest_bone_heads"][
                :, :1
            ].numpy()  # anny keeps the feet fixed; SMPL-like: pelvis fixed
            verts.append((rest["rest_vertices"].numpy() - root) @ _ANNY_TO_SMPL_FRAME.T)
            heads.append((rest["rest_bone_heads"].numpy() - root) @ _ANNY_TO_SMPL_FRAME.T)
    return np.concatenate(verts), np.concatenate(heads)


def _merged_weights(model: Any) -> np.ndarray:
    """(V, 52) SMPL-H skinning weights: anny's weights summed over the bones each joint drives."""
    bone_to_joint = np.array([_smplh_joint_of(b) for b in model.bone_labels])
    idx = model.vertex_bone_indices.numpy()
    w = model.vertex_bone_weights.numpy()
    merged = np.zeros((idx.shape[0], NUM_SMPLH_JOINTS))
    np.add.at(
        merged, (np.repeat(np.arange(idx.shape[0]), idx.shape[1]), bone_to_joint[idx].ravel()), w.ravel()
    )
    return merged / merged.sum(axis=1, keepdims=True)


def _pivot_joints(heads: np.ndarray, bone_labels: list[str]) -> np.ndarray:
    """(N, 52, 3) SMPL-H joint positions from anny bone heads (N, 104, 3)."""
    ids = [[bone_labels.index(b) for b in SMPLH_PIVOTS[name]] for name in SMPLH_JOINT_NAMES]
    return np.stack([heads[:, i].mean(axis=1) for i in ids], axis=1)


def _centre_spine(joints: np.ndarray, verts: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Move spine1..3 from anny's bone heads (a few mm under the skin of the back) to SPINE_DEPTH of the
    way from the back to the front of the torso at their height, so they stay inside every shape."""
    joints = joints.copy()
    mean_v, mean_j = verts.mean(axis=0), joints.mean(axis=0)
    torso = np.isin(
        np.argmax(weights, axis=1),
        [SMPLH_JOINT_NAMES.index(n) for n in ("pelvis", "spine1", "spine2", "spine3")],
    )
    for name in ("spine1", "spine2", "spine3"):
        j = SMPLH_JOINT_NAMES.index(name)
        band = torso & (np.abs(mean_v[:, 0]) < 0.03) & (np.abs(mean_v[:, 1] - mean_j[j, 1]) < 0.02)
        front = band & (mean_v[:, 2] > mean_j[j, 2])
        back = band & (mean_v[:, 2] <= mean_j[j, 2])
        z_front = verts[:, front, 2].max(axis=1)
        z_back = verts[:, back, 2].min(axis=1)
        joints[:, j, 2] = z_back + SPINE_DEPTH * (z_front - z_back)
    return joints


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3, 3) smallest rotations taking directions a (N, 3) onto b (N, 3)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.arctan2(sin[:, 0], np.sum(a * b, axis=-1))
    rotvec = axis / np.maximum(sin, 1e-12) * angle[:, None]
    return Rotation.from_rotvec(rotvec).as_matrix()


def _t_pose_rotations(joints: np.ndarray) -> np.ndarray:
    """(N, 52, 3, 3) local rotations taking each A-posed sample's arms to a T-pose (others identity)."""
    count = joints.shape[0]
    local = np.tile(np.eye(3), (count, NUM_SMPLH_JOINTS, 1, 1))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        collar, shoulder, elbow, wrist = (
            SMPLH_JOINT_NAMES.index(f"{side}_{n}") for n in ("collar", "shoulder", "elbow", "wrist")
        )
        target = np.tile([sign, 0.0, 0.0], (count, 1))
        upper = joints[:, elbow] - joints[:, shoulder]
        full = Rotation.from_matrix(_align(upper, target)).as_rotvec()
        world_c = Rotation.from_rotvec(COLLAR_SHARE * full).as_matrix()
        rotated_upper = (world_c @ upper[..., None])[..., 0]
        world_s = _align(rotated_upper, target) @ world_c
        fore = (world_s @ (joints[:, wrist] - joints[:, elbow])[..., None])[..., 0]
        world_e = _align(fore, target) @ world_s
        local[:, collar] = world_c
        local[:, shoulder] = np.swapaxes(world_c, 1, 2) @ world_s
        local[:, elbow] = np.swapaxes(world_s, 1, 2) @ world_e
    return local


def _t_pose(
    verts: np.ndarray, joints: np.ndarray, weights: np.ndarray, chunk: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """Re-pose samples (N, V, 3) with joints (N, 52, 3) into the T-pose; returns posed vertices and joints."""
    rot = _t_pose_rotations(joints)
    pose = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(len(verts), -1)
    levels = [torch.as_tensor(level) for level in kinematic_levels(SMPLH_PARENTS)]
    out_v, out_j = [], []
    w = torch.as_tensor(weights)
    zero_dirs = torch.zeros(verts.shape[1], 3, 1, dtype=torch.float64)
    zero_jdirs = torch.zeros(NUM_SMPLH_JOINTS, 3, 1, dtype=torch.float64)
    with torch.no_grad():
        for i in range(0, len(verts), chunk):
            # per-sample rest meshes: the (B, V, 3) template broadcasts through the skinning
            v, j = linear_blend_skinning(
                torch.as_tensor(pose[i : i + chunk]),
                torch.zeros(len(pose[i : i + chunk]), 1, dtype=torch.float64),
                torch.as_tensor(verts[i : i + chunk]),
                zero_dirs,
                torch.as_tensor(joints[i : i + chunk]),
                zero_jdirs,
                w,
                torch.as_tensor(SMPLH_PARENTS),
                levels,
            )
            out_v.append(v.numpy())
            out_j.append(j.numpy())
    return np.concatenate(out_v), np.concatenate(out_j)


def _joint_axis(j: int, mean_j: np.ndarray) -> np.ndarray:
    """Unit direction of the bone at joint ``j``: towards its only child, else from its parent."""
    children = np.flatnonzero(SMPLH_PARENTS == j)
    if len(children) == 1:
        d = mean_j[children[0]] - mean_j[j]
    elif SMPLH_PARENTS[j] >= 0:
        d = mean_j[j] - mean_j[SMPLH_PARENTS[j]]
    else:
        d = np.array([0.0, 1.0, 0.0])
    return d / np.linalg.norm(d)


def _fit_regressor(verts: np.ndarray, joints: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(52, V) non-negative joint regressor, rows summing to 1, fitted over samples (N, V, 3) → (N, 52, 3).

    A joint's support is the cross-section of the body through it: vertices skinned to the joint, its
    parent or its children, in a slab perpendicular to the bone (grown from 1 cm until it holds 48
    vertices), the REGRESSOR_SUPPORT nearest of them. A convex combination of a ring around the joint
    keeps the regressed joint inside the body.
    """
    mean_v = verts.mean(axis=0)
    mean_j = joints.mean(axis=0)
    regressor = np.zeros((NUM_SMPLH_JOINTS, verts.shape[1]))
    for j in range(NUM_SMPLH_JOINTS):
        children = np.flatnonzero(SMPLH_PARENTS == j)
        family = [j, *children] + ([SMPLH_PARENTS[j]] if SMPLH_PARENTS[j] >= 0 else [])
        candidates = np.flatnonzero(weights[:, family].sum(axis=1) > 0.3)
        offset = mean_v[candidates] - mean_j[j]
        along = np.abs(offset @ _joint_axis(j, mean_j))
        half = 0.01
        while np.count_nonzero(along < half) < 48:
            half *= 1.25
        slab = candidates[along < half]
        dist = np.linalg.norm(mean_v[slab] - mean_j[j], axis=1)
        support = slab[np.argsort(dist)[:REGRESSOR_SUPPORT]]
        # rows: every coordinate of every sample, plus a heavily weighted sum-to-one row
        a = verts[:, support, :].transpose(0, 2, 1).reshape(-1, len(support))
        b = joints[:, j, :].reshape(-1)
        a = np.vstack([a, 100.0 * np.ones((1, len(support)))])
        b = np.append(b, 100.0)
        w, _ = scipy.optimize.nnls(a, b, maxiter=50 * len(support))
        regressor[j, support] = w / w.sum()
    return regressor


def pick_landmarks(
    template: np.ndarray, anny_bone_weights: np.ndarray, bone_labels: list[str]
) -> dict[str, int]:
    """BODY_25 landmark vertex ids on a T-posed template (V, 3) (SMPL frame: y up, facing +z, left +x).

    ``anny_bone_weights`` is (V, 104). Rules: nose = most forward (max z) head vertex within 1 cm of
    the mid-plane; eye = most forward vertex skinned mostly to that eye bone (the pupil); ear = most
    lateral head vertex between 6 cm below and 2 cm above the eyes, behind the eye; big/small toe =
    most forward vertex skinned mostly to toe 1 / toe 5; heel = most backward foot vertex in the
    lowest 3 cm of that foot.
    """
    dominant = np.array(bone_labels)[np.argmax(anny_bone_weights, axis=1)]
    ids: dict[str, int] = {}

    def best(mask: np.ndarray, score: np.ndarray) -> int:
        cand = np.flatnonzero(mask)
        if cand.size == 0:
            raise ValueError("no candidate vertex for a BODY_25 landmark")
        return int(cand[np.argmax(score[cand])])

    head = np.isin(dominant, ["head", "neck03"])
    x, y, z = template.T
    ids["nose"] = best(head & (np.abs(x) < 0.01), z)
    eye_y = {}
    for s, side in (("L", "left"), ("R", "right")):
        eye = dominant == f"eye.{s}"
        ids[f"{side}_eye"] = best(eye, z)
        eye_y[side] = template[ids[f"{side}_eye"]]
    for s, side, sign in (("L", "left", 1.0), ("R", "right", -1.0)):
        ref = eye_y[side]
        band = head & (y > ref[1] - 0.06) & (y < ref[1] + 0.02) & (z < ref[2] - 0.03)
        ids[f"{side}_ear"] = best(band, sign * x)
        toe = np.char.startswith(dominant.astype(str), "toe") & np.char.endswith(
            dominant.astype(str), f".{s}"
        )
        ids[f"{side}_big_toe"] = best(np.char.startswith(dominant.astype(str), "toe1-") & toe, z)
        ids[f"{side}_small_toe"] = best(np.char.startswith(dominant.astype(str), "toe5-") & toe, z)
        foot = dominant == f"foot.{s}"
        low = foot & (y < y[foot].min() + 0.03)
        ids[f"{side}_heel"] = best(low, -z)
    return ids


def anny_quads(triangles: np.ndarray) -> np.ndarray:
    """(Q, 4) quads [a, b, c, d] of anny's triangulated mesh (2Q, 3).

    anny (0.6) writes each quad as two consecutive triangles, [a, b, c], [c, d, a] (split along a-c)
    or [a, b, d], [d, b, c] (along b-d); raises ``ValueError`` if a pair is neither.
    """
    triangles = np.asarray(triangles, dtype=np.int64)
    if triangles.ndim != 2 or triangles.shape[1] != 3 or len(triangles) % 2:
        raise ValueError(f"anny's faces have shape {triangles.shape}; expected an even number of triangles")
    t0, t1 = triangles[0::2], triangles[1::2]
    along_ac = (t1[:, 0] == t0[:, 2]) & (t1[:, 2] == t0[:, 0])
    along_bd = (t1[:, 0] == t0[:, 2]) & (t1[:, 1] == t0[:, 1])
    quads = np.where(
        along_ac[:, None],
        np.stack([t0[:, 0], t0[:, 1], t0[:, 2], t1[:, 1]], axis=1),
        np.stack([t0[:, 0], t0[:, 1], t1[:, 2], t0[:, 2]], axis=1),
    )
    bad = np.flatnonzero(along_ac == along_bd)
    if bad.size:
        raise ValueError(
            f"anny's triangles {2 * bad[0]} and {2 * bad[0] + 1} are not the two halves of one quad: "
            "this anny version lays out its faces differently from anny 0.6"
        )
    return quads


def triangulate_quads(
    quads: np.ndarray,
    vertices: np.ndarray,
    tied_diagonals: frozenset[tuple[int, int]] = TIED_QUAD_DIAGONALS,
    rtol: float = DIAGONAL_TIE_RTOL,
) -> np.ndarray:
    """(2Q, 3) triangles: each quad [a, b, c, d] of (Q, 4) split along its shorter diagonal, as anny does
    ([a, b, c], [c, d, a] along a-c, else [a, b, d], [d, b, c]), on rest ``vertices`` (V, 3).

    Equally long diagonals (within ``rtol``) are split along the one listed in ``tied_diagonals``, so the
    result does not depend on the last bits of ``vertices``; a tie listed for neither diagonal, or a listed
    diagonal whose quad is not a tie, raises ``ValueError``.
    """
    quads = np.asarray(quads, dtype=np.int64)
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c, d = quads.T
    ac = np.sum((v[a] - v[c]) ** 2, axis=1)
    bd = np.sum((v[b] - v[d]) ** 2, axis=1)
    along_ac = ac < bd
    tied = np.flatnonzero(np.abs(ac - bd) <= rtol * np.maximum(ac, bd))
    used = set()
    for q in tied:
        pair_ac, pair_bd = tuple(sorted((int(a[q]), int(c[q])))), tuple(sorted((int(b[q]), int(d[q]))))
        if (pair_ac in tied_diagonals) == (pair_bd in tied_diagonals):
            raise ValueError(
                f"quad {q} {quads[q].tolist()} has two equally long diagonals and no recorded split "
                "(TIED_QUAD_DIAGONALS): the body mesh differs from the one the shipped model was built from"
            )
        along_ac[q] = pair_ac in tied_diagonals
        used.add(pair_ac if along_ac[q] else pair_bd)
    if used != set(tied_diagonals):
        stale = sorted(set(tied_diagonals) - used)
        raise ValueError(f"recorded tie splits {stale[:4]} match no quad with equally long diagonals")
    first = np.where(along_ac[:, None], quads[:, [0, 1, 2]], quads[:, [0, 1, 3]])
    second = np.where(along_ac[:, None], quads[:, [2, 3, 0]], quads[:, [3, 1, 2]])
    return np.stack([first, second], axis=1).reshape(-1, 3)


def free_model_faces(anny_model: Any) -> np.ndarray:
    """(F, 3) int64 triangles of the free model: anny's quads re-split by ``triangulate_quads`` on anny's
    rest template, the same on every machine (anny's own split of tied quads is not)."""
    return triangulate_quads(anny_quads(anny_model.faces.numpy()), anny_model.template_vertices.numpy())


def build_version_differences(recorded: dict[str, str], installed: dict[str, str]) -> list[str]:
    """``"name recorded (installed other)"`` for each library installed at another version than recorded."""
    return [
        f"{name} {recorded.get(name, 'not recorded')} (installed {version})"
        for name, version in installed.items()
        if recorded.get(name) != version
    ]


def build_free_model(
    samples: int = 200, seed: int = 0, anny_model: Any = None, progress: Any = None
) -> dict[str, dict[str, np.ndarray]]:
    """Build the free model: ``{gender: SMPL-H-layout arrays}`` for neutral, male and female.

    ``samples`` phenotypes per gender; ``seed`` drives all sampling. Needs ``anny`` (and warp-lang).
    """
    if anny_model is None:
        import anny  # optional dependency: pip install 'chore-toolkit[anny]'

        anny_model = anny.Anny()
    rng = np.random.default_rng(seed)
    say = progress or (lambda msg: None)
    labels = list(anny_model.bone_labels)
    weights = _merged_weights(anny_model)
    rest, posed_joints, tposed = {}, {}, {}
    for gender in GENDERS:
        say(f"sampling {samples} {gender} phenotypes")
        verts, heads = _anny_rest(anny_model, sample_phenotypes(anny_model, gender, samples, rng))
        joints = _centre_spine(_pivot_joints(heads, labels), verts, weights)
        say(f"re-posing {gender} samples into the T-pose")
        tposed[gender], posed_joints[gender] = _t_pose(verts, joints, weights)
        rest[gender] = verts
    say("fitting the joint regressor")
    all_v = np.concatenate([tposed[g] for g in GENDERS])
    all_j = np.concatenate([posed_joints[g] for g in GENDERS])
    regressor = _fit_regressor(all_v, all_j, weights)
    faces = free_model_faces(anny_model)
    anny_weights = np.zeros((weights.shape[0], len(labels)))
    np.put_along_axis(
        anny_weights, anny_model.vertex_bone_indices.numpy(), anny_model.vertex_bone_weights.numpy(), axis=1
    )
    result: dict[str, dict[str, np.ndarray]] = {}
    landmarks = None
    for gender in GENDERS:
        say(f"shape space for {gender}")
        template, shapedirs = _shape_space(tposed[gender])
        if landmarks is None:
            landmarks = pick_landmarks(template, anny_weights, labels)
        result[gender] = free_model_arrays(
            template, shapedirs, regressor, weights, faces, landmarks, gender, samples=samples, seed=seed
        )
    return result


def installed_build_versions() -> dict[str, str]:
    """``{library: version}`` of the installed ``FREE_BUILD_LIBRARIES`` (``"not installed"`` if absent)."""
    versions = {}
    for name in FREE_BUILD_LIBRARIES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def _shape_space(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (V, 3) and 10 shape directions (V, 3, 10) scaled to unit-variance coefficients."""
    count, num_v, _ = samples.shape
    flat = samples.reshape(count, -1)
    mean = flat.mean(axis=0)
    centred = flat - mean
    # principal components through the small (N, N) Gram matrix: N samples << 3V coordinates
    eigval, eigvec = np.linalg.eigh(centred @ centred.T)
    order = np.argsort(eigval)[::-1][:NUM_BETAS]
    s = np.sqrt(np.maximum(eigval[order], 0.0))
    vt = (centred.T @ eigvec[:, order] / s).T
    dirs = vt * (s[:, None] / np.sqrt(count - 1))
    heights = samples[:, :, 1].max(axis=1) - samples[:, :, 1].min(axis=1)
    coeffs = centred @ vt.T
    for k in range(NUM_BETAS):
        if k == 0:
            flip = np.corrcoef(coeffs[:, 0], heights)[0, 1] < 0
        else:
            flip = dirs[k][np.argmax(np.abs(dirs[k]))] < 0
        if flip:
            dirs[k] = -dirs[k]
    return mean.reshape(num_v, 3), dirs.T.reshape(num_v, 3, NUM_BETAS)


def free_model_arrays(
    template: np.ndarray,
    shapedirs: np.ndarray,
    regressor: np.ndarray,
    weights: np.ndarray,
    faces: np.ndarray,
    landmarks: dict[str, int],
    gender: str,
    samples: int,
    seed: int,
    versions: dict[str, str] | None = None,
) -> dict[str, np.ndarray]:
    """The SMPL-H ``.npz`` layout (the keys SMPL-H loaders read) plus the free model's own keys;
    ``versions`` (default: the installed ones) is recorded as ``build_versions``."""
    num_v = template.shape[0]
    names = sorted(landmarks)
    parents = SMPLH_PARENTS.copy()
    return {
        "v_template": template.astype(np.float32),
        "shapedirs": shapedirs.astype(np.float32),
        # SMPL-H loaders expect pose correctives; the free model has none (all zero, compresses away).
        "posedirs": np.zeros((num_v, 3, 9 * (NUM_SMPLH_JOINTS - 1)), dtype=np.float32),
        "pose_correctives": np.array(False),
        "J_regressor": regressor.astype(np.float32),
        "J": (regressor @ template).astype(np.float32),
        "weights": weights.astype(np.float32),
        "kintree_table": np.stack([parents, np.arange(NUM_SMPLH_JOINTS)]).astype(np.int64),
        "f": faces.astype(np.int32),
        # No learned hand pose space: identity components, zero mean (PCA coefficients = axis-angle).
        "hands_componentsl": np.eye(45, dtype=np.float32),
        "hands_componentsr": np.eye(45, dtype=np.float32),
        "hands_meanl": np.zeros(45, dtype=np.float32),
        "hands_meanr": np.zeros(45, dtype=np.float32),
        "hands_coeffsl": np.zeros((1, 45), dtype=np.float32),
        "hands_coeffsr": np.zeros((1, 45), dtype=np.float32),
        "bs_style": np.array("lbs"),
        "bs_type": np.array("lrotmin"),
        "gender": np.array(gender),
        "landmark_names": np.array(names),
        "landmark_ids": np.array([landmarks[n] for n in names], dtype=np.int64),
        "free_model_version": np.array(FREE_MODEL_VERSION),
        "build_samples": np.array(samples),
        "build_seed": np.array(seed),
        "build_versions": np.array(json.dumps(installed_build_versions() if versions is None else versions)),
    }


def write_free_model(out_dir: str | Path, models: dict[str, dict[str, np.ndarray]]) -> list[Path]:
    """Write ``free_smplh_<gender>.npz`` for each gender into ``out_dir`` (atomically); returns the paths."""
    from chore_eval.common.atomic import save_npz_atomic

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for gender, arrays in models.items():
        path = out_dir / f"free_smplh_{gender}.npz"
        save_npz_atomic(path, compressed=True, **arrays)
        paths.append(path)
    return paths
