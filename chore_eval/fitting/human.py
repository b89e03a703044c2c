"""The human stage (``docs/fitter.md#the-human-stage``): the body model fitted to the predicted human
UDF and parts, the 2D keypoints, the body-centre depth and the FrankMocap pose, in three phases.

- H1: Adam(trans, betas[:2]) at lr 0.02;
- H2: a new Adam(trans, global orientation, body pose, betas[:2], betas[2:]) at lr 0.006;
- H3: H2's Adam continued, plus the keypoint term, with an early stop.

Terms: ``900·mean min(f_h, 0.1)`` and ``0.0025·6890·mean CE`` at a vertex subset (all vertices in the
release, 1 500 stratified per part in ``fast``), ``900·(MidHip z − z_target)²``,
``25·Σ(θ_body − θ⁰)²``, in H3 ``0.09·j2d``, and an optional user pose prior. Hands stay flat and are not
optimised (as in the release, whose hand prior is therefore a no-op). All in the fit frame.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from chore_eval.body.model import BodyModel
from chore_eval.body.skeleton import body_center as joints_body_center
from chore_eval.fitting.energy import (
    clamped_udf,
    depth_term,
    gaussian_pose_prior,
    keypoint_term,
    part_term,
    pose_init_term,
)
from chore_eval.fitting.fields import ALL_HEADS, FieldQuery
from chore_eval.fitting.fit_config import FitConfig
from chore_eval.fitting.fit_frame import FitCamera, project_uv
from chore_eval.fitting.optim import EarlyStop, PhaseResult, adam, early_stop_rule, release_decay, run_phase
from chore_eval.fitting.start import HumanInit
from chore_eval.geometry.sampling import face_areas


@dataclass
class HumanFit:
    """The fitted body (fit frame, metres).

    ``pose`` (P,) in the model's layout, ``betas`` (L,), ``trans`` (3,) — the parameters written out
    (with ``drop_lower_betas`` betas[2:] are FrankMocap's again); ``vertices`` (V, 3) and ``joints``
    (J, 3) posed from exactly those; ``body_center`` (3,) their mid-hip; ``height_ratio`` the y-extent
    after / before the stage, measured on the optimised parameters (CHORE's object scale init);
    ``phases`` H1–H3; ``body_points`` the vertices queried per step.
    """

    pose: np.ndarray
    betas: np.ndarray
    trans: np.ndarray
    vertices: np.ndarray
    joints: np.ndarray
    body_center: np.ndarray
    height_ratio: float
    phases: dict[str, PhaseResult] = field(default_factory=dict)
    body_points: int = 0

    @property
    def steps(self) -> int:
        return sum(p.steps for p in self.phases.values())

    @property
    def early_stop(self) -> bool:
        return any(p.early_stop for p in self.phases.values())


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) a third of the area of the faces around each vertex (square metres)."""
    areas = np.zeros(len(vertices))
    np.add.at(areas, np.asarray(faces).reshape(-1), np.repeat(face_areas(vertices, faces) / 3.0, 3))
    return areas


def stratified_vertices(part_labels: np.ndarray, areas: np.ndarray, count: int | None, min_per_part: int,
                        rng: np.random.Generator) -> np.ndarray:
    """Sorted vertex ids of a subset of ``count`` vertices (all when None or ≥ V): every part gets
    ``min_per_part`` (or all it has), the rest is drawn by vertex area without replacement."""
    labels = np.asarray(part_labels)
    n = len(labels)
    if count is None or count >= n:
        return np.arange(n)
    weights = np.maximum(np.asarray(areas, dtype=np.float64), 1e-12)
    chosen = np.zeros(n, dtype=bool)
    for part in np.unique(labels):
        ids = np.flatnonzero(labels == part)
        take = min(min_per_part, len(ids))
        chosen[rng.choice(ids, size=take, replace=False, p=weights[ids] / weights[ids].sum())] = True
    rest = np.flatnonzero(~chosen)
    extra = count - int(chosen.sum())
    if extra > 0:
        chosen[rng.choice(rest, size=extra, replace=False, p=weights[rest] / weights[rest].sum())] = True
    return np.flatnonzero(chosen)


def _early_stop(config: FitConfig) -> EarlyStop:
    """H3's rule (H1 and H2 never stop early in the release)."""
    h = config.human
    return early_stop_rule(h.early_stop, release_tol=h.release_tol, release_start=h.release_start,
                           plateau_tol=h.plateau_tol, plateau_patience=h.plateau_patience,
                           plateau_min_steps=math.ceil(h.plateau_min_fraction * h.kpt_steps))


def _height(vertices: torch.Tensor) -> float:
    y = vertices[..., 1]
    return float(y.max() - y.min())


class _BodyParams:
    """The body parameters of the human stage (float32, batch 1) from ``init``: ``trans`` (1, 3), the
    global orientation (1, 3), the body pose (1, 63) and the hands (1, P − 66, never optimised), betas[:2]
    and betas[2:]; ``pose0`` (1, P) the FrankMocap pose of the ``pinit`` term, ``betas0`` (1, L) the
    start's betas."""

    def __init__(self, init: HumanInit) -> None:
        dtype = torch.float32
        pose = torch.as_tensor(init.pose, dtype=dtype)[None]
        self.betas0 = torch.as_tensor(init.betas, dtype=dtype)[None]
        self.trans = torch.as_tensor(init.trans, dtype=dtype).reshape(1, 3).clone().requires_grad_(True)
        self.global_pose = pose[:, :3].clone().requires_grad_(True)
        self.body_pose = pose[:, 3:66].clone().requires_grad_(True)
        self.hands = pose[:, 66:].clone()
        self.top_betas = self.betas0[:, :2].clone().requires_grad_(True)
        self.other_betas = self.betas0[:, 2:].clone().requires_grad_(True)
        self.pose0 = torch.as_tensor(init.pose0, dtype=dtype)[None]

    def full_pose(self) -> torch.Tensor:
        return torch.cat([self.global_pose, self.body_pose, self.hands], dim=1)

    def full_betas(self) -> torch.Tensor:
        return torch.cat([self.top_betas, self.other_betas], dim=1)

    def posed(self, model: BodyModel) -> tuple[torch.Tensor, torch.Tensor]:
        """(vertices (V, 3), joints (J, 3)) of ``model`` at the current parameters."""
        out = model(pose=self.full_pose(), betas=self.full_betas(), trans=self.trans)
        return out.vertices.squeeze(0), out.joints.squeeze(0)

    def pose_free(self, free: bool) -> None:
        """Whether the orientation, the body pose and betas[2:] are optimised (not in H1)."""
        for p in (self.global_pose, self.body_pose, self.other_betas):
            p.requires_grad_(free)


@dataclass(frozen=True, eq=False)
class _HumanTerms:
    """The human stage's per-step terms (``run_phase``'s ``terms(k)`` through :meth:`phase`): the vertex
    ``subset`` (M,) queried with ``heads`` and its part ``labels`` (M,); ``keypoints`` (25, 3) or None;
    ``prior`` (mean, factor) or None; ``z_target`` the MidHip depth (fit frame, metres)."""

    fields: FieldQuery
    camera: FitCamera
    model: BodyModel
    config: FitConfig
    params: _BodyParams
    subset: torch.Tensor
    labels: torch.Tensor
    heads: tuple[str, ...]
    keypoints: torch.Tensor | None
    prior: tuple[torch.Tensor, ...] | None
    z_target: float

    def phase(self, name: str) -> Callable[[int], dict[str, torch.Tensor]]:
        """``terms(k)`` of phase ``name`` (H3 adds the keypoint term)."""
        return functools.partial(self.terms, name)

    def terms(self, phase: str, _k: int) -> dict[str, torch.Tensor]:
        """The weighted terms at the current parameters."""
        w, h, body_pose = self.config.weights, self.config.human, self.params.body_pose
        vertices, joints = self.params.posed(self.model)
        f = self.fields(vertices[self.subset], self.heads)
        kp = self.model.body25(vertices, joints)
        out = {
            "df_h": w.df_h * clamped_udf(f.udf_human, h.udf_clamp),
            "part": w.part * part_term(f.part_logits, self.labels, h.part_reference_vertices),
            "smplz": w.smplz * depth_term(kp[8, 2], self.z_target),
            "pinit": w.pinit * pose_init_term(body_pose, self.params.pose0),
        }
        if self.prior is not None:
            out["pose"] = w.pose_prior * gaussian_pose_prior(body_pose, *self.prior)
        if phase == "H3" and self.keypoints is not None:
            uv = project_uv(self.camera, kp)
            out["j2d"] = w.j2d * keypoint_term(uv, self.keypoints, self.camera.crop_side, h.kp_min_conf,
                                               h.j2d_reference)
        return out


def _decay(config: FitConfig, phase: str) -> Callable[[int], float] | None:
    """The release's uniform decay of ``phase`` when ``quirks.uniform_decay_human`` is on."""
    return release_decay(phase) if config.quirks.uniform_decay_human else None


def _run_phases(params: _BodyParams, terms: _HumanTerms, config: FitConfig) -> dict[str, PhaseResult]:
    """H1, H2 and H3 (see the module docstring)."""
    h, acc = config.human, config.quirks.accumulate_grad_human
    params.pose_free(False)
    optimizer = adam([params.top_betas, params.trans], h.lr_global)
    phases = {"H1": run_phase("H1", optimizer, h.global_steps, terms.phase("H1"), accumulate=acc,
                              decay=_decay(config, "H1"))}
    params.pose_free(True)
    optimizer = adam([params.trans, params.global_pose, params.body_pose, params.top_betas,
                      params.other_betas], h.lr_pose)
    phases["H2"] = run_phase("H2", optimizer, h.pose_steps, terms.phase("H2"), accumulate=acc,
                             decay=_decay(config, "H2"))
    phases["H3"] = run_phase("H3", optimizer, h.kpt_steps, terms.phase("H3"), accumulate=acc,
                             decay=_decay(config, "H3"), early_stop=_early_stop(config))
    return phases


def fit_human(fields: FieldQuery, camera: FitCamera, model, init: HumanInit, openpose: np.ndarray | None,
              config: FitConfig, rng: np.random.Generator, z_target: float,
              pose_prior: tuple[np.ndarray, np.ndarray] | None = None) -> HumanFit:
    """Fit the body model ``model`` from ``init`` (see the module docstring).

    ``openpose`` (25, 3) real-image keypoints (None: no keypoint term); ``z_target`` the MidHip depth of
    the ``smplz`` term (z0, or the predicted depth for the direct variant); ``pose_prior`` (mean (63,),
    factor (63, 63)) a user-supplied Gaussian. ``rng`` draws the vertex subset.
    """
    h, q, dtype = config.human, config.quirks, torch.float32
    params = _BodyParams(init)
    labels_all = np.asarray(model.part_labels)
    subset = stratified_vertices(labels_all, vertex_areas(model.template, model.faces), h.body_points,
                                 h.min_points_per_part, rng)
    terms = _HumanTerms(
        fields=fields, camera=camera, model=model, config=config, params=params,
        subset=torch.as_tensor(subset), labels=torch.as_tensor(labels_all[subset], dtype=torch.long),
        heads=ALL_HEADS if q.all_heads else ("udf", "parts"),
        keypoints=None if openpose is None else torch.as_tensor(np.asarray(openpose), dtype=dtype),
        prior=None if pose_prior is None else tuple(torch.as_tensor(a, dtype=dtype) for a in pose_prior),
        z_target=z_target)

    with torch.no_grad():
        height0 = _height(params.posed(model)[0])
    phases = _run_phases(params, terms, config)

    with torch.no_grad():
        height_ratio = _height(params.posed(model)[0]) / height0
        if q.drop_lower_betas:
            params.other_betas.copy_(params.betas0[:, 2:])
        vertices, joints = params.posed(model)
    joints_np = joints.detach().numpy().astype(np.float64)
    return HumanFit(pose=params.full_pose()[0].detach().numpy().astype(np.float64),
                    betas=params.full_betas()[0].detach().numpy().astype(np.float64),
                    trans=params.trans[0].detach().numpy().astype(np.float64),
                    vertices=vertices.detach().numpy().astype(np.float64), joints=joints_np,
                    body_center=np.asarray(joints_body_center(joints_np)), height_ratio=height_ratio,
                    phases=phases, body_points=len(subset))
