"""The ablation runner's plumbing on the session's synthetic tree, with stub rows (no fitter involved).

Row g is a stub method that predicts the ground truth (and saves noisy GT surface points as its neural
reconstruction), row d runs the naive baseline, row f the naive baseline failing on one view, rows b and
c need checkpoints that are absent; the baselines are naive and FrankMocap. The checkpoints are
placeholder files with the keys the runner reads (the stub methods never load them).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from chore_eval import methods
from chore_eval.ablation.rows import BaselineSpec, RowSpec
from chore_eval.ablation.runner import (
    AblationError,
    AblationOptions,
    AblationRun,
    StageCalls,
    score_predictions,
)
from chore_eval.behave import read_mesh, read_object_fit
from chore_eval.behave.predictions import ObjectPrediction, PersonPrediction, Prediction
from chore_eval.cli.eval import main as eval_main
from chore_eval.common.parallel import ExecutionOptions
from chore_eval.common.stages import run_console
from chore_eval.geometry.rotations import axis_angle_to_matrix
from chore_eval.geometry.sampling import sample_surface

FAIL_FRAME = "t0004.000"


def _gt_view(frame, kinect, context):
    calib = context.calibration
    body_v, body_f = read_mesh(frame.person_fit_paths()[1])
    obj_v, obj_f = read_mesh(frame.object_fit_paths()[1])
    fit = read_object_fit(frame.object_fit_paths()[0])
    R_wl, t_wl = calib.world_to_local
    return (calib.world_to_camera(body_v), body_f, calib.world_to_camera(obj_v), obj_f,
            R_wl @ axis_angle_to_matrix(fit["angle"]), R_wl @ fit["trans"] + t_wl)


def run_oracle(frame, kinect, context):
    """Row g's stand-in: the GT meshes, plus 'neural' points (GT samples with 1 cm noise)."""
    body_v, body_f, obj_v, obj_f, R, t = _gt_view(frame, kinect, context)
    rng = context.rng
    human = sample_surface(body_v, body_f, 400, rng)[0] + rng.normal(0, 0.01, (400, 3))
    obj = sample_surface(obj_v, obj_f, 300, rng)[0] + rng.normal(0, 0.01, (300, 3))
    folder = context.output / frame.sequence.name / frame.name
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / f"k{kinect}.neural.npz", human_points=human, object_points=obj)
    return Prediction(person=PersonPrediction(vertices=body_v, faces=body_f),
                      obj=ObjectPrediction(rotation=R, translation=t, vertices=obj_v, faces=obj_f))


def run_flaky(frame, kinect, context):
    """The naive baseline, failing on one view (a failing view is recorded and the run goes on)."""
    if frame.name == FAIL_FRAME:
        raise RuntimeError("stub failure")
    return methods.available_methods()["naive"].run(frame, kinect, context)


@pytest.fixture
def oracle_method(monkeypatch):
    monkeypatch.setitem(methods.METHODS, "oracle", methods.MethodSpec(run=run_oracle, help="test oracle"))
    naive_options = methods.available_methods()["naive"].make_options
    monkeypatch.setitem(methods.METHODS, "flaky", methods.MethodSpec(run=run_flaky, help="test flaky",
                                                                      make_options=naive_options))
    methods.available_methods.cache_clear()
    yield
    methods.available_methods.cache_clear()


STUB_ROWS = (
    RowSpec("a", None, definition="neural points of g", method="", checkpoint_option=None),
    RowSpec("b", "weak-perspective", method="naive", checkpoint_option=None, definition="weak"),
    RowSpec("c", "direct-perspective", method="naive", checkpoint_option=None, definition="direct"),
    RowSpec("d", "depth-aware", method="naive", checkpoint_option=None, definition="naive as d"),
    RowSpec("f", "depth-aware", method="flaky", checkpoint_option=None, definition="naive failing once"),
    RowSpec("g", "depth-aware", method="oracle", checkpoint_option=None, definition="the oracle"),
)
STUB_BASELINES = (BaselineSpec("naive", ("table1",)), BaselineSpec("mocap", ("table2",)))


def _checkpoints(folder: Path, variants=("depth-aware",), step: int = 10) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for variant in variants:
        torch.save({"model": {}, "config": {}, "variant": variant, "step": step}, folder / f"{variant}.pt")
    return folder


