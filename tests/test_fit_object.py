"""The object stage: a fit from exact (oracle) fields recovers a perturbed pose; each switch changes only
its own term; the stage queries only the heads it needs, computes the fixed body once, skips the
silhouette without a usable mask and survives non-finite fields."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import trimesh

from chore_eval.fitting import object as object_stage
from chore_eval.fitting.fields import OracleFields
from chore_eval.fitting.fit_config import FitQuirks, fit_profile
from chore_eval.fitting.fit_frame import FitCamera
from chore_eval.fitting.human import HumanFit
from chore_eval.fitting.object import MIN_MASK_PIXELS, fit_object, mask_target
from chore_eval.fitting.start import FitTemplate, ObjectInit
from chore_eval.geometry.camera import kinect_color_intrinsics
from chore_eval.geometry.distances import MeshQuery
from chore_eval.geometry.pca import pca_axes
from chore_eval.geometry.rotations import axis_angle_to_matrix, rotation_angle_deg
from chore_eval.geometry.sampling import sample_surface
from chore_eval.synth.procedural import build_template

K = kinect_color_intrinsics(0.25)
SIZE = (384, 512)  # (H, W) of the 0.25-scale Kinect image


def _label_masks(parts: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """Visible (H, W) masks of each mesh, by casting a ray through every pixel centre."""
    verts = np.concatenate([v for v, _ in parts])
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets, strict=True)])
    owner = np.concatenate([np.full(len(f), i) for i, (_, f) in enumerate(parts)])
    u, v = np.meshgrid(np.arange(SIZE[1]), np.arange(SIZE[0]))
    dirs = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1], np.ones(u.size)], 1)
    _, tri = MeshQuery(verts, faces).cast_rays(np.zeros_like(dirs), dirs)
    label = np.where(tri >= 0, owner[np.maximum(tri, 0)], -1).reshape(SIZE)
    return [label == i for i in range(len(parts))]


@dataclasses.dataclass
class Scene:
    human: HumanFit
    faces: np.ndarray
    parts: np.ndarray
    template: FitTemplate
    R: np.ndarray
    center: np.ndarray
    obj_vertices: np.ndarray
    fields: OracleFields
    camera: FitCamera
    obj_mask: np.ndarray
    person_mask: np.ndarray


def make_scene(category: str = "monitor") -> Scene:
    """A capsule 'body' (head, right-hand side and torso parts) at 2.2 m with the category's template
    touching its right side, 1 cm away, slightly in front of it; exact fields from both meshes."""
    body = trimesh.creation.capsule(height=1.2, radius=0.16, count=[16, 16]).subdivide_to_size(0.07)
    bv = np.asarray(body.vertices)[:, [0, 2, 1]] + [0.0, 0.0, 2.2]  # axis along y
    bf = np.asarray(body.faces)[:, [0, 2, 1]]
    parts = np.where(bv[:, 1] < -0.45, 0, np.where(bv[:, 0] > 0.06, 7, 11))
    tpl = build_template(category)
    centred = tpl.vertices - tpl.vertices.mean(0)
    template = FitTemplate(category, centred, tpl.faces, pca_axes(centred), closed=True)
    R = axis_angle_to_matrix(np.radians([15.0, 30.0, 5.0]))
    center = np.array([0.5, 0.1, 2.05])
    gap = MeshQuery(bv, bf).unsigned_distance(centred @ R.T + center).min()
    center = center - [gap - 0.01, 0.0, 0.0]
    obj = centred @ R.T + center
    person_mask, obj_mask = _label_masks([(bv, bf), (obj, tpl.faces)])
    human = HumanFit(pose=np.zeros(72), betas=np.zeros(10), trans=np.zeros(3), vertices=bv,
                     joints=np.zeros((25, 3)), body_center=bv.mean(0), height_ratio=1.0)
    fields = OracleFields(bv, bf, parts, obj, tpl.faces, bv.mean(0), pca_axes(obj))
    camera = FitCamera(K, K.copy(), np.array([SIZE[1] / 2, SIZE[0] / 2, 300.0]), 300.0, 1.0)
    return Scene(human, bf, parts, template, R, center, obj, fields, camera, obj_mask, person_mask)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return make_scene()


def _init(scene: Scene, R: np.ndarray, center: np.ndarray, s: float, points: int = 400,
          candidates: np.ndarray | None = None) -> ObjectInit:
    rng = np.random.default_rng(5)
    samples = sample_surface(scene.template.vertices, scene.template.faces, points, rng)[0]
    return ObjectInit(R=R, t=center / s, s=s, candidates=R[None] if candidates is None else candidates,
                      samples=samples)


def _perturbed(scene: Scene) -> ObjectInit:
    R0 = scene.R @ axis_angle_to_matrix(np.radians([0.0, 12.0, 6.0]))
    return _init(scene, R0, scene.center + [0.04, -0.03, 0.05], 1.04)


def _config(**obj):
    steps = {"udf_steps": 60, "sil_steps": 60, "contact_steps": 40, "object_points": 400,
             "sil_resolution": 64, **obj}
    return fit_profile("fast").replace(obj=steps)


def _fit(scene: Scene, init: ObjectInit, config, fields=None, obj_mask="scene", seed: int = 0):
    mask = scene.obj_mask if isinstance(obj_mask, str) else obj_mask
    return fit_object(fields or scene.fields, scene.camera, scene.human, scene.faces, scene.parts,
                      scene.template, init, mask, scene.person_mask, config, np.random.default_rng(seed))


def _errors(scene: Scene, fit) -> tuple[float, float, float]:
    """Rotation error (degrees), centre error (m), mean vertex error (m)."""
    return (float(rotation_angle_deg(fit.R, scene.R)), float(np.linalg.norm(fit.s * fit.t - scene.center)),
            float(np.linalg.norm(fit.vertices - scene.obj_vertices, axis=1).mean()))


def test_oracle_object_fit_recovers_a_perturbed_pose(scene: Scene) -> None:
    init = _perturbed(scene)
    posed0 = init.s * (scene.template.vertices @ init.R.T + init.t)
    v2v0 = np.linalg.norm(posed0 - scene.obj_vertices, axis=1).mean()
    assert rotation_angle_deg(init.R, scene.R) > 13 and v2v0 > 0.06
    # The fast profile's stage (fewer steps; 128² silhouette as shipped): the pose gets much closer.
    fit = _fit(scene, init, _config(sil_resolution=128), seed=1)
    rot, centre, v2v = _errors(scene, fit)
    assert rot < 8.0 and centre < 0.04 and v2v < v2v0 / 2 and abs(fit.s - 1.0) < 0.05
    assert [p.steps for p in fit.phases.values()][:2] == [60, 60] and 0 < fit.phases["O3"].steps <= 40
    assert fit.contacts["body_contacts_fixed"] > 0 and fit.contacts["steps_with_term"] > 0
    assert np.allclose(fit.R @ fit.R.T, np.eye(3), atol=1e-6) and np.linalg.det(fit.R) > 0
    assert np.allclose(fit.vertices, fit.s * (scene.template.vertices @ fit.R.T + fit.t))
    # The UDF and centre terms alone (no accumulation) converge onto the exact pose.
    exact = _fit(scene, init, _config(early_stop="none").replace(
        quirks={"accumulate_grad_object": False}, ablation={"silhouette": False, "contact": False}))
    rot, centre, v2v = _errors(scene, exact)
    assert rot < 1.5 and centre < 0.01 and v2v < 0.01


def test_fast_o3_runs_past_where_the_release_rule_stops(scene: Scene) -> None:
    # O3 alone from a start 6 cm off; the same problem with every O3 weight ×30 (the size of the trained
    # network's O3 totals, 5-450) is the same problem to Adam, and a scale-free rule stops at the same step.
    init = _init(scene, scene.R, scene.center + [0.03, 0.0, 0.05], 1.0)
    # (the release's contact term: with the hinge this scene's O3 keeps descending and no rule stops)
    fast = _config(udf_steps=0, sil_steps=0, contact_steps=100).replace(quirks={"contact_hinge": False})
    w = fast.weights
    steps = {}
    for factor in (1, 30):
        weights = {k: getattr(w, k) * factor for k in ("object", "scale", "ocent", "contact", "collide")}
        for rule in ("fast", "release", "plateau"):
            obj = {} if rule == "fast" else {"early_stop": rule}
            steps[rule, factor] = _fit(scene, init, fast.replace(weights=weights, obj=obj)).phases["O3"].steps
    assert steps["fast", 1] == steps["fast", 30] == 100  # fast: all of O3
    assert steps["plateau", 1] == steps["plateau", 30] and 40 <= steps["plateau", 1] < 100
    # The release's rule (|ΔL|/L < 1e-4·L) stops the larger loss sooner.
    assert steps["release", 30] < steps["release", 1] and steps["release", 30] < steps["plateau", 30]


def test_each_switch_changes_only_its_own_term(scene: Scene) -> None:
    init = _perturbed(scene)
    config = _config(udf_steps=10, sil_steps=12, contact_steps=6, early_stop="none")  # O2 spans 2 blocks
    base = _fit(scene, init, config)
    again = _fit(scene, init, config)  # deterministic
    assert np.array_equal(again.R, base.R) and np.array_equal(again.t, base.t) and again.s == base.s
    assert set(base.phases["O1"].first_losses) == {"object", "scale", "ocent"}
    assert set(base.phases["O2"].first_losses) == {"mask", "scale", "trans"}
    assert set(base.phases["O3"].first_losses) == {"object", "scale", "ocent", "contact", "collide"}

    no_ocent = _fit(scene, init, config.replace(ablation={"ocent": False}))
    assert set(no_ocent.phases["O1"].first_losses) == {"object", "scale"}
    assert "ocent" not in no_ocent.phases["O3"].first_losses
    for name in ("object", "scale"):  # same start, same other terms
        assert no_ocent.phases["O1"].first_losses[name] == base.phases["O1"].first_losses[name]

    # Without the contact term O1 and O2 are untouched, and O3 starts from the same pose.
    no_contact = _fit(scene, init, config.replace(ablation={"contact": False}))
    assert no_contact.phases["O2"].losses == base.phases["O2"].losses
    first = dict(base.phases["O3"].first_losses)
    del first["contact"]
    assert no_contact.phases["O3"].first_losses == first
    assert no_contact.contacts["switched_off"] and no_contact.contacts["steps_with_term"] == 0

    no_sil = _fit(scene, init, config.replace(ablation={"silhouette": False}))
    assert no_sil.phases["O2"].steps == 0 and no_sil.skipped["O2"] == "silhouette switched off"
    assert no_sil.phases["O1"].losses == base.phases["O1"].losses
    assert no_sil.phases["O3"].first_losses != base.phases["O3"].first_losses  # O3 starts after O1 now

    # Quirks: the same start (identical first terms of O1), different trajectories.
    q = config.quirks
    for quirks in ({"rotation_param": "delta" if q.rotation_param == "matrix" else "matrix"},
                   {"accumulate_grad_object": not q.accumulate_grad_object},
                   {"uniform_decay_object": not q.uniform_decay_object}, {"svd_noise": 1e-4}):
        other = _fit(scene, init, config.replace(quirks=quirks))
        o1 = other.phases["O1"].first_losses
        # The same values up to float32 rounding (and noise of 1e-4 on R: well under a millimetre).
        tol = 1e-2 if "svd_noise" in quirks else 1e-5
        assert o1 == pytest.approx(base.phases["O1"].first_losses, rel=tol, abs=tol)
        assert not np.array_equal(other.t, base.t), quirks


def test_quirks_reach_the_phase_runner(scene: Scene, monkeypatch) -> None:
    calls = []
    real = object_stage.run_phase

    def spy(name, optimizer, steps, terms, **kw):
        calls.append((name, [p.shape for g in optimizer.param_groups for p in g["params"]],
                      optimizer.param_groups[0]["lr"], kw["accumulate"], kw["decay"], kw.get("early_stop")))
        return real(name, optimizer, steps, terms, **kw)

    monkeypatch.setattr(object_stage, "run_phase", spy)
    init = _perturbed(scene)
    _fit(scene, init, _config(udf_steps=2, sil_steps=2, contact_steps=2).replace(quirks=FitQuirks.release()))
    names = [c[0] for c in calls]
    assert names == ["O1", "O2", "O3"]
    assert [c[2] for c in calls] == [0.006, 0.006, 0.002]
    assert calls[2][1] == [torch.Size([3]), torch.Size([])]  # O3: t and s only, R frozen
    assert all(c[3] for c in calls) and all(c[4] is not None for c in calls)
    assert calls[2][4](0) == pytest.approx(1 / 11.2) and calls[1][4](10) == pytest.approx(1 / 3)
    # The early-stop rule is the schedule's (fast: none), not a quirk: the release's quirks keep it.
    assert calls[2][5] == object_stage._early_stop(_config(contact_steps=2).obj)
    assert calls[2][5].rule == "none"
    calls.clear()
    _fit(scene, init, _config(udf_steps=2, sil_steps=2, contact_steps=2, early_stop="none").replace(
        quirks={"accumulate_grad_object": False, "uniform_decay_object": False}))
    assert not any(c[3] for c in calls) and all(c[4] is None for c in calls)
    assert calls[2][5].rule == "none"


class _Spy:
    """A field query that records the heads and point counts of every call."""

    def __init__(self, inner, nan_after: int | None = None):
        self.inner, self.calls, self.nan_after = inner, [], nan_after

    def __call__(self, points, heads=("udf", "parts", "rotation", "centers")):
        self.calls.append((tuple(heads), len(points)))
        out = self.inner(points, heads)
        if self.nan_after is not None and len(self.calls) > self.nan_after:
            out.udf_object = out.udf_object * float("nan")
        return out


def test_heads_and_the_fixed_body_are_queried_once(scene: Scene) -> None:
    spy = _Spy(scene.fields)
    config = _config(udf_steps=3, sil_steps=3, contact_steps=4, early_stop="none")
    fit = _fit(scene, _perturbed(scene), config, fields=spy)
    nb = len(scene.human.vertices)
    assert spy.calls[0] == (("udf", "centers"), nb)  # the body, once: centre estimate and contact set
    rest = spy.calls[1:]
    assert all(c == (("udf", "centers"), 400) for c in rest[:3])  # O1; O2 queries nothing
    assert all(c == (("udf", "parts", "centers"), 400) for c in rest[3:]) and len(rest) == 7
    assert fit.contacts["body_contacts_fixed"] == int((scene.fields(
        torch.as_tensor(scene.human.vertices, dtype=torch.float32), ("udf",)).udf_object < 0.08).sum())


def test_silhouette_skipped_without_a_usable_mask(scene: Scene) -> None:
    init = _perturbed(scene)
    config = _config(udf_steps=5, sil_steps=5, contact_steps=5)
    for mask, why in ((None, "no object mask"), (np.zeros(SIZE, bool), "under"),
                      (np.pad(np.ones((5, 5), bool), ((0, SIZE[0] - 5), (0, SIZE[1] - 5))), "under")):
        fit = _fit(scene, init, config, obj_mask=mask)
        assert fit.phases["O2"].steps == 0 and why in fit.skipped["O2"]
        assert fit.phases["O3"].steps == 5 and np.isfinite(fit.t).all()
    assert MIN_MASK_PIXELS > 25


def test_mask_target_box_binarises_and_ignores_the_person() -> None:
    obj = np.zeros((100, 100), bool)
    obj[40:60, 30:50] = True
    person = np.zeros((100, 100), bool)
    person[20:80, 45:70] = True
    target = mask_target(obj, person, 64, 1.3)
    assert (target.box.width, target.box.height) == (26, 26)  # 1.3 × 20 px, square
    assert set(np.unique(target.target.numpy())) == {0.0, 1.0}
    assert target.ignore.sum() > 0 and target.target.sum() > 0
    # A render equal to the mask costs nothing; a full render is charged only where the person is not.
    assert target.loss(target.target).item() == 0.0
    full = target.loss(torch.ones(64, 64)).item()
    assert full == pytest.approx(float(((1 - target.target) * (target.ignore <= 0.5)).sum()))
    assert mask_target(obj[:, :0], None, 64, 1.3) is None


def test_best_of_four_candidates_keeps_the_right_turn(scene: Scene) -> None:
    from chore_eval.fitting.start import rotation_candidates

    turned = rotation_candidates(scene.R, scene.template.axes)[2]  # a 180° turn of the truth
    candidates = rotation_candidates(turned, scene.template.axes)
    init = _init(scene, turned, scene.center, 1.0, candidates=candidates)
    fit = _fit(scene, init, _config(udf_steps=1, sil_steps=1, contact_steps=1))
    assert rotation_angle_deg(fit.R_init, scene.R) < 1e-6


def test_non_finite_fields_end_the_phase_at_the_last_finite_pose(scene: Scene) -> None:
    init = _perturbed(scene)
    config = _config(udf_steps=10, sil_steps=0, contact_steps=10)
    fit = _fit(scene, init, config, fields=_Spy(scene.fields, 6))
    assert "nonfinite" in fit.skipped
    assert fit.phases["O1"].steps < 10 and np.isfinite(fit.t).all() and np.isfinite(fit.R).all()
