"""Linear blend skinning for SMPL-family models, in torch (the one body-model forward of the toolkit).

The standard algorithm (Loper et al. 2015), written from its definition:

1. shaped rest vertices   v_s = T + S·β                        (V, 3)
2. rest joints            J = R·v_s  (precomputed as J_T + (R·S)·β, exact because R is linear)
3. pose correctives       v_p = v_s + P·vec(R_j − I for j ≥ 1)   (skipped when the model has none)
4. world transforms       G_j = G_parent(j) · [R_j | J_j − J_parent(j)],  G_0 = [R_0 | J_0]
5. skinning               v = Σ_j w_vj · (G_j · [I | −J_j]) · v_p

Rotations are axis-angle relative to the parent in the rest pose's world-aligned axes (SMPL's
convention, root orientation at joint 0). All inputs are torch tensors of one dtype; everything is
differentiable.
"""

from __future__ import annotations

import roma
import torch

__all__ = ["shape_blend", "rigid_transforms", "skin_vertices", "linear_blend_skinning"]


def shape_blend(template: torch.Tensor, shapedirs: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) points ``template`` (N, 3) + ``shapedirs`` (N, 3, L) · ``betas`` (B, l ≤ L)."""
    num = betas.shape[-1]
    return template + torch.einsum("bl,ncl->bnc", betas, shapedirs[..., :num])


def _matmul3(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Batched products of small matrices (..., n, k) @ (..., k, m) as a broadcast sum (faster than bmm
    on the CPU for 3×3 blocks, and its backward is elementwise too)."""
    return (a.unsqueeze(-1) * b.unsqueeze(-3)).sum(dim=-2)


def rigid_transforms(
    rotations: torch.Tensor, joints: torch.Tensor, parents: torch.Tensor, levels: list[torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor]:
    """World transforms of every joint.

    Args:
        rotations: (B, J, 3, 3) local rotation of each joint relative to its parent.
        joints: (B, J, 3) rest joint positions.
        parents: (J,) parent index (−1 for the root).
        levels: joint indices grouped by tree depth (see ``skeleton.kinematic_levels``).
    Returns:
        posed joints (B, J, 3) and skinning transforms (B, J, 3, 4) that map rest points to posed
        points for a vertex bound rigidly to that joint.
    """
    batch, num_joints = joints.shape[:2]
    order = torch.cat(levels)
    position = torch.empty_like(order)
    position[order] = torch.arange(num_joints, device=order.device)
    rel = torch.cat([joints[:, :1], joints[:, 1:] - joints[:, parents[1:]]], dim=1)
    bottom = joints.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(batch, num_joints, 1, 4)
    local = torch.cat([torch.cat([rotations, rel.unsqueeze(-1)], dim=-1), bottom], dim=-2)
    # Compose level by level in tree order, one 4×4 product per level (no in-place writes).
    acc = local[:, levels[0]]
    for level in levels[1:]:
        acc = torch.cat([acc, acc[:, position[parents[level]]] @ local[:, level]], dim=1)
    world = acc[:, position]
    world_R, world_t = world[..., :3, :3], world[..., :3, 3]
    # A_j = G_j · [I | −J_j]: rotation R_j, translation t_j − R_j · J_j.
    skin_t = world_t - _matmul3(world_R, joints.unsqueeze(-1))[..., 0]
    return world_t, torch.cat([world_R, skin_t.unsqueeze(-1)], dim=-1)


def skin_vertices(vertices: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """(B, V, 3) skinned vertices from rest ``vertices`` (B, V, 3), ``weights`` (V, J), ``transforms``
    (B, J, 3, 4)."""
    batch, num_joints = transforms.shape[:2]
    # Blend in a vertex-last layout (B, column, row, V): every slice below is contiguous, which keeps
    # the elementwise work and its backward cheap on the CPU.
    columns = transforms.permute(0, 3, 2, 1).reshape(batch, 12, num_joints)
    # unbind and split rather than indexing: the backward of each selection would allocate and zero-fill
    # a tensor of the whole input, and autograd would then sum those
    b0, b1, b2, b3 = (columns @ weights.T).reshape(batch, 4, 3, -1).unbind(1)
    x, y, z = vertices.transpose(1, 2).split(1, dim=1)
    out = b0 * x + b1 * y + b2 * z + b3
    return out.transpose(1, 2).contiguous()


def _rotations_and_rest_joints(
    pose: torch.Tensor, betas: torch.Tensor, joint_template: torch.Tensor, joint_shapedirs: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, J, 3, 3) local rotations of a (B, 3J) axis-angle pose and (B, J, 3) shaped rest joints."""
    num_joints = joint_template.shape[-2]
    rotations = roma.rotvec_to_rotmat(pose.reshape(pose.shape[0], num_joints, 3))
    return rotations, shape_blend(joint_template, joint_shapedirs, betas)


def posed_joints(
    pose: torch.Tensor,
    betas: torch.Tensor,
    joint_template: torch.Tensor,
    joint_shapedirs: torch.Tensor,
    parents: torch.Tensor,
    levels: list[torch.Tensor],
) -> torch.Tensor:
    """(B, J, 3) posed joints exactly as :func:`linear_blend_skinning` returns them, without skinning the
    vertices (a few hundred times less work for the joint metrics). Arguments as there."""
    rotations, joints = _rotations_and_rest_joints(pose, betas, joint_template, joint_shapedirs)
    return rigid_transforms(rotations, joints, parents, levels)[0]


def linear_blend_skinning(
    pose: torch.Tensor,
    betas: torch.Tensor,
    template: torch.Tensor,
    shapedirs: torch.Tensor,
    joint_template: torch.Tensor,
    joint_shapedirs: torch.Tensor,
    weights: torch.Tensor,
    parents: torch.Tensor,
    levels: list[torch.Tensor],
    posedirs: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose and shape a SMPL-family body.

    Args:
        pose: (B, 3J) axis-angle per joint (radians).
        betas: (B, l) shape coefficients, l ≤ L.
        template: (V, 3) rest vertices at zero shape (metres), or (B, V, 3) one per body.
        shapedirs: (V, 3, L).
        joint_template: (J, 3) = regressor · template (or (B, J, 3)).
        joint_shapedirs: (J, 3, L) = regressor · shapedirs.
        weights: (V, J) skinning weights (rows sum to 1).
        parents: (J,). levels: joint ids grouped by tree depth.
        posedirs: (9(J−1), 3V) pose-corrective basis or None.
    Returns:
        vertices (B, V, 3) and joints (B, J, 3), in the model frame (no translation applied).
    """
    rotations, joints = _rotations_and_rest_joints(pose, betas, joint_template, joint_shapedirs)
    batch = pose.shape[0]
    v_shaped = shape_blend(template, shapedirs, betas)
    if posedirs is not None:
        eye = torch.eye(3, dtype=pose.dtype, device=pose.device)
        features = (rotations[:, 1:] - eye).reshape(batch, -1)
        v_shaped = v_shaped + (features @ posedirs).reshape(batch, -1, 3)
    posed_joints, transforms = rigid_transforms(rotations, joints, parents, levels)
    return skin_vertices(v_shaped, weights, transforms), posed_joints
