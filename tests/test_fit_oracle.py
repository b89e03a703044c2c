"""The fitter on exact fields (oracle): from the view's FrankMocap and OpenPose inputs it must recover the
GT body and object; and each ablation switch changes only its own part of the fit."""

from __future__ import annotations

import numpy as np
import pytest

from chore_eval.behave import BehaveRoot
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.fitting.fit_config import fit_profile
from chore_eval.fitting.oracle import oracle_fit, oracle_view
from chore_eval.geometry.rotations import rotation_angle_deg
from chore_eval.synth.generate import SynthConfig, generate


@pytest.fixture(scope="module")
def carried_box(tmp_path_factory):
    """A two-sequence synthetic tree at the default image size (512×384): a medium box carried, the
    second sequence in the test split. (The session tree's 256×192 views are too coarse for the
    silhouette phase to keep a box's rotation within a few degrees.)"""
    config = SynthConfig(out_root=tmp_path_factory.mktemp("carried") / "behave", sequences=2, frames=1,
                         categories=("boxmedium",), image_scale=0.25, seed=0,
                         execution=ExecutionOptions(workers=1), actions={"boxmedium": "carry"})
    generate(config, progress=False)
    return config.out_root


def _view(synth_root, category: str):
    root = BehaveRoot(synth_root)
    seq = next(s for s in root.sequences() if s.object == category)
    return oracle_view(root, seq.name, seq.frames()[0].name, 1)


@pytest.mark.slow
def test_oracle_fit_recovers_the_ground_truth(carried_box) -> None:
    """fast profile, exact fields, the simulated FrankMocap start (6–8 cm v2v): the body and the object
    end near the GT (the issue's targets: SMPL Chamfer ≤ 2.5 cm, object ≤ 3 cm, combined Procrustes)."""
    root = BehaveRoot(carried_box)
    seq = next(s for s in root.sequences() if s.split == "test")
    view = oracle_view(root, seq.name, seq.frames()[0].name, 1)
    result = oracle_fit(view, fit_profile("fast"), np.random.default_rng(0))
    start, end = result.init_scores, result.scores
    assert end["v2v_human"] < start["v2v_human"] and end["chamfer_human"] < start["chamfer_human"]
    assert end["chamfer_human"] <= 0.025
    assert end["chamfer_object"] <= 0.03
    fit = result.fit
    translation = fit.obj.s * fit.obj.t + fit.t_fix  # the object centre in the real camera frame
    assert np.linalg.norm(translation - view.gt.object_translation) < 0.05
    assert rotation_angle_deg(fit.obj.R, view.gt.object_rotation) < 15.0
    assert fit.human.steps <= fit_profile("fast").human.total_steps
    assert set(fit.timings) == {"estimates", "human", "object"}


@pytest.mark.slow
def test_each_ablation_switch_changes_only_its_part(synth_root) -> None:
    """Rows d (identity rotation start), e (object at the fitted body centre, no ocent), f (no contact
    term) and the silhouette switch, on a short schedule: each shows in its own place of the fit only."""
    view = _view(synth_root, "chairwood")
    short = fit_profile("fast").replace(human={"global_steps": 2, "pose_steps": 2, "kpt_steps": 4},
                                        obj={"udf_steps": 3, "sil_steps": 3, "contact_steps": 3})

    def run(**ablation):
        return oracle_fit(view, short.replace(ablation=ablation), np.random.default_rng(0)).fit

    full = run()
    assert not np.allclose(full.object_init.R, np.eye(3))
    assert "ocent" in full.obj.phases["O1"].losses and "ocent" in full.obj.phases["O3"].losses
    assert full.obj.phases["O2"].steps == 3

    row_d = run(rotation_init="identity")
    assert np.allclose(row_d.object_init.R, np.eye(3))
    assert np.allclose(row_d.object_init.t, full.object_init.t)
    assert np.allclose(row_d.human.vertices, full.human.vertices)  # the body is untouched

    row_e = run(translation_init="body", ocent=False)
    assert np.allclose(row_e.object_init.s * row_e.object_init.t, row_e.human.body_center)
    assert np.allclose(row_e.object_init.R, full.object_init.R)
    assert all("ocent" not in p.losses for p in row_e.obj.phases.values())

    row_f = run(contact=False)
    assert "contact" not in row_f.obj.phases["O3"].losses
    assert set(row_f.obj.phases["O1"].losses) == set(full.obj.phases["O1"].losses)
    assert np.allclose(row_f.object_init.t, full.object_init.t)

    no_sil = run(silhouette=False)
    assert no_sil.obj.phases["O2"].steps == 0 and full.obj.phases["O2"].losses.get("mask") is not None
