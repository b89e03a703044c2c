"""Object pose initialisation (PHOSA): rotation hypotheses uniform on SO(3), each with the translation that
makes the projected template box match the visible mask box, the best ones refined by the
occlusion-aware silhouette loss plus the distance-transform edge term, the lowest loss kept."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import roma
import torch

from chore_eval.geometry.camera import project
from chore_eval.geometry.rotations import random_rotations
from chore_eval.render.silhouette import (
    RenderBox,
    edge_loss,
    mask_distance_transform,
    occlusion_aware_loss,
    render_silhouette,
)


def box_matched_translation(points: np.ndarray, K: np.ndarray, bbox: tuple[float, float, float, float],
                            iterations: int = 4) -> np.ndarray:
    """Translations (N, 3) placing each of N point sets (N, V, 3) (object frame axes, origin at the object
    centre, metres) so that the bounding box of its projection matches ``bbox`` (u0, v0, u1, v1) pixels:
    the depth scales the box size (geometric mean of width and height), then x, y centre it."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim == 2:
        points = points[None]
    u0, v0, u1, v1 = bbox
    target_size = np.sqrt(max(u1 - u0, 1.0) * max(v1 - v0, 1.0))
    target_center = np.array([(u0 + u1) / 2, (v0 + v1) / 2])
    focal = np.sqrt(K[0, 0] * K[1, 1])
    extent = np.linalg.norm(points.max(1) - points.min(1), axis=1) / np.sqrt(3)
    z = np.maximum(focal * extent / target_size, 0.2)
    t = np.zeros((len(points), 3))
    t[:, 2] = z
    for _ in range(iterations):
        t[:, :2] = ((target_center - K[:2, 2]) / np.diag(K)[:2])[None] * t[:, 2:3]
        p = points + t[:, None]
        p[..., 2] = np.maximum(p[..., 2], 0.05)
        uv = project(p, K)
        size = np.sqrt(np.maximum(uv[..., 0].max(1) - uv[..., 0].min(1), 1e-3)
                       * np.maximum(uv[..., 1].max(1) - uv[..., 1].min(1), 1e-3))
        t[:, 2] = np.maximum(t[:, 2] * size / target_size, 0.2)
        center = 0.5 * (uv.min(1) + uv.max(1))
        # Shift so the projected box centre lands on the target centre at the new depth.
        t[:, :2] += (target_center - center) / np.diag(K)[:2] * t[:, 2:3]
    return t


@dataclass
class SilhouetteTarget:
    """What the silhouette terms compare against, in one render box: the object's mask ``target`` (H, W),
    the other instances' pixels ``ignore`` (H, W) and the distance transform of the target ``distance``."""

    box: RenderBox
    target: torch.Tensor
    ignore: torch.Tensor
    distance: torch.Tensor

    @classmethod
    def from_masks(cls, obj_mask: np.ndarray, person_mask: np.ndarray, box: RenderBox) -> SilhouetteTarget:
        target = box.crop(obj_mask)
        ignore = box.crop(person_mask) * (target <= 0.5)
        return cls(box, torch.from_numpy(target), torch.from_numpy(ignore),
                   torch.from_numpy(mask_distance_transform(target)))

    def loss(self, silhouette: torch.Tensor, edge_weight: float) -> torch.Tensor:
        """Occlusion-aware squared error (mean over the box) + edge_weight × distance-transform term."""
        return (occlusion_aware_loss(silhouette, self.target, self.ignore)
                + edge_weight * edge_loss(silhouette, self.distance, self.ignore))


@dataclass
class InitConfig:
    """Hypotheses and iteration counts of the initialisation (defaults sized for a 2-core CPU)."""

    hypotheses: int = 1024
    refine: int = 16
    steps: int = 30
    resolution: int = 64
    sigma: float = 0.8
    lr_rotation: float = 0.05
    lr_translation: float = 0.01
    edge_weight: float = 0.02
    batch: int = 32


@dataclass
class InitResult:
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)
    loss: float


def _posed(centered: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    return centered[None] @ R.transpose(1, 2) + t[:, None]


def initialise_object(centered: np.ndarray, faces: np.ndarray, K: np.ndarray, target: SilhouetteTarget,
                      bbox: tuple[float, float, float, float], rng: np.random.Generator,
                      config: InitConfig | None = None, cull_backfaces: bool = False) -> InitResult:
    """Best (rotation, translation) of the template ``centered`` (V, 3), its vertex mean at the origin.

    ``config.hypotheses`` rotations are drawn uniformly on SO(3) from ``rng``, each placed by
    :func:`box_matched_translation` and scored by the silhouette loss; the ``config.refine`` best are
    refined together for ``config.steps`` Adam steps on rotation and translation; the lowest loss wins.
    """
    config = config or InitConfig()
    rotations = random_rotations(config.hypotheses, rng)

    def render(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return render_silhouette(_posed(V, R, t), faces, K, target.box, config.sigma,
                                 cull_backfaces=cull_backfaces)

    trans = box_matched_translation(np.einsum("nij,vj->nvi", rotations, centered), K, bbox)
    V = torch.as_tensor(centered, dtype=torch.float32)
    R_all = torch.as_tensor(rotations, dtype=torch.float32)
    t_all = torch.as_tensor(trans, dtype=torch.float32)
    scores = []
    with torch.no_grad():
        for start in range(0, config.hypotheses, config.batch):
            R, t = R_all[start:start + config.batch], t_all[start:start + config.batch]
            sil = render(R, t)
            scores.append(target.loss(sil, config.edge_weight))
    best = torch.argsort(torch.cat(scores))[: max(1, min(config.refine, config.hypotheses))]
    R0, t = R_all[best], t_all[best].clone().requires_grad_(True)
    delta = torch.zeros(len(best), 3, requires_grad=True)
    opt = torch.optim.Adam([{"params": [delta], "lr": config.lr_rotation},
                            {"params": [t], "lr": config.lr_translation}])
    losses = None
    for _ in range(config.steps):
        R = R0 @ roma.rotvec_to_rotmat(delta)
        sil = render(R, t)
        losses = target.loss(sil, config.edge_weight)
        opt.zero_grad()
        losses.sum().backward()
        opt.step()
    with torch.no_grad():
        R = R0 @ roma.rotvec_to_rotmat(delta)
        sil = render(R, t)
        losses = target.loss(sil, config.edge_weight)
        k = int(torch.argmin(losses))
    return InitResult(rotation=roma.special_procrustes(R[k].double()).numpy(),
                      translation=t[k].detach().double().numpy(), loss=float(losses[k]))
