"""The CHORE fitter's configuration: loss weights, stage schedules, release quirks, ablation switches.

Every number defaults to CHORE's release (``recon/recon_fit_behave.py``, ``recon_fit_base.py``; the
account is ``docs/fitter.md#energy-terms``) unless its comment says otherwise. Three named profiles
(:func:`fit_profile`):

- ``release``: the release's step counts, vertex counts and quirks (GPU runs, fidelity checks);
- ``fast`` (default): at most about 30 s per view on two CPU cores with the ``tiny`` network;
- ``fast-paper``: ``fast`` cut further for the ``paper`` network (fewer body points and steps).

The weights, clamps, thresholds and learning rates are the release's in all three, except the ``pinit``
weight of the two fast profiles (:data:`FAST_PINIT`). Steps are counted
singly: the release's "outer iterations × 10 inner steps" become ``outer·10`` steps, and
``accumulate_grad_*`` keep its one ``zero_grad`` per 10 steps. All frozen dataclasses, so a
configuration can be hashed, compared and written to ``k<view>.chore.json`` with :meth:`FitConfig.to_dict`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from chore_eval.body.skeleton import NUM_PARTS
from chore_eval.model.inputs import CROP_ANCHORS
from chore_eval.model.variants import DEFAULT_Z0

#: Profiles accepted by :func:`fit_profile`.
PROFILES = ("fast", "fast-paper", "release")
#: Initialisations of the field estimates (``FitConfig.init``).
INIT_MODES = ("rays", "neural")
#: Neural-reconstruction generators (``EstimateSchedule.generator``): the toolkit's
#: (:func:`chore_eval.model.generator.surface_points`) or the release's
#: (:func:`chore_eval.model.generator.release_surface_points`).
GENERATORS = ("toolkit", "release")
#: Early-stop rules (``HumanSchedule.early_stop``, ``ObjectSchedule.early_stop``).
EARLY_STOP_RULES = ("release", "plateau", "none")
ROTATION_INITS = ("field", "identity", "field-best4")
TRANSLATION_INITS = ("field", "body")
ROTATION_PARAMS = ("matrix", "delta")
#: The release's inner steps per outer iteration (one ``zero_grad`` per block when accumulating).
STEPS_PER_ITERATION = 10
#: ``pinit`` weight (distance to the FrankMocap pose) of ``fast`` and ``fast-paper``; the release's is 25.
#: At 25 a FrankMocap pose far from the truth holds the body away from the fields; 8, the one other value
#: measured, fitted the bodies better on train views and oracle fields
#: (reports/chore_fitter/train_views.md). The simulated FrankMocap's error is chore-synth's choice, so
#: real FrankMocap output may want more: ``FitWeights(pinit=25.0)`` or the ``release`` profile.
FAST_PINIT = 8.0
#: The mask-anchor weight of the overlap rescue (``FitWeights.rescue_anchor``): on the release's example
#: photo ``--chore-mask-anchor 1000`` keeps the ball on its mask (IoU 0.92 instead of 0.00;
#: reports/object_overlap/README.md).
RESCUE_MASK_ANCHOR = 1000.0


def _check(value: str, choices: tuple[str, ...], what: str) -> None:
    if value not in choices:
        raise ValueError(f"unknown {what} {value!r}; choose one of {', '.join(choices)}")


@dataclass(frozen=True)
class FitWeights:
    """Loss weights, already squared as CHORE's ``get_loss_weights`` applies them (30² = 900, …).

    ``mask`` is the release's weight for a silhouette summed over a 256² region of interest
    (``mask_reference_resolution``); :meth:`mask_at` rescales it for another resolution so the term
    keeps its size. ``pose_prior`` applies only with a user-supplied prior file; ``beta`` is defined
    but never computed in the release (``nobeta=True``), hence 0.
    """

    df_h: float = 900.0
    part: float = 0.0025
    j2d: float = 0.09
    smplz: float = 900.0
    pinit: float = 25.0
    pose_prior: float = 1e-5
    beta: float = 0.0
    object: float = 900.0
    scale: float = 100.0
    ocent: float = 225.0
    mask: float = 9e-6
    mask_reference_resolution: int = 256
    trans: float = 100.0
    contact: float = 900.0
    collide: float = 9.0
    #: :func:`~chore_eval.render.silhouette.mask_anchor_loss` in O2 and O3 for every fit (0: off, the
    #: release and every profile; ``--chore-mask-anchor``).
    mask_anchor: float = 0.0
    #: The mask-anchor weight of the overlap rescue (:mod:`chore_eval.fitting.rescue`, ``--chore-rescue``;
    #: 0: off; on in the fast profiles, off in ``release``, which has none): an object fit that ends off
    #: its mask is fitted again, O1–O3 from the same start, with ``mask_anchor`` at this weight. Unused
    #: while ``mask_anchor`` > 0.
    rescue_anchor: float = RESCUE_MASK_ANCHOR

    def mask_at(self, resolution: int) -> float:
        """The silhouette weight for a ``resolution``² render: ``mask·(256/resolution)²``."""
        return self.mask * (self.mask_reference_resolution / resolution) ** 2


@dataclass(frozen=True)
class HumanSchedule:
    """The human stage H1 (trans + betas[:2], lr 0.02), H2 (everything but the hands, lr 0.006, new
    Adam) and H3 (H2's Adam continued, plus the 2D keypoint term).

    ``body_points``: body vertices queried per step (None = all, the release; ``fast``: 1 500 drawn
    once per stage, every part at least ``min_points_per_part``, the rest by surface area).
    ``part_reference_vertices``: the part term is ``w·6890·mean CE``, so its weight stays CHORE's
    (which sums over SMPL's 6 890 vertices) whatever the number of vertices queried or the topology.
    ``j2d_reference``: keypoint residuals are measured in pixels of a crop resized to this side (CHORE's
    512² network input). ``early_stop``: ``release`` (``|ΔL|/L < release_tol·L`` on the decayed total,
    checked every step from H3 step ``release_start``), ``plateau`` (every 10 steps, the undecayed mean
    of the last block against the one before; stop when the relative decrease is below ``plateau_tol``
    ``plateau_patience`` times in a row, after ``plateau_min_fraction`` of H3), or ``none``.
    """

    global_steps: int = 10
    pose_steps: int = 10
    kpt_steps: int = 1510
    lr_global: float = 0.02
    lr_pose: float = 0.006
    body_points: int | None = None
    min_points_per_part: int = 60
    udf_clamp: float = 0.1
    kp_min_conf: float = 0.3
    j2d_reference: int = 512
    part_reference_vertices: int = 6890
    early_stop: str = "release"
    release_tol: float = 1e-3
    # The release checks from outer iteration 0.25·150 + 2 on, i.e. from H3's step 380.
    release_start: int = 380
    plateau_tol: float = 1e-3
    plateau_patience: int = 2
    plateau_min_fraction: float = 0.4

    def __post_init__(self) -> None:
        _check(self.early_stop, EARLY_STOP_RULES, "human early-stop rule")
        if min(self.global_steps, self.pose_steps, self.kpt_steps) < 0:
            raise ValueError("human step counts must be non-negative")
        if self.body_points is not None and self.body_points < NUM_PARTS * self.min_points_per_part:
            raise ValueError(
                f"body_points {self.body_points} cannot give each of the {NUM_PARTS} parts "
                f"{self.min_points_per_part} points"
            )

    @property
    def total_steps(self) -> int:
        return self.global_steps + self.pose_steps + self.kpt_steps


@dataclass(frozen=True)
class ObjectSchedule:
    """The object stage O1 (UDF + centre, R/t/s), O2 (silhouette, R/s/t, new Adam) and O3 (UDF, centre,
    contacts and collision on t and s only, lr 0.002).

    ``sil_resolution`` is the render side; ``sil_resolution_large`` (when set) replaces it for templates
    of more than ``large_template_faces`` faces that are not closed (no back-face culling), see
    :meth:`silhouette_resolution`. ``sil_sigma`` is the soft rasteriser's blur in render pixels (the
    release renders hard, with neural_renderer): the blur spills for free into the person pixels the
    occlusion-aware loss ignores, which pulls the object toward an occluder. At 0.5 the drift from an
    exact start is half of 1.0's, the fit is better (``fast``, 128², exact fields and masks of
    ``tests/test_fit_object.make_scene``, 6 categories: rotation error 0.4–2.8° against 1.8–5.7°, mean
    vertex error 0.2–2.8 against 0.6–3.1 cm) and a render costs about half (fewer pixel–triangle
    pairs). ``early_stop`` applies to O3 only (the release never stops O1 or O2 early): ``release``
    is ``|ΔL|/L < release_tol·L`` on the decayed total, every step (the release's ``it > 25`` always
    holds there); ``plateau`` and ``none`` as :class:`HumanSchedule`'s, over O3's steps. ``fast``
    runs all of O3 (``none``): the release's rule is not scale-free and the plateau rule takes O3's
    loss rising as contact pairs change for a plateau (``docs/fitter.md#deviations-from-the-release``).
    """

    udf_steps: int = 200
    sil_steps: int = 500
    contact_steps: int = 1100
    lr: float = 0.006
    lr_contact: float = 0.002
    object_points: int = 3000
    udf_clamp: float = 0.8
    contact_threshold: float = 0.08
    sil_resolution: int = 256
    sil_resolution_large: int | None = None
    large_template_faces: int = 2000
    sil_expand: float = 1.3
    sil_sigma: float = 0.5
    early_stop: str = "release"
    release_tol: float = 1e-4
    plateau_tol: float = 1e-3
    plateau_patience: int = 2
    plateau_min_fraction: float = 0.4

    def __post_init__(self) -> None:
        _check(self.early_stop, EARLY_STOP_RULES, "object early-stop rule")
        if min(self.udf_steps, self.sil_steps, self.contact_steps) < 0:
            raise ValueError("object step counts must be non-negative")
        if self.object_points < 1:
            raise ValueError("object_points must be positive")

    def silhouette_resolution(self, num_faces: int, closed: bool) -> int:
        """Render side for a template with ``num_faces`` faces (closed: back faces can be culled)."""
        if self.sil_resolution_large is not None and num_faces > self.large_template_faces and not closed:
            return self.sil_resolution_large
        return self.sil_resolution


@dataclass(frozen=True)
class FitQuirks:
    """The release's oddities (``docs/fitter.md#release-quirks-as-switches``), each a switch. Defaults are the
    ``fast`` profile's; :meth:`release` gives the release's values (``--chore-release-quirks``).

    - ``accumulate_grad_human`` / ``accumulate_grad_object``: one ``zero_grad`` per 10 steps, so
      gradients accumulate (release: on). ``fast`` turns both off: the accumulated sum acts as a 10-step
      lagged momentum that keeps Adam circling the optimum (measured on oracle fields:
      reports/chore_fitter/train_views.md).
    - ``uniform_decay_human`` / ``uniform_decay_object``: every term multiplied by 1/(1+d) per phase
      (``docs/fitter.md#schedules``); under Adam an implicit learning-rate decay. ``fast`` turns it
      off in the human stage: with 250 instead of 1 530 steps it would cut the distance Adam travels to a
      third (``docs/fitter.md#deviations-from-the-release``).
    - ``drop_lower_betas``: the release optimises betas[2:] and then discards them (``copy_smpl_params``).
    - ``scale_multiplies_init_t``: the release poses the object as s·(R·v + t), so its initial centre is
      s0·(ĥ + ō); off: t0 = (ĥ + ō)/s0, the centre the fields predict.
    - ``origin_at_center``: the release puts the body model's origin (not the mid-hip) at the predicted
      centre; off: the mid-hip goes there.
    - ``rotation_param``: ``matrix`` (a raw 3×3 projected to SO(3) by SVD at every step, the release) or
      ``delta`` (R0·exp(ω)).
    - ``svd_noise``: the release adds U[0, 1e-4) noise before each SVD projection (drawn from the run's
      seeded generator here when > 0).
    - ``all_heads``: evaluate all four decoders on every query, as the release does (same values, about
      2.5× the cost); off: only the heads a term reads.
    - ``crop_anchor``: the FrankMocap body's point the test crop puts at (0, 0, z0)
      (:data:`chore_eval.model.inputs.CROP_ANCHORS`): ``vertex-mean`` (the release) or ``mid-hip``, the
      point the depth-aware training scales by, so the zoom equals the training scale z0 / z_midhip.
    - ``contact_hinge``: the contact term's pairs pull only beyond the contact threshold, by
      (d − threshold)² instead of the release's d² (:func:`chore_eval.fitting.energy.contact_term`).
      A contact point is one the network puts within the threshold of the other surface, so at the
      right pose its distance to the other side's contacts is anywhere up to the threshold; d² pulls
      such pairs together and the object into the body (at the GT-relative pose in 58 of 58 train
      views, ``reports/chore_fitter/diagnose_object.md``). ``fast`` turns it on; the paired measurement
      is in reports/chore_fitter/train_views.md.
    - ``object_pixel_map_back``: the object comes back to the real camera point by point (each posed
      vertex on its own pixel's ray, :func:`chore_eval.fitting.fit_frame.map_points_back`) and its
      similarity pose is refitted to those points (:func:`chore_eval.fitting.view.object_prediction`);
      off (the release): moved by the body's rigid ``t_fix``, exact only at the body centre's depth.
      The fit frame is the one a pixel-aligned network sees, in which an object 0.4–0.5 m in front of
      the body appears 6–8 % small and 3–5 cm off; the fit itself is unchanged. Measured on oracle
      fields and train views: reports/chore_fitter/train_views.md.
    """

    accumulate_grad_human: bool = False
    accumulate_grad_object: bool = False
    uniform_decay_human: bool = False
    uniform_decay_object: bool = True
    drop_lower_betas: bool = False
    scale_multiplies_init_t: bool = False
    origin_at_center: bool = False
    rotation_param: str = "matrix"
    svd_noise: float = 0.0
    all_heads: bool = False
    crop_anchor: str = "mid-hip"
    contact_hinge: bool = True
    object_pixel_map_back: bool = True

    def __post_init__(self) -> None:
        _check(self.rotation_param, ROTATION_PARAMS, "rotation parametrisation")
        _check(self.crop_anchor, CROP_ANCHORS, "test-crop anchor")
        if self.svd_noise < 0:
            raise ValueError("svd_noise must be non-negative")

    @classmethod
    def release(cls) -> FitQuirks:
        """Every quirk as the release has it."""
        return cls(accumulate_grad_human=True, accumulate_grad_object=True, uniform_decay_human=True,
                   uniform_decay_object=True, drop_lower_betas=True, scale_multiplies_init_t=True,
                   origin_at_center=True, rotation_param="matrix", svd_noise=1e-4, all_heads=True,
                   crop_anchor="vertex-mean", contact_hinge=False,
                   object_pixel_map_back=False)


@dataclass(frozen=True)
class FitAblation:
    """The paper's ablation switches (``docs/fitter.md#the-ablation-rows``): row d =
    ``rotation_init="identity"``, row e = ``translation_init="body", ocent=False``, row f =
    ``contact=False``. ``field-best4`` (try the four 180° turns about the template's PCA axes, keep the
    lowest object + mask loss) is an option of this toolkit, not CHORE's."""

    rotation_init: str = "field"
    translation_init: str = "field"
    ocent: bool = True
    contact: bool = True
    silhouette: bool = True

    def __post_init__(self) -> None:
        _check(self.rotation_init, ROTATION_INITS, "rotation initialisation")
        _check(self.translation_init, TRANSLATION_INITS, "translation initialisation")


@dataclass(frozen=True)
class EstimateSchedule:
    """How the field estimates (body centre, object offset, rotation field mean) are taken.

    ``rays``: ``pixels`` mask pixels per target are lifted along the camera rays to ``depths`` depths in
    z0 ± ``depth_half_range`` (direct-perspective: ``direct_depths`` depths in ``direct_range``), the
    best depth per ray kept when its UDF is below ``ray_keep``; those points are projected onto the zero
    level in ``steps`` steps and kept below ``threshold`` (at least the ``min_points`` lowest). A mask
    of fewer than ``min_mask_pixels`` pixels is replaced by the union of both masks.
    ``neural``: the neural reconstruction with ``neural_points`` points per target from
    ``neural_initial`` seeds, ``neural_steps`` steps, by ``generator`` (:data:`GENERATORS`): ``toolkit``
    (:func:`chore_eval.model.generator.surface_points`: the filter after the last step, the fields
    read at exactly ``neural_points`` kept points) or ``release`` (the ``release`` profile;
    :func:`chore_eval.model.generator.release_surface_points`: the filter and the fields read
    before the last step, round 0 discarded, 20 000 seeds per round around the kept start points with
    σ = 2/3 m, the means over every collected point).
    """

    pixels: int = 1500
    depths: int = 11
    depth_half_range: float = 0.5
    direct_depths: int = 24
    direct_range: tuple[float, float] = (1.0, 4.5)
    ray_keep: float = 0.05
    steps: int = 5
    threshold: float = 0.004
    min_points: int = 100
    min_mask_pixels: int = 50
    neural_points: int = 5000
    neural_initial: int = 30000
    neural_steps: int = 10
    generator: str = "toolkit"

    def __post_init__(self) -> None:
        _check(self.generator, GENERATORS, "neural-reconstruction generator")


@dataclass(frozen=True)
class FitConfig:
    """A complete fitter configuration (one per run; written to every ``k<view>.chore.json``).

    Start from a profile (:func:`fit_profile`) and change it with :meth:`replace`. ``name`` has no
    default: the sections' own defaults are the release's weights and schedules (``pinit`` 25, every
    step count) with the toolkit's quirks, which is none of the profiles, so a configuration is never
    named ``fast`` without being it.
    """

    name: str
    weights: FitWeights = field(default_factory=FitWeights)
    human: HumanSchedule = field(default_factory=HumanSchedule)
    obj: ObjectSchedule = field(default_factory=ObjectSchedule)
    quirks: FitQuirks = field(default_factory=FitQuirks)
    ablation: FitAblation = field(default_factory=FitAblation)
    init: str = "rays"
    estimates: EstimateSchedule = field(default_factory=EstimateSchedule)
    z0: float = DEFAULT_Z0
    pose_prior_file: str | None = None

    def __post_init__(self) -> None:
        _check(self.init, INIT_MODES, "initialisation")

    def replace(self, **sections: Any) -> FitConfig:
        """A copy with fields changed; dict values update a section, e.g.
        ``replace(human={"kpt_steps": 100}, ablation={"contact": False}, init="neural")``."""
        updates = {}
        for name, value in sections.items():
            current = getattr(self, name)
            if isinstance(value, dict) and dataclasses.is_dataclass(current):
                value = dataclasses.replace(current, **value)
            updates[name] = value
        return dataclasses.replace(self, **updates)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready nested dict of every field."""
        return dataclasses.asdict(self)


def fit_profile(name: str = "fast") -> FitConfig:
    """The named profile (``docs/fitter.md#profiles``): ``fast`` (default), ``fast-paper`` or
    ``release``."""
    _check(name, PROFILES, "fitter profile")
    if name == "release":
        return FitConfig(name="release", human=HumanSchedule(), obj=ObjectSchedule(),
                         quirks=FitQuirks.release(), init="neural",
                         estimates=EstimateSchedule(generator="release"),
                         weights=FitWeights(rescue_anchor=0.0))
    human = HumanSchedule(kpt_steps=230, body_points=1500, early_stop="plateau")
    obj = ObjectSchedule(udf_steps=100, sil_steps=150, contact_steps=150, object_points=1000,
                         sil_resolution=128, sil_resolution_large=96, early_stop="none")
    if name == "fast-paper":
        human = dataclasses.replace(human, kpt_steps=180, body_points=1000)
        obj = dataclasses.replace(obj, contact_steps=100, sil_resolution_large=None)
    return FitConfig(name=name, weights=FitWeights(pinit=FAST_PINIT), human=human, obj=obj,
                     quirks=FitQuirks(), init="rays")
