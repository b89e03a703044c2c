"""Fitter configuration profiles and the phase runner (accumulation, decay, early stops)."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from chore_eval.fitting.fit_config import FAST_PINIT, FitConfig, FitQuirks, FitWeights, fit_profile
from chore_eval.fitting.optim import EarlyStop, release_decay, run_phase


def test_profiles_keep_the_release_weights_but_fast_pinit_and_cut_steps() -> None:
    release, fast, paper = fit_profile("release"), fit_profile("fast"), fit_profile("fast-paper")
    assert release.weights == FitWeights(rescue_anchor=0.0)  # the release has no overlap rescue
    for cfg in (fast, paper):  # every weight the release's but the FrankMocap-pose term's
        assert cfg.weights == FitWeights(pinit=FAST_PINIT) and FAST_PINIT < FitWeights().pinit
    for cfg in (release, fast, paper):
        assert cfg.human.lr_pose == 0.006 and cfg.obj.lr_contact == 0.002
    assert release.human.total_steps == 1530 and release.human.body_points is None
    assert (release.obj.udf_steps, release.obj.sil_steps, release.obj.contact_steps) == (200, 500, 1100)
    assert release.quirks == FitQuirks.release() and release.init == "neural"
    assert release.quirks.drop_lower_betas and release.quirks.svd_noise == 1e-4
    assert fast.human.total_steps == 250 and fast.human.body_points == 1500 and fast.init == "rays"
    assert not fast.quirks.uniform_decay_human and fast.quirks.uniform_decay_object
    assert not fast.quirks.accumulate_grad_human and not fast.quirks.accumulate_grad_object
    assert release.quirks.accumulate_grad_human and release.quirks.accumulate_grad_object
    assert fast.obj.silhouette_resolution(5000, closed=False) == 96
    assert fast.obj.silhouette_resolution(5000, closed=True) == 128
    assert paper.human.kpt_steps == 180 and paper.obj.contact_steps == 100
    # Early stops: the release's rule in `release`; the fast profiles' H3 stops on a plateau, their O3
    # runs all its steps.
    assert (release.human.early_stop, release.obj.early_stop) == ("release", "release")
    for cfg in (fast, paper):
        assert (cfg.human.early_stop, cfg.obj.early_stop) == ("plateau", "none")
    assert FitWeights().mask_at(128) == pytest.approx(4 * 9e-6)
    json.dumps(fast.to_dict())  # chore.json records the whole configuration
    changed = fast.replace(ablation={"contact": False}, init="neural")
    assert not changed.ablation.contact and changed.init == "neural" and changed.human == fast.human
    with pytest.raises(ValueError, match="fitter profile"):
        fit_profile("slow")
    with pytest.raises(ValueError, match="rotation initialisation"):
        fast.replace(ablation={"rotation_init": "random"})
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.name = "x"  # type: ignore[misc]
    with pytest.raises(TypeError, match="name"):
        FitConfig()  # type: ignore[call-arg]  # a configuration comes from a profile
    assert fit_profile("fast").weights.pinit == FAST_PINIT and FitConfig(name="x").weights.pinit == 25.0


def test_release_decay_factors() -> None:
    assert release_decay("H1")(0) == 0.5 and release_decay("O1")(99) == 0.5
    assert release_decay("H3")(0) == pytest.approx(1 / (1 + 2 / 3))  # outer iteration 2
    assert release_decay("H3")(1509) == pytest.approx(1 / (1 + 152 / 3))
    assert release_decay("O2")(0) == 0.5 and release_decay("O2")(499) == pytest.approx(1 / 51)
    assert release_decay("O3")(0) == pytest.approx(1 / 11.2)
    assert release_decay("O3")(1099) == pytest.approx(1 / 33)
    with pytest.raises(ValueError):
        release_decay("O4")


def _quadratic(accumulate: bool, steps: int = 20):
    x = torch.zeros(1, requires_grad=True)
    opt = torch.optim.SGD([x], lr=0.01)
    trail = []

    def terms(_k):
        trail.append(float(x.detach()))
        return {"q": ((x - 1.0) ** 2).sum()}

    run_phase("H1", opt, steps, terms, accumulate=accumulate)
    return trail


def test_accumulation_sums_the_gradients_of_a_block() -> None:
    plain, accumulated = _quadratic(False), _quadratic(True)
    # Plain SGD: x_{k+1} = x_k + 0.02 (1 − x_k). Accumulated: the k-th step of a block uses the sum of the
    # block's gradients so far, and the sum restarts at step 10.
    x, grads, expected = 0.0, 0.0, []
    for k in range(20):
        expected.append(x)
        if k % 10 == 0:
            grads = 0.0
        grads += 2 * (x - 1.0)
        x -= 0.01 * grads
    assert accumulated == pytest.approx(expected, abs=1e-6)
    assert plain[:2] == pytest.approx(expected[:2]) and plain[5] != pytest.approx(expected[5])


def test_early_stops() -> None:
    x = torch.zeros(1, requires_grad=True)

    def flat(_k):
        return {"c": (x * 0 + 1.0).sum()}

    opt = torch.optim.Adam([x], lr=0.1)
    rule = EarlyStop("plateau", tol=1e-3, patience=2, min_steps=50)
    plateau = run_phase("H3", opt, 200, flat, early_stop=rule)
    assert plateau.early_stop and plateau.steps == 50
    release = run_phase("H3", opt, 200, flat, early_stop=EarlyStop("release", tol=1e-3, start=30))
    assert release.early_stop and release.steps == 31
    none = run_phase("H3", opt, 40, flat)
    assert not none.early_stop and none.steps == 40 and none.losses == {"c": 1.0}
    assert run_phase("O3", opt, 10, lambda k: {}).steps == 0


def _geometric_phase(scale: float, rate: float, until: int, rule: EarlyStop, steps: int = 200) -> int:
    """Steps an O3 phase runs on the loss scale·(1 − rate)^min(k, until) (slowly decreasing, flat from
    step ``until``) under ``rule``."""
    x = torch.zeros(1, requires_grad=True)
    terms = lambda k: {"c": (x * 0 + scale * (1 - rate) ** min(k, until)).sum()}  # noqa: E731
    return run_phase("O3", torch.optim.Adam([x], lr=0.1), steps, terms, early_stop=rule).steps


def test_plateau_rule_is_scale_free_and_waits_for_the_plateau() -> None:
    plateau = EarlyStop("plateau", tol=1e-3, patience=2, min_steps=50)
    release = EarlyStop("release", tol=1e-4)  # O3's
    for scale in (1.0, 10.0):
        # 0.05 % per step is 0.5 % per block of 10: not a plateau, whatever the loss's size.
        assert _geometric_phase(scale, 5e-4, 10**6, plateau) == 200
        # Flat from step 100: block 10 (steps 100-109) still fell against block 9; blocks 11 and 12 are flat.
        assert _geometric_phase(scale, 5e-4, 100, plateau) == 130
    # The release rule (|ΔL|/L < tol·L) depends on the loss's size: ten times the loss stops at once.
    assert _geometric_phase(10.0, 5e-4, 100, release) == 2
    assert _geometric_phase(1.0, 5e-4, 100, release) == 102


def test_each_stage_reads_its_own_early_stop_settings() -> None:
    from chore_eval.fitting.human import _early_stop as human_rule
    from chore_eval.fitting.object import _early_stop as object_rule

    release = fit_profile("release")
    assert human_rule(release) == EarlyStop("release", tol=1e-3, start=380)
    assert object_rule(release.obj) == EarlyStop("release", tol=1e-4, start=0)
    plateau = release.replace(human={"early_stop": "plateau", "kpt_steps": 101},
                              obj={"early_stop": "plateau", "contact_steps": 101})
    # H3 rounds its minimum up, O3 down (as each stage was written).
    assert human_rule(plateau) == EarlyStop("plateau", tol=1e-3, patience=2, min_steps=41)
    assert object_rule(plateau.obj) == EarlyStop("plateau", tol=1e-3, patience=2, min_steps=40)
    none = release.replace(human={"early_stop": "none"}, obj={"early_stop": "none"})
    assert human_rule(none) == EarlyStop("none") and object_rule(none.obj) == EarlyStop("none")
