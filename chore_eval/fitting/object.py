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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import roma
import torch

from chore_eval.fitting.camera import FitCamera
from chore_eval.fitting.config import FitConfig, ObjectSchedule
from chore_eval.fitting.fields import FieldQuery
from chore_eval.fitting.human import HumanFit
from chore_eval.fitting.init import FitTemplate, ObjectInit
from chore_eval.fitting.losses import (
    clamped_udf,
    collision_loss,
    contact_term,
    object_center_term,
    scale_prior,
    translation_anchor,
)
from chore_eval.fitting.optim import EarlyStop, PhaseResult, early_stop_rule, release_decay, run_phase
from chore_eval.fitting.rescue import OverlapRescue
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
    rescue did (:func:`chore_eval.fitting.chore.fit_object_rescued`; None from :func:`fit_object`).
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


def fit_object(fields: FieldQuery, camera: FitCamera, human: HumanFit, body_faces: np.ndarray,
               body_parts: np.ndarray, template: FitTemplate, init: ObjectInit, obj_mask: np.ndarray | None,
               person_mask: np.ndarray | None, config: FitConfig, rng: np.random.Generator) -> ObjectFit:
    """Fit the object of one view with the body ``human`` fixed (see the module docstring).

    ``body_faces`` (F, 3) and ``body_parts`` (V,) 0..13 belong to ``human.vertices``; ``init`` is the
    start (R, t, s and the template samples P; with several ``candidates`` the one with the lowest
    ``object + mask`` loss at the start is kept); ``obj_mask`` (visible object) and ``person_mask`` are
    (H, W) in the pixels ``camera.K_eff`` projects to (None: no silhouette phase); ``rng`` the view's
    seeded generator (the SVD noise when ``quirks.svd_noise`` > 0). Same inputs and rng state, same fit.
    """
    sched, w, quirks, abl = config.obj, config.weights, config.quirks, config.ablation
    generator = torch.Generator().manual_seed(int(rng.integers(2**62)))
    P = torch.as_tensor(np.asarray(init.samples), dtype=torch.float32)
    T = torch.as_tensor(np.asarray(template.vertices), dtype=torch.float32)
    body = fixed_body(fields, human.vertices, body_faces, body_parts, sched.contact_threshold)
    target, resolution, why = _silhouette_target(template, obj_mask, person_mask, config)
    skipped = {} if why is None else {"O2": why}
    cull = template.closed and not camera.orthographic

    def posed_samples(pose: ObjectPose, R: torch.Tensor, heads: tuple[str, ...]):
        O = pose.posed(P, R)
        return O, fields(O, heads=heads)

    def udf_terms(pose: ObjectPose, O: torch.Tensor, out) -> dict[str, torch.Tensor]:
        terms = {"object": w.object * clamped_udf(out.udf_object, sched.udf_clamp),
                 "scale": w.scale * scale_prior(pose.s)}
        if abl.ocent:
            terms["ocent"] = w.ocent * object_center_term(pose.s * pose.t, out.object_offset, body.center)
        return terms

    def silhouette(pose: ObjectPose, R: torch.Tensor) -> torch.Tensor:
        verts = pose.posed(T, R)
        if camera.orthographic:  # weak perspective: u = f·x/z0 + c, i.e. the mesh rendered flat at z0
            verts = torch.cat([verts[:, :2], torch.full_like(verts[:, 2:], camera.z0)], dim=1)
        sil = render_silhouette(verts, template.faces, camera.K_eff, target.box, sched.sil_sigma,
                                cull_backfaces=cull)
        return w.mask_at(resolution) * target.loss(sil)

    R_init = np.asarray(init.R, dtype=np.float64)
    candidates = np.asarray(init.candidates, dtype=np.float64).reshape(-1, 3, 3)
    if len(candidates) > 1:  # field-best4: the lowest object + mask loss at the start
        scores = []
        with torch.no_grad():
            for R_c in candidates:
                start = ObjectPose(R_c, init.t, init.s)
                R = start.rotation()
                O, out = posed_samples(start, R, ("udf",))
                score = w.object * clamped_udf(out.udf_object, sched.udf_clamp)
                scores.append(float(score + (silhouette(start, R) if target is not None else 0.0)))
        R_init = candidates[int(np.argmin(scores))]
    pose = ObjectPose(R_init, init.t, init.s, quirks.rotation_param, quirks.svd_noise, generator)
    last_good = [pose.state()]

    def guarded(make_terms) -> dict[str, torch.Tensor]:
        """The phase's terms, or an empty dict (which ends the phase, back at the last finite pose) at
        the first non-finite parameter or term."""
        terms = make_terms() if pose.finite() else None
        if terms is None or not all(bool(torch.isfinite(v)) for v in terms.values()):
            pose.restore(last_good[0])
            skipped.setdefault("nonfinite", "a non-finite loss or parameter ended a phase early")
            return {}
        last_good[0] = pose.state()
        return terms

    def o1_terms(k: int) -> dict[str, torch.Tensor]:
        def make():
            O, out = posed_samples(pose, pose.rotation(), UDF_HEADS)
            return udf_terms(pose, O, out)
        return guarded(make)

    anchor: list[torch.Tensor] = []

    on_mask = mask_centroid_and_side(obj_mask) if w.mask_anchor > 0 and obj_mask is not None else None

    def mask_anchor_terms(terms: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``terms`` plus the opt-in anchor of the object's projected centre s·t on its mask's centroid."""
        if on_mask is None:
            return terms
        centre = pose.s * pose.t
        if camera.orthographic:
            centre = torch.cat([centre[:2], torch.full_like(centre[2:], camera.z0)])
        return {**terms, "mask_anchor": w.mask_anchor * mask_anchor_loss(centre, camera.K_eff, *on_mask)}

    def o2_terms(k: int) -> dict[str, torch.Tensor]:
        return guarded(lambda: mask_anchor_terms({"mask": silhouette(pose, pose.rotation()),
                                                  "scale": w.scale * scale_prior(pose.s),
                                                  "trans": w.trans * translation_anchor(pose.t, anchor[0])}))

    contacts: dict[str, Any] = {"body_contacts_fixed": int(body.contact.sum()), "steps_with_term": 0}

    rotated: list[torch.Tensor] = []  # R·P, constant through O3 when R has no noise to redraw

    def o3_terms(k: int) -> dict[str, torch.Tensor]:
        def make():
            if rotated and pose.noise == 0:
                O = pose.s * (rotated[0] + pose.t)  # = pose.posed(P, R), R unchanged
                out = fields(O, heads=CONTACT_HEADS)
            else:
                with torch.no_grad():  # R is frozen in O3 (the release still redraws its SVD noise)
                    R = pose.rotation()
                    rotated[:] = [P @ R.T]
                O, out = posed_samples(pose, R, CONTACT_HEADS)
            terms = udf_terms(pose, O, out)
            if abl.contact:
                value, info = contact_term(body.vertices, body.labels, body.contact, O,
                                           out.part_logits.detach().argmax(dim=1),
                                           (out.udf_human < sched.contact_threshold).detach(),
                                           sched.contact_threshold if quirks.contact_hinge else 0.0)
                contacts.update(info.as_dict())
                if value is not None:
                    contacts["steps_with_term"] += 1
                    terms["contact"] = w.contact * value
            terms["collide"] = w.collide * collision_loss(O, body.query)
            return mask_anchor_terms(terms)
        return guarded(make)

    def decay(phase: str):
        return release_decay(phase) if quirks.uniform_decay_object else None

    acc = quirks.accumulate_grad_object
    phases = {"O1": run_phase("O1", torch.optim.Adam([pose.t, pose.rot, pose.s], lr=sched.lr),
                              sched.udf_steps, o1_terms, accumulate=acc, decay=decay("O1"))}
    if on_mask is not None and target is not None:
        _recentre_off_mask(pose, template, camera, target, on_mask[0])
    if target is not None:
        anchor.append(pose.t.detach().clone())
        phases["O2"] = run_phase("O2", torch.optim.Adam([pose.rot, pose.s, pose.t], lr=sched.lr),
                                 sched.sil_steps, o2_terms, accumulate=acc, decay=decay("O2"))
    else:
        phases["O2"] = PhaseResult("O2")
    phases["O3"] = run_phase("O3", torch.optim.Adam([pose.t, pose.s], lr=sched.lr_contact),
                             sched.contact_steps, o3_terms, accumulate=acc, decay=decay("O3"),
                             early_stop=_early_stop(sched))
    if not abl.contact:
        contacts["switched_off"] = True
    R, t, s = pose.result()
    vertices = s * (np.asarray(template.vertices, dtype=np.float64) @ R.T + t)
    return ObjectFit(R=R, t=t, s=s, vertices=vertices, R_init=R_init, phases=phases, contacts=contacts,
                     skipped=skipped)
