"""PHOSA's interaction and depth-order terms, as pure torch functions (metres). The collision term is
:func:`chore_eval.fitting.energy.collision_loss`, shared with the CHORE fitter."""

from __future__ import annotations

import numpy as np
import torch

#: Softness (metres) of the depth-order hinge.
DEPTH_MARGIN = 0.02


def min_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Smallest distance between point sets (n, 3) and (m, 3); the gradient moves that closest pair; ()."""
    return torch.cdist(a, b).min()


def part_interaction_loss(obj_vertices: torch.Tensor, body_vertices: torch.Tensor,
                          pairs: list[tuple[np.ndarray, np.ndarray]]) -> torch.Tensor:
    """Σ over (object vertex ids, body vertex ids) pairs of the squared smallest distance between the two
    sets: the nearest points of each hand-made pair are pulled together. Returns ()."""
    total = obj_vertices.new_zeros(())
    for obj_ids, body_ids in pairs:
        total = total + min_distance(obj_vertices[obj_ids], body_vertices[body_ids]) ** 2
    return total


def coarse_interaction_loss(obj_vertices: torch.Tensor, body_vertices: torch.Tensor) -> torch.Tensor:
    """Squared distance between the two centroids (PHOSA's coarse interaction term); ()."""
    return ((obj_vertices.mean(0) - body_vertices.mean(0)) ** 2).sum()


def ordinal_depth_loss(depth_obj: torch.Tensor, depth_person: torch.Tensor, obj_front: torch.Tensor,
                       person_front: torch.Tensor, margin: float = DEPTH_MARGIN) -> torch.Tensor:
    """Depth-order term over one render box (H, W) each.

    Where ``person_front`` (the person's mask, not the object's) and both meshes render, the object drawn
    nearer than the person is penalised by margin·softplus((d_person − d_object)/margin); the same with the
    roles swapped where ``obj_front``. Mean over the box pixels; ().
    """
    both = torch.isfinite(depth_obj) & torch.isfinite(depth_person)
    zero = depth_obj.new_zeros(())
    total = zero
    for front, near, far in ((person_front, depth_person, depth_obj), (obj_front, depth_obj, depth_person)):
        sel = both & (front > 0.5)
        if sel.any():
            total = total + (margin * torch.nn.functional.softplus((near[sel] - far[sel]) / margin)).sum()
    return total / depth_obj.numel()