class Recorder:
    """The runner's stage calls (:class:`StageCalls`), recording each one: the options of every method
    run and scoring, and every console command."""

    def __init__(self):
        self.runs: list[tuple[methods.RunOptions, object]] = []
        self.scores: list[tuple[object, Path]] = []
        self.commands: list[tuple[str, list[str]]] = []
        self.calls = StageCalls(predict=self.predict, score=self.score, command=self.command)

    def predict(self, run, options):
        self.runs.append((run, options))
        return methods.run_method(run, options)

    def score(self, config, output, dataset, execution):
        self.scores.append((config, output))
        return score_predictions(config, output, dataset, execution)

    def command(self, program, argv):
        self.commands.append((program, list(argv)))
        return run_console(program, argv)


@pytest.fixture
def tree(synth_root):
    return synth_root


def _options(tree, out, checkpoints, **kw):
    kw.setdefault("baselines", ("naive", "mocap"))
    return AblationOptions(behave_root=tree, out=out, checkpoints=checkpoints, workers=1, resamples=500, **kw)


@pytest.mark.slow
def test_every_row_gets_a_score_folder_and_resume_skips_finished_work(tree, tmp_path, oracle_method):
    checkpoints = _checkpoints(tmp_path / "ckpt")
    out = tmp_path / "run"
    recorder = Recorder()
    run = AblationRun(_options(tree, out, checkpoints, rows=tuple("abcdfg")), rows=STUB_ROWS,
                      baselines=STUB_BASELINES, calls=recorder.calls)
    summary = run.run()
    # each stage ran its method (or scored its folder) with the run's settings
    fitted = (("oracle", "g_full"), ("naive", "d_no_rotation_init"), ("flaky", "f_no_contact"),
              ("naive", "naive"), ("mocap", "mocap"))
    assert [(r.method, r.output.name, r.split, r.kinect, r.seed, r.execution.workers)
            for r, _ in recorder.runs] == [(m, f, "test", 1, 0, 1) for m, f in fitted]
    assert [(c.method, c.protocol.name, c.min_visibility, o.parent.name) for c, o in recorder.scores] == \
        [(name, "chore-paper", 0.3, "scores") for name in ("g_full", "d_no_rotation_init", "f_no_contact",
                                                           "naive", "mocap")]
    assert not recorder.commands
    # every row that can run has a score folder; b and c say why they did not run
    for folder in ("a_neural_recon", "d_no_rotation_init", "f_no_contact", "g_full", "naive", "mocap"):
        assert (out / "scores" / folder / "frames.csv").is_file(), folder
    assert summary.stages["pred/b_weak_perspective"]["status"] == "not run"
    assert "no weak-perspective checkpoint" in summary.stages["pred/b_weak_perspective"]["note"]
    table = pd.read_csv(out / "report" / "ablation.csv").set_index("name")
    assert list(table.index) == ["a", "b", "c", "d", "f", "g"]
    assert table.loc["b", "status"] == "not run" and "weak-perspective" in table.loc["b", "note"]
    md = (out / "report" / "ablation.md").read_text()
    assert "no weak-perspective checkpoint" in md and "no direct-perspective checkpoint" in md
    # the failing view is recorded, scored as missing, and the run went on
    failures = pd.read_csv(out / "failures.csv")
    assert list(failures["stage"]) == ["pred/f_no_contact"] and "stub failure" in failures["reason"].iloc[0]
    f = pd.read_csv(out / "scores" / "f_no_contact" / "frames.csv").set_index("frame")
    assert f.loc[FAIL_FRAME, "status"] == "missing" and (f.drop(FAIL_FRAME)["status"] == "scored").all()
    assert "1 failed" in table.loc["f", "note"]
    # row a: the noisy GT points, aligned by g's (exact) fit: about 2 × 1 cm of noise, far below naive
    a = pd.read_csv(out / "scores" / "a_neural_recon" / "frames.csv")
    scored = a[a["status"] == "scored"]
    assert len(scored) == 2 and (scored["neural_points_human"] == 400).all()
    assert scored["chamfer_object"].between(0.005, 0.05).all()
    assert table.loc["d", "object_diff"] > 0  # naive is worse than the oracle: g < d on the object
    for name in ("table1.md", "table2.md", "orderings.csv", "ablation_differences.png", "report.md"):
        assert (out / "report" / name).is_file(), name
    assert "FrankMocap (simulated)" in (out / "report" / "table2.md").read_text()
    state = json.loads((out / "state.json").read_text())
    assert state["stages"]["pred/g_full"]["status"] == "done"

    # a second run does no work but trying the failed view again (the method reads the other view back;
    # its scores and the report stay, since the predictions did not change)
    again = Recorder()
    summary = AblationRun(_options(tree, out, checkpoints, rows=tuple("abcdfg")), rows=STUB_ROWS,
                          baselines=STUB_BASELINES, calls=again.calls).run()
    assert [run.method for run, _ in again.runs] == ["flaky"] and not again.scores
    assert {s["status"] for name, s in summary.stages.items() if name.startswith(("pred/", "scores/"))
            and name != "pred/f_no_contact"} <= {"skipped", "not run"}
    assert summary.stages["report"]["status"] == "skipped"
    # a report removed by hand is made again, from the same scores
    (out / "report" / "ablation.md").unlink()
    summary = AblationRun(_options(tree, out, checkpoints, rows=tuple("abcdfg")), rows=STUB_ROWS,
                          baselines=STUB_BASELINES, calls=Recorder().calls).run()
    assert summary.stages["report"]["status"] == "done" and (out / "report" / "ablation.md").is_file()

    # another configuration is refused for predictions, then redone with --overwrite
    with pytest.raises(AblationError, match="another configuration.*--overwrite"):
        AblationRun(_options(tree, out, checkpoints, rows=tuple("abcdfg"), seed=1), rows=STUB_ROWS,
                    baselines=STUB_BASELINES, calls=Recorder().calls).run()
    third = Recorder()
    AblationRun(_options(tree, out, checkpoints, rows=tuple("dg"), seed=1, overwrite=True), rows=STUB_ROWS,
                baselines=STUB_BASELINES, calls=third.calls).run()
    assert [run.seed for run, _ in third.runs] == [1] * 4  # g, d and the two baselines


