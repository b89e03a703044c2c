"""``chore-eval --ablation`` end to end with the real fitter: micro random checkpoints, a few fit steps.

The synthetic session tree (one test sequence, two views), depth-aware and direct-perspective micro
checkpoints and no weak-perspective one: every row but b produces a score folder, b says why it did not
run, a re-run does nothing but the report. The numbers mean nothing (random networks); the plumbing is
what is tested.
"""

from __future__ import annotations

import json

import pandas as pd
import pytest

from chore_eval.ablation.runner import AblationOptions, AblationRun, StageCalls
from tests.fixtures.model_items import micro_checkpoint

FEW_STEPS = ("--chore-human-steps", "2,2,3", "--chore-object-steps", "2,2,2")


def _micro_checkpoints(folder, variants):
    for variant in variants:
        micro_checkpoint(folder / f"{variant}.pt", variant)
    return folder


class Recorder:
    """Stage calls that record what the runner asked for and do nothing."""

    def __init__(self):
        self.calls = []
        self.stage_calls = StageCalls(predict=lambda *args: self.calls.append(("predict", args)),
                                      score=lambda *args: self.calls.append(("score", args)),
                                      command=lambda *args: self.calls.append(("command", args)))


@pytest.mark.slow
def test_every_row_scored_and_a_rerun_does_nothing(synth_root, tmp_path):
    checkpoints = _micro_checkpoints(tmp_path / "ckpt", ("depth-aware", "direct-perspective"))
    options = AblationOptions(behave_root=synth_root, out=tmp_path / "out", checkpoints=checkpoints,
                              workers=1, resamples=200, baselines=("naive", "mocap"), fit_args=FEW_STEPS)
    summary = AblationRun(options).run()
    out = options.out
    for folder in ("a_neural_recon", "c_direct_perspective", "d_no_rotation_init", "e_no_translation_init",
                   "f_no_contact", "g_full", "naive", "mocap"):
        frames = pd.read_csv(out / "scores" / folder / "frames.csv")
        assert len(frames) == 2, folder
    assert summary.stages["pred/b_weak_perspective"]["status"] == "not run"
    # the rows ran with their switches: the fit records say so
    record = json.loads(next((out / "pred" / "d_no_rotation_init").rglob("k1.chore.json")).read_text())
    assert record["config"]["ablation"]["rotation_init"] == "identity"
    record = json.loads(next((out / "pred" / "e_no_translation_init").rglob("k1.chore.json")).read_text())
    assert record["config"]["ablation"]["translation_init"] == "body"
    assert record["config"]["ablation"]["ocent"] is False
    record = json.loads(next((out / "pred" / "c_direct_perspective").rglob("k1.chore.json")).read_text())
    assert record["camera"]["variant"] == "direct-perspective"
    assert list((out / "pred" / "g_full").rglob("k1.neural.npz"))
    table = pd.read_csv(out / "report" / "ablation.csv").set_index("name")
    assert list(table.index) == list("abcdefg")
    assert table.loc["b", "status"] == "not run"
    assert "no weak-perspective checkpoint" in table.loc["b", "note"]
    for name in ("ablation.md", "table1.md", "table2.md", "orderings.csv", "ablation_differences.png"):
        assert (out / "report" / name).is_file(), name

    recorder = Recorder()
    again = AblationRun(options, calls=recorder.stage_calls).run()
    assert recorder.calls == []
    assert again.stages["report"]["status"] == "skipped"
