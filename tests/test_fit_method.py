"""``chore-eval run --method chore`` end to end with a tiny random checkpoint: the files ``chore-eval
score`` reads, the fit record, the neural points, resume and overwrite; the options' overrides."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch

from chore_eval.cli.eval import main as eval_main
from chore_eval.fitting.fit_config import FitQuirks, fit_profile
from chore_eval.fitting.method import ChoreOptions, load_pose_prior
from chore_eval.methods import available_methods


def test_chore_is_registered_and_its_options_override_the_profile(tmp_path) -> None:
    assert "chore" in available_methods()
    fast = fit_profile("fast")
    assert ChoreOptions().fit_config() == fast
    changed = ChoreOptions(profile="fast", human_steps=(1, 2, 3), object_steps=(4, 5, 6), body_points=0,
                           object_points=500, sil_resolution=64, init="neural", rotation_init="identity",
                           translation_init="body", ocent=False, contact=False, silhouette=False,
                           release_quirks=True).fit_config()
    assert (changed.human.global_steps, changed.human.pose_steps, changed.human.kpt_steps) == (1, 2, 3)
    assert (changed.obj.udf_steps, changed.obj.sil_steps, changed.obj.contact_steps) == (4, 5, 6)
    assert changed.human.body_points is None and changed.obj.object_points == 500
    assert changed.obj.silhouette_resolution(5000, closed=False) == 64 and changed.init == "neural"
    assert changed.quirks == FitQuirks.release() and changed.weights == fast.weights
    assert (changed.ablation.rotation_init, changed.ablation.translation_init) == ("identity", "body")
    assert not (changed.ablation.ocent or changed.ablation.contact or changed.ablation.silhouette)
    # One switch changes one field of the configuration.
    for switch, section, name in (({"contact": False}, "ablation", "contact"),
                                  ({"ocent": False}, "ablation", "ocent"),
                                  ({"rotation_init": "identity"}, "ablation", "rotation_init")):
        diff = ChoreOptions(**switch).fit_config().to_dict()
        base = fast.to_dict()
        assert [k for k in base if base[k] != diff[k]] == [section]
        assert [k for k in base[section] if base[section][k] != diff[section][k]] == [name]
    with pytest.raises(ValueError, match="missing.pt: no such checkpoint"):
        ChoreOptions(checkpoint=str(tmp_path / "missing.pt"))
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            ChoreOptions(device="cuda")
    prior = tmp_path / "prior.npz"
    np.savez(prior, mean=np.zeros(63), factor=np.eye(63))
    mean, factor = load_pose_prior(prior)
    assert mean.shape == (63,) and np.allclose(factor, np.eye(63))
    np.savez(tmp_path / "bad.npz", mean=np.zeros(5))
    with pytest.raises(ValueError, match="bad.npz"):
        load_pose_prior(tmp_path / "bad.npz")


@pytest.mark.slow
def test_run_chore_then_score_round_trip(synth_root, tiny_checkpoint, tmp_path) -> None:
    pred, scores = tmp_path / "pred", tmp_path / "scores"
    run = ["run", "--method", "chore", str(synth_root), "-o", str(pred), "--chore-checkpoint",
           str(tiny_checkpoint), "--chore-human-steps", "2,2,3", "--chore-object-steps", "2,2,2",
           "--chore-save-neural", "--workers", "1"]
    assert eval_main(run) == 0
    records = sorted(pred.rglob("k1.chore.json"))
    assert records, "no chore.json written"
    record = json.loads(records[0].read_text())
    assert record["profile"] == "fast" and record["camera"]["variant"] == "depth-aware"
    assert record["camera"]["ratio"] > 0 and len(record["t_fix"]) == 3
    h3 = record["human"]["phases"]["H3"]
    assert h3["steps"] == 3 and "df_h" in h3["losses"]
    assert set(record["object"]["phases"]) == {"O1", "O2", "O3"}
    assert set(record["timings"]) == {"estimates", "human", "object"}
    assert record["config"]["human"]["kpt_steps"] == 3 and record["checkpoint"]["variant"] == "depth-aware"
    folder = records[0].parent
    for name in ("k1.person.pkl", "k1.person.ply", "k1.object.pkl", "k1.object.ply", "k1.neural.npz"):
        assert (folder / name).is_file(), name
    with np.load(folder / "k1.neural.npz") as neural:
        assert neural["human_points"].shape[1] == 3 and len(neural["object_points"]) > 0

    assert eval_main(["score", str(pred), "--gt", str(synth_root), "-o", str(scores), "--no-joints"]) == 0
    frames = pd.read_csv(scores / "frames.csv")
    assert (frames["status"] == "scored").any()
    assert np.isfinite(frames.loc[frames["status"] == "scored", "chamfer_object"]).all()

    # Resume: a second run reads the views back; --chore-overwrite fits them again.
    stamp = records[0].stat().st_mtime_ns
    assert eval_main(run) == 0
    assert records[0].stat().st_mtime_ns == stamp
    assert eval_main([*run, "--chore-overwrite"]) == 0
    assert records[0].stat().st_mtime_ns != stamp