def test_added_checkpoint_runs_only_its_row(tree, tmp_path, oracle_method):
    checkpoints = _checkpoints(tmp_path / "ckpt")
    out = tmp_path / "run"
    rows = tuple("bg")
    AblationRun(_options(tree, out, checkpoints, rows=rows, baselines=()), rows=STUB_ROWS, baselines=(),
                calls=Recorder().calls).run()
    _checkpoints(checkpoints, ("weak-perspective",), step=4)
    recorder = Recorder()
    summary = AblationRun(_options(tree, out, checkpoints, rows=rows, baselines=()), rows=STUB_ROWS,
                          baselines=(), calls=recorder.calls).run()
    assert [run.output for run, _ in recorder.runs] == [out.resolve() / "pred" / "b_weak_perspective"]
    assert summary.stages["pred/b_weak_perspective"]["status"] == "done"
    # its checkpoint trained fewer steps than g's: the table says so
    table = pd.read_csv(out / "report" / "ablation.csv").set_index("name")
    assert "trained 4 steps, row g's depth-aware one 10" in table.loc["b", "note"]


def test_a_checkpoint_of_the_wrong_variant_is_refused(tree, tmp_path, oracle_method):
    checkpoints = _checkpoints(tmp_path / "ckpt")
    torch.save({"model": {}, "config": {}, "variant": "depth-aware"}, checkpoints / "weak-perspective.pt")
    with pytest.raises(ValueError, match="a depth-aware checkpoint where the weak-perspective one"):
        AblationRun(_options(tree, tmp_path / "out", checkpoints, rows=("b", "g")), rows=STUB_ROWS,
                    baselines=(), calls=Recorder().calls).run()


def test_cli_flag_and_subcommand_are_the_same_command(tree, tmp_path, capsys):
    assert eval_main(["--ablation", str(tree), "--rows", "xyz"]) == 2
    err = capsys.readouterr().err
    assert "--rows 'xyz'" in err and err.count("\n") == 1
    assert eval_main(["ablation", str(tmp_path / "nowhere")]) == 2
    assert "no such folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        eval_main(["--ablation", "--help"])
    assert "neural reconstruction only" in capsys.readouterr().out


