"""CHORE's object stage (``docs/fitter.md#the-object-stage``): the template's rotation R, translation t and
scale s fitted to the predicted object UDF, the object-centre field, the occlusion-aware silhouette and
the contacts with the fitted body, which is held fixed.

Posed object: v' = s·(R·v + t) on the template centred on its vertex mean (the release's convention: the
scale acts about the camera centre, and the posed centre is s·t). Three phases, each with a new Adam:

- O1 (t, R, s; lr 0.006): 900·mean min(f_o(O), 0.8) + 100·(s − 1)² + 225·ocent at the posed samples
  O = s·(R·P + t), ocent = ‖s·t − (ĉ_h + mean offset(O))‖² (ĉ_h the body's centre estimate).
- O2 (R, s, t; lr 0.006): the occlusion-aware silhouette of the posed template (9e-6 for a pixel sum in
  a 256² box, rescaled to the render resolution) + 100·(s − 1)² + 100·mean (t − t_O2start)². These
  *replace* O1's terms (the paper says "adds"; the code replaces). Skipped without a usable object mask
  (fewer than ``MIN_MASK_PIXELS`` visible pixels) or with ``ablation.silhouette`` off.
- O3 (t, s; R frozen; lr 0.002): O1's terms + 900·contact (part-grouped, with the release's fallbacks;
  off for ablation row f) + 9·collision.

The release's quirks are ``FitQuirks`` switches (gradient accumulation, the uniform decay 1/(1 + d),
R as a raw 3×3 projected to SO(3) at every forward pass with the optional 1e-4 noise), applied by
:func:`chore_eval.fitting.optim.run_phase`. The body is fixed, so its centre estimate, its contact set
and its signed-distance BVH are computed once (:func:`fixed_body`): the release's values, without its
per-step re-skinning and re-query of the body. Each phase queries only the heads its terms read.

:func:`fit_object` builds an :class:`ObjectStage` (what stays fixed through O1–O3, and the term builders)
and runs it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import roma
import torch

from chore_eval.fitting.energy import (
    clamped_udf,
    collision_loss,
    contact_term,
    object_center_term,
    scale_prior,
    translation_anchor,
)
from chore_eval.fitting.fields import FieldQuery, PointFields
from chore_eval.fitting.fit_config import FitConfig, FitQuirks, ObjectSchedule
from chore_eval.fitting.fit_frame import FitCamera
from chore_eval.fitting.human import HumanFit
from chore_eval.fitting.optim import EarlyStop, PhaseResult, adam, early_stop_rule, release_decay, run_phase
from chore_eval.fitting.rescue import OverlapRescue
from chore_eval.fitting.start import FitTemplate, ObjectInit
from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.masks import mask_bbox
from chore_eval.render.silhouette import (
    RenderBox,
    mask_anchor_loss,
    mask_centroid_and_side,
    occlusion_aware_loss,
    render_silhouette,
)

#: Fewest visible object pixels for the silhouette phase; with fewer, O2 is skipped.
MIN_MASK_PIXELS = 50
#: Network heads each phase reads (the release evaluates all four on every query).
UDF_HEADS = ("udf", "centers")
CONTACT_HEADS = ("udf", "parts", "centers")


@dataclass
class FixedBody:
    """The fitted body, fixed through the object stage (fit frame, metres).

    ``vertices`` (V, 3); ``labels`` (V,) its own part ids; ``contact`` (V,) bool, predicted object UDF
    below the contact threshold; ``center`` (3,) the mean predicted body centre over all vertices (the
    anchor of the object-centre target); ``query`` the body's BVH for the collision term.
    """

    vertices: torch.Tensor
    labels: np.ndarray
    contact: np.ndarray
    center: torch.Tensor
    query: MeshQuery


def fixed_body(fields: FieldQuery, vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray,
               contact_threshold: float) -> FixedBody:
    """One no-grad query (heads udf, centers) at every vertex of the fitted body gives its centre
    estimate and its contact set; a fixed body makes both constant through O3."""
    V = torch.as_tensor(np.asarray(vertices), dtype=torch.float32)
    labels = np.asarray(labels).reshape(-1)
    if len(labels) != len(V):
        raise ValueError(f"{len(labels)} part labels for {len(V)} body vertices")
    with torch.no_grad():
        out = fields(V, heads=UDF_HEADS)
    return FixedBody(vertices=V, labels=labels, contact=(out.udf_object < contact_threshold).numpy(),
                     center=out.body_center.mean(dim=0), query=MeshQuery(vertices, faces))


@dataclass
class MaskTarget:
    """The silhouette phase's target in one square render box around the visible object mask:
    ``target`` (H, W) 0/1 the object's visible mask, ``ignore`` (H, W) 0/1 the person's mask (pixels the
    person covers and the object does not count nothing)."""

    box: RenderBox
    target: torch.Tensor
    ignore: torch.Tensor

    def loss(self, silhouette: torch.Tensor) -> torch.Tensor:
        """Σ_pixels keep·(render − target)², keep = not person or object (CHORE's ``SilLossROI``); ()."""
        return occlusion_aware_loss(silhouette, self.target, self.ignore, reduction="sum")


def mask_target(obj_mask: np.ndarray, person_mask: np.ndarray | None, resolution: int, expand: float,
                min_pixels: int = MIN_MASK_PIXELS) -> MaskTarget | None:
    """The release's region of interest: a square of side ``expand`` × the longer side of the visible
    object mask's box, both masks cut out and binarised (> 0.5 after area resampling, like detectron2's
    ``crop_and_resize``). None when the object mask has fewer than ``min_pixels`` pixels."""
    obj = np.asarray(obj_mask) > 0.5
    if int(obj.sum()) < min_pixels:
        return None
    box = RenderBox.around(mask_bbox(obj), expand, resolution)
    target = torch.from_numpy((box.crop(obj) > 0.5).astype(np.float32))
    if person_mask is None:
        return MaskTarget(box, target, torch.zeros_like(target))
    person = box.crop(np.asarray(person_mask) > 0.5) > 0.5
    return MaskTarget(box, target, torch.from_numpy(person.astype(np.float32)))


class ObjectPose:
    """R, t, s as optimised tensors (float32).

    ``rotation_param`` "matrix": a raw 3×3 matrix projected to SO(3) at every forward pass (the release;
    with ``svd_noise`` > 0 its U[0, noise) perturbation is added first, drawn from ``generator``);
    "delta": R0·exp([ω]×) with ω (3,) starting at zero. The projection is roma's ``special_procrustes``,
    whose damped backward stays finite at the repeated singular values of an exact rotation.
    """

    def __init__(self, R0: np.ndarray, t0: np.ndarray, s0: float, rotation_param: str = "matrix",
                 svd_noise: float = 0.0, generator: torch.Generator | None = None) -> None:
        if rotation_param not in ("matrix", "delta"):
            raise ValueError(f"rotation_param must be 'matrix' or 'delta', got {rotation_param!r}")
        self.param, self.noise, self.generator = rotation_param, float(svd_noise), generator
        self.R0 = torch.as_tensor(np.asarray(R0), dtype=torch.float32).reshape(3, 3)
        start = self.R0.clone() if rotation_param == "matrix" else torch.zeros(3)
        self.rot = start.requires_grad_(True)
        self.t = torch.as_tensor(np.asarray(t0), dtype=torch.float32).reshape(3).clone().requires_grad_(True)
        self.s = torch.tensor(float(s0)).requires_grad_(True)

    def rotation(self, noise: bool = True) -> torch.Tensor:
        """(3, 3) current rotation, differentiable in the rotation parameter."""
        if self.param == "delta":
            return self.R0 @ roma.rotvec_to_rotmat(self.rot)
        M = self.rot
        if noise and self.noise > 0:
            M = M + self.noise * torch.rand(3, 3, generator=self.generator)
        return roma.special_procrustes(M)

    def posed(self, points: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
        """s·(R·p + t) for (N, 3) template-frame points."""
        return self.s * (points @ R.T + self.t)

    def finite(self) -> bool:
        return all(bool(torch.isfinite(p).all()) for p in (self.rot, self.t, self.s))

    def state(self) -> tuple[torch.Tensor, ...]:
        return tuple(p.detach().clone() for p in (self.rot, self.t, self.s))

    def restore(self, state: tuple[torch.Tensor, ...]) -> None:
        with torch.no_grad():
            for p, v in zip((self.rot, self.t, self.s), state, strict=True):
                p.copy_(v)

    def result(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(R (3, 3), t (3,), s) in float64, R without the noise."""
        with torch.no_grad():
            R = self.rotation(noise=False).double().numpy()
        return R, self.t.detach().double().numpy(), float(self.s.detach())


@dataclass
class ObjectFit:
    """The fitted object (fit frame, metres), posed as s·(R·v + t) on ``FitTemplate.vertices``.

    ``R`` (3, 3) in SO(3) (column convention), ``t`` (3,), ``s``; ``vertices`` (V, 3) the posed template;
    ``R_init`` the rotation actually started from (one of ``ObjectInit.candidates``); ``phases`` O1–O3
    (a skipped phase has 0 steps); ``contacts`` counts for ``chore.json`` (the fixed body's contact
    vertices, the last O3 step's object contact points, part pairs, which fallback was used, steps with
    the term present); ``skipped`` why a phase did not run or ended early; ``rescue`` what the overlap
    rescue did (:func:`chore_eval.fitting.view.fit_object_rescued`; None from :func:`fit_object`).
    """

    R: np.ndarray
    t: np.ndarray
    s: float
    vertices: np.ndarray
    R_init: np.ndarray | None = None
    phases: dict[str, PhaseResult] = field(default_factory=dict)
    contacts: dict[str, Any] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    rescue: OverlapRescue | None = None


def _early_stop(schedule: ObjectSchedule) -> EarlyStop:
    """O3's rule (O1 and O2 never stop early in the release)."""
    return early_stop_rule(schedule.early_stop, release_tol=schedule.release_tol,
                           plateau_tol=schedule.plateau_tol, plateau_patience=schedule.plateau_patience,
                           plateau_min_steps=int(schedule.plateau_min_fraction * schedule.contact_steps))


def _decay(quirks: FitQuirks, phase: str) -> Callable[[int], float] | None:
    """The release's uniform decay of ``phase`` when ``quirks.uniform_decay_object`` is on."""
    return release_decay(phase) if quirks.uniform_decay_object else None


def _silhouette_target(template: FitTemplate, obj_mask: np.ndarray | None, person_mask: np.ndarray | None,
                       config: FitConfig) -> tuple[MaskTarget | None, int, str | None]:
    """O2's target, its render resolution, and why O2 is skipped (None when it runs)."""
    resolution = config.obj.silhouette_resolution(len(template.faces), template.closed)
    if not config.ablation.silhouette:
        return None, resolution, "silhouette switched off"
    if obj_mask is None:
        return None, resolution, "no object mask"
    target = mask_target(obj_mask, person_mask, resolution, config.obj.sil_expand)
    if target is None:
        return None, resolution, f"visible object mask under {MIN_MASK_PIXELS} pixels"
    return target, resolution, None


def _recentre_off_mask(pose: ObjectPose, template: FitTemplate, camera: FitCamera, target: MaskTarget,
                       centroid: np.ndarray) -> None:
    """With the mask anchor on: an object whose silhouette does not touch its mask after O1 (the
    silhouette has nothing to pull with) is moved, at its depth, so that its centre projects onto the
    mask's ``centroid`` (pixels of ``camera.K_eff``)."""
    with torch.no_grad():
        R = pose.rotation(noise=False)
        verts = pose.posed(torch.as_tensor(np.asarray(template.vertices), dtype=torch.float32), R)
        if camera.orthographic:
            verts = torch.cat([verts[:, :2], torch.full_like(verts[:, 2:], camera.z0)], dim=1)
        sil = render_silhouette(verts, template.faces, camera.K_eff, target.box, 0.5)
        if bool(((sil > 0.5) & (target.target > 0.5)).any()):
            return
        centre = (pose.s * pose.t).double().numpy()
        depth = camera.z0 if camera.orthographic else centre[2]
        K = np.asarray(camera.K_eff, dtype=np.float64)
        centre[:2] = (np.asarray(centroid) - K[:2, 2]) / np.diag(K)[:2] * depth
        pose.t.copy_(torch.as_tensor(centre / float(pose.s), dtype=pose.t.dtype))


@dataclass(frozen=True, eq=False)
class ObjectStage:
    """One view's object stage with everything that stays fixed through O1–O3 (fit frame, metres).

    ``samples`` P (N, 3) and ``vertices`` (V, 3) the template's surface samples and vertices (float32);
    ``body`` the fixed body; ``target`` O2's mask target (None: O2 is skipped), rendered at
    ``resolution``; ``anchor_mask`` (centroid (2,) pixels, side) of the object mask when the mask anchor
    is on (None: off); ``skip_reason`` why O2 is skipped (None: it runs). The term builders take the
    current :class:`ObjectPose`; :meth:`run` fits it.
    """

    fields: FieldQuery
    camera: FitCamera
    template: FitTemplate
    config: FitConfig
    body: FixedBody
    samples: torch.Tensor
    vertices: torch.Tensor
    target: MaskTarget | None
    resolution: int
    anchor_mask: tuple[np.ndarray, float] | None
    skip_reason: str | None = None

    @classmethod
    def build(cls, fields: FieldQuery, camera: FitCamera, human: HumanFit, body_faces: np.ndarray,
              body_parts: np.ndarray, template: FitTemplate, samples: np.ndarray, obj_mask: np.ndarray | None,
              person_mask: np.ndarray | None, config: FitConfig) -> ObjectStage:
        """The stage of :func:`fit_object`'s arguments (``samples`` the start's template samples)."""
        body = fixed_body(fields, human.vertices, body_faces, body_parts, config.obj.contact_threshold)
        target, resolution, why = _silhouette_target(template, obj_mask, person_mask, config)
        on = config.weights.mask_anchor > 0 and obj_mask is not None
        return cls(fields=fields, camera=camera, template=template, config=config, body=body,
                   samples=torch.as_tensor(np.asarray(samples), dtype=torch.float32),
                   vertices=torch.as_tensor(np.asarray(template.vertices), dtype=torch.float32),
                   target=target, resolution=resolution,
                   anchor_mask=mask_centroid_and_side(obj_mask) if on else None, skip_reason=why)

    def posed_samples(self, pose: ObjectPose, R: torch.Tensor, heads: tuple[str, ...]
                      ) -> tuple[torch.Tensor, PointFields]:
        """The posed samples O = s·(R·P + t) (N, 3) and the fields' answer there for ``heads``."""
        O = pose.posed(self.samples, R)
        return O, self.fields(O, heads=heads)

    def udf_terms(self, pose: ObjectPose, O: torch.Tensor, out: PointFields) -> dict[str, torch.Tensor]:
        """O1's weighted terms at the posed samples ``O`` with the fields' answer ``out``."""
        w, schedule = self.config.weights, self.config.obj
        terms = {"object": w.object * clamped_udf(out.udf_object, schedule.udf_clamp),
                 "scale": w.scale * scale_prior(pose.s)}
        if self.config.ablation.ocent:
            centre = object_center_term(pose.s * pose.t, out.object_offset, self.body.center)
            terms["ocent"] = w.ocent * centre
        return terms

    def silhouette(self, pose: ObjectPose, R: torch.Tensor) -> torch.Tensor:
        """The weighted occlusion-aware silhouette term of the template posed with ``R``; ()."""
        camera, target = self.camera, self.target
        verts = pose.posed(self.vertices, R)
        if camera.orthographic:  # weak perspective: u = f·x/z0 + c, i.e. the mesh rendered flat at z0
            verts = torch.cat([verts[:, :2], torch.full_like(verts[:, 2:], camera.z0)], dim=1)
        cull = self.template.closed and not camera.orthographic
        sigma = self.config.obj.sil_sigma
        sil = render_silhouette(verts, self.template.faces, camera.K_eff, target.box, sigma,
                                cull_backfaces=cull)
        return self.config.weights.mask_at(self.resolution) * target.loss(sil)

    def start_rotation(self, init: ObjectInit) -> np.ndarray:
        """(3, 3) the rotation to start from: ``init.R``, or with several candidates (field-best4) the one
        with the lowest object + mask loss at the start."""
        candidates = np.asarray(init.candidates, dtype=np.float64).reshape(-1, 3, 3)
        if len(candidates) <= 1:
            return np.asarray(init.R, dtype=np.float64)
        scores = []
        with torch.no_grad():
            for R_c in candidates:
                start = ObjectPose(R_c, init.t, init.s)
                R = start.rotation()
                O, out = self.posed_samples(start, R, ("udf",))
                score = self.config.weights.object * clamped_udf(out.udf_object, self.config.obj.udf_clamp)
                scores.append(float(score + (self.silhouette(start, R) if self.target is not None else 0.0)))
        return candidates[int(np.argmin(scores))]

    def with_mask_anchor(self, pose: ObjectPose, terms: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``terms`` plus the opt-in anchor of the object's projected centre s·t on its mask's centroid."""
        if self.anchor_mask is None:
            return terms
        centre = pose.s * pose.t
        if self.camera.orthographic:
            centre = torch.cat([centre[:2], torch.full_like(centre[2:], self.camera.z0)])
        anchor = mask_anchor_loss(centre, self.camera.K_eff, *self.anchor_mask)
        return {**terms, "mask_anchor": self.config.weights.mask_anchor * anchor}

    def contact_terms(self, O: torch.Tensor, out: PointFields, contacts: dict[str, Any]
                      ) -> dict[str, torch.Tensor]:
        """O3's weighted contact (when switched on and present; its counts go to ``contacts``) and
        collision terms at the posed samples ``O``."""
        w, schedule, terms = self.config.weights, self.config.obj, {}
        if self.config.ablation.contact:
            hinge = schedule.contact_threshold if self.config.quirks.contact_hinge else 0.0
            value, info = contact_term(self.body.vertices, self.body.labels, self.body.contact, O,
                                       out.part_logits.detach().argmax(dim=1),
                                       (out.udf_human < schedule.contact_threshold).detach(), hinge)
            contacts.update(info.as_dict())
            if value is not None:
                contacts["steps_with_term"] += 1
                terms["contact"] = w.contact * value
        terms["collide"] = w.collide * collision_loss(O, self.body.query)
        return terms

    def run(self, init: ObjectInit, generator: torch.Generator) -> ObjectFit:
        """O1–O3 from ``init`` (``generator`` the SVD noise); see the module docstring."""
        schedule, quirks = self.config.obj, self.config.quirks
        R_init = self.start_rotation(init)
        pose = ObjectPose(R_init, init.t, init.s, quirks.rotation_param, quirks.svd_noise, generator)
        terms = _PhaseTerms(self, pose, {} if self.skip_reason is None else {"O2": self.skip_reason})
        acc = quirks.accumulate_grad_object
        phases = {"O1": run_phase("O1", adam([pose.t, pose.rot, pose.s], schedule.lr),
                                  schedule.udf_steps, terms.o1, accumulate=acc, decay=_decay(quirks, "O1"))}
        if self.anchor_mask is not None and self.target is not None:
            _recentre_off_mask(pose, self.template, self.camera, self.target, self.anchor_mask[0])
        if self.target is not None:
            terms.anchor = pose.t.detach().clone()
            phases["O2"] = run_phase("O2", adam([pose.rot, pose.s, pose.t], schedule.lr),
                                     schedule.sil_steps, terms.o2, accumulate=acc, decay=_decay(quirks, "O2"))
        else:
            phases["O2"] = PhaseResult("O2")
        phases["O3"] = run_phase("O3", adam([pose.t, pose.s], schedule.lr_contact),
                                 schedule.contact_steps, terms.o3, accumulate=acc, decay=_decay(quirks, "O3"),
                                 early_stop=_early_stop(schedule))
        if not self.config.ablation.contact:
            terms.contacts["switched_off"] = True
        R, t, s = pose.result()
        vertices = s * (np.asarray(self.template.vertices, dtype=np.float64) @ R.T + t)
        return ObjectFit(R=R, t=t, s=s, vertices=vertices, R_init=R_init, phases=phases,
                         contacts=terms.contacts, skipped=terms.skipped)


class _PhaseTerms:
    """The per-step terms of O1–O3 for one :class:`ObjectPose` (``run_phase``'s ``terms(k)``), with the
    state they carry between steps: the last finite pose, O2's translation anchor, O3's rotated
    samples R·P (constant while R has no noise to redraw), the contact counts and why phases ended."""

    def __init__(self, stage: ObjectStage, pose: ObjectPose, skipped: dict[str, str]) -> None:
        self.stage, self.pose, self.skipped = stage, pose, skipped
        self.last_good = pose.state()
        self.anchor: torch.Tensor | None = None
        self.rotated: torch.Tensor | None = None
        self.contacts: dict[str, Any] = {"body_contacts_fixed": int(stage.body.contact.sum()),
                                         "steps_with_term": 0}

    def guarded(self, make_terms: Callable[[], dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        """The phase's terms, or an empty dict (which ends the phase, back at the last finite pose) at
        the first non-finite parameter or term."""
        terms = make_terms() if self.pose.finite() else None
        if terms is None or not all(bool(torch.isfinite(v)) for v in terms.values()):
            self.pose.restore(self.last_good)
            self.skipped.setdefault("nonfinite", "a non-finite loss or parameter ended a phase early")
            return {}
        self.last_good = self.pose.state()
        return terms

    def o1(self, k: int) -> dict[str, torch.Tensor]:
        return self.guarded(self._o1)

    def o2(self, k: int) -> dict[str, torch.Tensor]:
        return self.guarded(self._o2)

    def o3(self, k: int) -> dict[str, torch.Tensor]:
        return self.guarded(self._o3)

    def _o1(self) -> dict[str, torch.Tensor]:
        O, out = self.stage.posed_samples(self.pose, self.pose.rotation(), UDF_HEADS)
        return self.stage.udf_terms(self.pose, O, out)

    def _o2(self) -> dict[str, torch.Tensor]:
        pose, w = self.pose, self.stage.config.weights
        return self.stage.with_mask_anchor(pose, {"mask": self.stage.silhouette(pose, pose.rotation()),
                                                  "scale": w.scale * scale_prior(pose.s),
                                                  "trans": w.trans * translation_anchor(pose.t, self.anchor)})

    def _o3(self) -> dict[str, torch.Tensor]:
        stage, pose = self.stage, self.pose
        if self.rotated is not None and pose.noise == 0:
            O = pose.s * (self.rotated + pose.t)  # = pose.posed(P, R), R unchanged
            out = stage.fields(O, heads=CONTACT_HEADS)
        else:
            with torch.no_grad():  # R is frozen in O3 (the release still redraws its SVD noise)
                R = pose.rotation()
                self.rotated = stage.samples @ R.T
            O, out = stage.posed_samples(pose, R, CONTACT_HEADS)
        terms = {**stage.udf_terms(pose, O, out), **stage.contact_terms(O, out, self.contacts)}
        return stage.with_mask_anchor(pose, terms)


def fit_object(fields: FieldQuery, camera: FitCamera, human: HumanFit, body_faces: np.ndarray,
               body_parts: np.ndarray, template: FitTemplate, init: ObjectInit, obj_mask: np.ndarray | None,
               person_mask: np.ndarray | None, config: FitConfig, rng: np.random.Generator) -> ObjectFit:
    """Fit the object of one view with the body ``human`` fixed (see the module docstring).

    ``body_faces`` (F, 3) and ``body_parts`` (V,) 0..13 belong to ``human.vertices``; ``init`` is the
    start (R, t, s and the template samples P; with several ``candidates`` the one with the lowest
    ``object + mask`` loss at the start is kept); ``obj_mask`` (visible object) and ``person_mask`` are
    (H, W) in the pixels ``camera.K_eff`` projects to (None: no silhouette phase); ``rng`` the view's
    seeded generator (the SVD noise when ``quirks.svd_noise`` > 0). Same inputs and rng state, same fit.
    Builds the :class:`ObjectStage` and runs it.
    """
    generator = torch.Generator().manual_seed(int(rng.integers(2**62)))
    stage = ObjectStage.build(fields, camera, human, body_faces, body_parts, template, init.samples, obj_mask,
                              person_mask, config)
    return stage.run(init, generator)