def test_the_cli_hands_its_executor_to_the_run_and_the_stages_pass_it_on(tree, tmp_path, monkeypatch):
    import chore_eval.ablation.runner as runner_module

    pytest.importorskip("ray", reason="--executor ray needs Ray (pip install 'chore-toolkit[ray]')")

    asked = []
    monkeypatch.setattr(runner_module, "run_ablation", lambda options: asked.append(options) or
                        runner_module.RunSummary(tmp_path, tmp_path))
    assert eval_main(["--ablation", str(tree), "--workers", "3", "--executor", "ray", "--ray-address",
                      "head:6379"]) == 0
    assert asked[0].execution == ExecutionOptions(workers=3, executor="ray", ray_address="head:6379")
    assert eval_main(["--ablation", str(tree), "--ray-address", "head:6379"]) == 2  # without --executor ray
    # the printed commands say where they ran; the fingerprints do not (the outputs are the same bytes)
    assert asked[0].execution_args() == ["--workers", "3", "--executor", "ray", "--ray-address", "head:6379"]
    argv = ["run", "--method", "naive", str(tree), *asked[0].execution_args(), "--seed", "0"]
    assert runner_module._portable(argv, tree, tmp_path) == ["run", "--method", "naive", "--seed", "0"]


def test_retrain_runs_the_recipe_and_uses_what_it_exports(tree, tmp_path, oracle_method):
    # A recipe whose "training" writes a placeholder checkpoint: the runner runs the data commands, then
    # only the variants the selected rows need (the entry of the variant's reference name when the recipe
    # has one, not the entry named after the variant), and fits with the checkpoints exported to
    # OUT/training/checkpoints; a variant the recipe lacks leaves its row not run.
    source = tmp_path / "reference"
    placeholder = _checkpoints(tmp_path / "placeholder") / "depth-aware.pt"
    source.mkdir()
    export = f"python -m chore_eval.model.reference export {placeholder}"
    (source / "recipe.json").write_text(json.dumps(
        {"data": [f"{export} {{work}}/data.pt"],
         "checkpoints": {name: {"train": [f"{export} {{work}}/checkpoints/{name}.pt"]}
                         for name in ("depth-aware", "depth-aware-1008")}}))
    out = tmp_path / "out"
    recorder = Recorder()
    summary = AblationRun(_options(tree, out, source, rows=("b", "g"), retrain=True, baselines=()),
                          rows=STUB_ROWS, baselines=(), calls=recorder.calls).run()
    assert (out / "training" / "data.pt").is_file()
    assert [argv[:2] for _, argv in recorder.commands] == [["-m", "chore_eval.model.reference"]] * 2
    exported = out.resolve() / "training" / "checkpoints" / "depth-aware-1008.pt"
    assert recorder.commands[1][1][-1] == str(exported)
    assert [name for name in summary.stages if name.startswith("retrain/")] == ["retrain/data",
                                                                              "retrain/depth-aware"]
    assert summary.stages["pred/g_full"]["status"] == "done"
    note = summary.stages["pred/b_weak_perspective"]["note"]
    assert f"no weak-perspective checkpoint in {out.resolve() / 'training' / 'checkpoints'}" in note
    record = json.loads((out / "provenance.json").read_text())["config"]
    assert record["retrain"] and record["checkpoint_sha256"]["depth-aware"]


@pytest.mark.parametrize("line", ["python -c \"print('any code')\"", "rm -rf {work}",
                                  "python -m http.server", "chore-evil run"])
def test_a_recipe_with_a_command_not_the_toolkits_own_is_refused_before_anything_runs(tree, tmp_path,
                                                                                     capsys, line):
    source = _checkpoints(tmp_path / "reference")
    (source / "recipe.json").write_text(json.dumps(
        {"data": ["chore-synth {work}/behave --sequences 1"],
         "checkpoints": {"depth-aware": {"train": [line]}}}))
    out = tmp_path / "out"
    capsys.readouterr()
    assert eval_main(["--ablation", str(tree), "-o", str(out), "--checkpoints", str(source), "--retrain",
                      "--rows", "g", "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(source / "recipe.json") in err and "refused the command" in err
    assert not (out / "training").exists()


def test_the_committed_recipe_passes_the_check():
    from chore_eval.model.reference import RECIPE_FILE, read_recipe

    assert read_recipe(RECIPE_FILE)["checkpoints"]


def test_without_a_dataset_the_demo_default_is_made_once_and_named(tree, tmp_path, monkeypatch, capsys,
                                                                   oracle_method):
    # No BEHAVE_ROOT: the run makes the demo-scale dataset with chore-synth (here a copy of the session
    # tree stands in for it), prints where it is and where the outputs go (default folders under the
    # working directory), fits the views that dataset has, and reuses the dataset on a re-run.
    import shutil

    monkeypatch.chdir(tmp_path)
    made = []

    def runner(program, argv):
        if program == "chore-synth":
            made.append(list(argv))
            shutil.copytree(tree, argv[0])
            return 0, ""
        return run_console(program, argv)

    options = AblationOptions(checkpoints=_checkpoints(tmp_path / "ckpt"), rows=("g",), baselines=(),
                              workers=1, resamples=200)
    summary = AblationRun(options, rows=STUB_ROWS, baselines=(), calls=StageCalls(command=runner)).run()
    dataset = tmp_path / "work-data" / "demo" / "behave"
    assert made == [[str(dataset), "--sequences", "8", "--frames", "3", "--seed", "0", "--workers", "1"]]
    printed = capsys.readouterr().out
    assert f"dataset {dataset} (the demo-scale synthetic default" in printed
    assert f"report {tmp_path / 'work-data' / 'ablation' / 'report'}" in printed
    assert summary.report_dir == tmp_path / "work-data" / "ablation" / "report"
    frames = pd.read_csv(summary.out / "scores" / "g_full" / "frames.csv")
    assert (frames["status"] == "scored").sum() == 2  # the views of the dataset it made
    again = AblationRun(options, rows=STUB_ROWS, baselines=(), calls=StageCalls(command=runner)).run()
    assert len(made) == 1 and again.stages["dataset"]["status"] == "skipped"


def test_an_ablation_whose_main_row_could_not_run_exits_1(tree, tmp_path, monkeypatch, capsys, oracle_method):
    # No depth-aware checkpoint: row g (and d) cannot run; the other rows and the report still do.
    checkpoints = _checkpoints(tmp_path / "ckpt", ("weak-perspective",))
    summary = AblationRun(_options(tree, tmp_path / "out", checkpoints, rows=("b", "g"), baselines=()),
                          rows=STUB_ROWS, baselines=(), calls=Recorder().calls).run()
    assert summary.stages["pred/g_full"]["status"] == "not run"
    assert "pred/g_full not run" in summary.main_row_problem()
    import chore_eval.ablation.runner as runner_module

    monkeypatch.setattr(runner_module, "run_ablation", lambda options: summary)
    capsys.readouterr()
    assert eval_main(["--ablation", str(tree), "-o", str(tmp_path / "out"), "--rows", "bg"]) == 1
    assert "error: the main row (g) has no scores: pred/g_full not run" in capsys.readouterr().err


def test_a_rows_options_give_the_record_chore_eval_run_builds():
    from chore_eval.cli.eval import build_parser

    options = ["--chore-profile", "fast", "--chore-rescue", "0", "--chore-rotation-init", "identity",
               "--chore-human-steps", "2,2,3"]
    args = build_parser().parse_args(["run", "--method", "chore", "root", "-o", "out", *options])
    assert methods.parse_method_options("chore", options) == methods.method_options("chore", args)
    assert methods.parse_method_options("naive", []) == methods.method_options("naive", args)
    with pytest.raises(ValueError, match="unrecognized arguments: --chore-nothing"):
        methods.parse_method_options("chore", ["--chore-nothing"])
    with pytest.raises(ValueError, match="argument --chore-rotation-init: invalid choice"):
        methods.parse_method_options("chore", ["--chore-rotation-init", "sideways"])


def test_a_stage_whose_library_call_fails_says_why_and_the_run_goes_on(tree, tmp_path, oracle_method):
    rows = (*STUB_ROWS[:3], RowSpec("d", "depth-aware", ("--naive-nothing",), method="naive",
                                    checkpoint_option=None, definition="a row with a bad option"),
            STUB_ROWS[-1])
    summary = AblationRun(_options(tree, tmp_path / "out", _checkpoints(tmp_path / "ckpt"), rows=("d", "g"),
                                   baselines=()), rows=rows, baselines=(), calls=Recorder().calls).run()
    stage = summary.stages["pred/d_no_rotation_init"]
    assert stage["status"] == "failed"
    assert stage["note"] == ("chore-eval: error: chore-eval run --method naive: unrecognized arguments: "
                             "--naive-nothing")
    assert summary.stages["scores/d_no_rotation_init"]["status"] == "not run"
    assert summary.stages["scores/g_full"]["status"] == "done"
