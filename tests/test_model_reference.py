"""Reference checkpoints: float16 export keeps the fields, the recipe expands, missing files are named."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from chore_eval.common.stages import command_line
from chore_eval.model import reference
from chore_eval.model.checkpoint import save_checkpoint
from chore_eval.model.config import tiny_config
from chore_eval.model.network import ChoreNet
from chore_eval.model.predictor import ChorePredictor


def _training_checkpoint(path):
    torch.manual_seed(0)
    config = tiny_config()
    model = ChoreNet(config.model)
    save_checkpoint(path, {"model": model.state_dict(), "optimizer": {}, "config": config.to_dict(),
                           "variant": "direct-perspective", "seed": 3, "step": 7, "total_steps": 7})
    return model


def test_export_stores_float16_weights_and_keeps_the_fields(tmp_path) -> None:
    model = _training_checkpoint(tmp_path / "step.pt")
    out = reference.export_checkpoint(tmp_path / "step.pt", tmp_path / "ref.pt")
    state = torch.load(out, weights_only=True)
    assert state["variant"] == "direct-perspective" and state["step"] == 7 and "optimizer" not in state
    assert all(v.dtype == torch.float16 for v in state["model"].values() if v.is_floating_point())
    assert out.stat().st_size < 0.6 * (tmp_path / "step.pt").stat().st_size
    full, slim = ChorePredictor(model.eval(), None), ChorePredictor.from_checkpoint(out, device="cpu")
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (5, 128, 128), dtype=np.uint8)
    K = np.array([[245.0, 0, 256], [0, 245.0, 192], [0, 0, 1]])
    crop = np.array([256.0, 192.0, 300.0])
    points = torch.as_tensor(rng.normal([0, 0, 2.2], 0.3, (500, 3)), dtype=torch.float32)
    a = full.query(full.encode(image, K, crop), points)
    b = slim.query(slim.encode(image, K, crop), points)
    inside = a.inside
    assert torch.equal(inside, b.inside)
    # float16 weights: a relative change far below the fields' own errors (centimetres)
    assert torch.allclose(a.udf_human[inside], b.udf_human[inside], atol=2e-3)
    assert not torch.equal(a.udf_human[inside], b.udf_human[inside])  # the weights really were rounded


def test_export_bytes_depend_on_the_weights_only(tmp_path) -> None:
    _training_checkpoint(tmp_path / "step.pt")
    first = reference.export_checkpoint(tmp_path / "step.pt", tmp_path / "a.pt").read_bytes()
    second = reference.export_checkpoint(tmp_path / "step.pt", tmp_path / "other" / "b.pt")
    assert second.read_bytes() == first


def test_missing_reference_names_the_file(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(reference, "REFERENCE_DIR", tmp_path)
    with pytest.raises(reference.ReferenceError, match=str(tmp_path / "weak-perspective.pt")):
        reference.reference_checkpoint("weak-perspective")
    with pytest.raises(ValueError, match="unknown reference checkpoint"):
        reference.reference_checkpoint("orthographic")
    assert reference.reference_path(reference.FITTER_CHECKPOINT) == tmp_path / "depth-aware-1008.pt"


def test_recipe_commands_fill_the_work_folder() -> None:
    recipe = {"data": ["python -m chore_eval.cli.synth {work}/behave --seed 20"],
              "checkpoints": {"depth-aware": {"train": ["chore-train {work}/prep -o '{work}/runs/a b'"]}}}
    commands = reference.recipe_commands("/w", ("depth-aware",), recipe)
    assert commands == [[sys.executable, "-m", "chore_eval.cli.synth", "/w/behave", "--seed", "20"],
                        ["chore-train", "/w/prep", "-o", "/w/runs/a b"]]
    with pytest.raises(ValueError, match="weak-perspective"):
        reference.recipe_commands("/w", ("weak-perspective",), recipe)


def test_retrain_continues_a_started_run(tmp_path, capsys) -> None:
    recipe = {"data": ["python -m chore_eval.cli.synth {work}/behave --seed 20"],
              "checkpoints": {"depth-aware": {"train": [
                  "python -m chore_eval.cli.train {work}/prep -o {work}/run --config tiny --steps 9"]}}}
    commands = [reference._resumable(c) for c in reference.recipe_commands(tmp_path, ("depth-aware",),
                                                                            recipe)]
    assert commands[0][2:] == ["chore_eval.cli.synth", str(tmp_path / "behave"), "--seed", "20"]
    assert commands[1][-1] == "9"
    (tmp_path / "behave").mkdir()
    (tmp_path / "behave" / "split.json").write_text("{}")
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    (tmp_path / "run" / "checkpoints" / "step_0000004.pt").write_bytes(b"")
    commands = [reference._resumable(c) for c in reference.recipe_commands(tmp_path, ("depth-aware",),
                                                                            recipe)]
    assert commands[0] is None  # the dataset exists: not made again
    assert commands[1][2:] == ["chore_eval.cli.train", str(tmp_path / "prep"), "-o", str(tmp_path / "run"),
                               "--resume", "--steps", "9"]


def test_retrain_extends_a_run_and_skips_what_is_done(tmp_path) -> None:
    train = "python -m chore_eval.cli.train {work}/prep -o {work}/run"
    recipe = {"data": [], "checkpoints": {"depth-aware": {"train": [
        f"{train} --config tiny --steps 10", f"{train} --resume --steps 15", f"{train} --resume"]}}}
    folder = tmp_path / "run" / "checkpoints"
    folder.mkdir(parents=True)

    def plan() -> list[list[str] | None]:
        commands = reference.recipe_commands(tmp_path, ("depth-aware",), recipe)
        return [reference._resumable(c) for c in commands]

    (folder / "step_0000005.pt").write_bytes(b"")
    assert [c[-3:] for c in plan()] == [["--resume", "--steps", "10"], ["--resume", "--steps", "15"],
                                        ["-o", str(tmp_path / "run"), "--resume"]]
    (folder / "step_0000010.pt").write_bytes(b"")
    first, second, _ = plan()
    assert first is None and second[-3:] == ["--resume", "--steps", "15"]
    (folder / "step_0000015.pt").write_bytes(b"")
    assert plan()[:2] == [None, None]


def test_a_checkpoint_with_its_own_data_adds_its_commands_once() -> None:
    recipe = {"data": ["synth {work}/behave", "prep {work}/behave"],
              "checkpoints": {"depth-aware": {"train": ["train {work}/prep"]},
                              "depth-aware-1008": {"data": ["synth {work}/big", "prep {work}/big"],
                                                   "train": ["train {work}/prep-big"]},
                              "weak-perspective": {"train": ["train-weak {work}/prep"]}}}
    lines = [" ".join(c) for c in reference.recipe_commands(
        "/w", ("depth-aware", "depth-aware-1008", "weak-perspective"), recipe)]
    assert lines == ["synth /w/behave", "prep /w/behave", "synth /w/big", "prep /w/big",
                     "train /w/prep", "train /w/prep-big", "train-weak /w/prep"]
    assert [" ".join(c) for c in reference.data_commands("/w", ("weak-perspective", "depth-aware"), recipe)] \
        == lines[:2]
    assert reference.data_commands("/w", (), recipe) == []
    assert [" ".join(c) for c in reference.train_commands("/w", "depth-aware-1008", recipe)] == \
        ["train /w/prep-big"]
    assert [" ".join(c) for c in reference.recipe_commands("/w", ("depth-aware-1008",), recipe)] == \
        ["synth /w/big", "prep /w/big", "train /w/prep-big"]


def test_the_committed_recipe_exports_the_step_its_training_reaches() -> None:
    recipe = reference.read_recipe()
    for name in reference.REFERENCE_NAMES:
        commands = reference.train_commands("/w", name, recipe)
        steps = [int(c[c.index("--steps") + 1]) for c in commands if "--steps" in c]
        export = commands[-1]
        assert export[2] == "chore_eval.model.reference" and export[3] == "export", name
        assert export[4].endswith(f"step_{max(steps):07d}.pt"), name
        assert export[5] == f"/w/checkpoints/{name}.pt", name
        assert recipe["checkpoints"][name]["measured"]["train_items"] > 0



def test_the_alike_trained_networks_differ_from_the_fitters_only_in_their_variant() -> None:
    """Every ALIKE_1008 entry runs depth-aware-1008's commands with the variant (and the folders named
    after it) swapped: same data, steps, seed, schedule and threads."""
    recipe = reference.read_recipe()
    fitter = recipe["checkpoints"][reference.FITTER_CHECKPOINT]
    def as_fitters(line: str, name: str) -> str:
        variant = name.removesuffix("-1008")
        return (line.replace(f"prep-1008-{variant.split('-')[0]}", "prep-1008")
                .replace(name, reference.FITTER_CHECKPOINT)
                .replace(f"--variant {variant}", "--variant depth-aware"))

    for name in reference.ALIKE_1008:
        entry = recipe["checkpoints"][name]
        assert [as_fitters(line, name) for line in entry["data"]] == fitter["data"], name
        assert [as_fitters(line, name) for line in entry["train"]] == fitter["train"], name
        assert entry["measured"]["train_items"] == fitter["measured"]["train_items"], name


def test_the_recipes_heldout_figures_are_those_of_their_committed_files() -> None:
    """Each ``measured.heldout`` summary rounds the numbers of the held-out JSON it names, and that file
    scored the same checkpoint on the test split."""
    recipe = reference.read_recipe()
    root = Path(reference.__file__).resolve().parents[2]
    summaries = {name: entry["measured"]["heldout"] for name, entry in recipe["checkpoints"].items()
                 if "heldout" in entry.get("measured", {})}
    assert {reference.FITTER_CHECKPOINT, reference.TUNED_1008, *reference.ALIKE_1008} <= set(summaries)
    for name, summary in summaries.items():
        report = json.loads((root / summary["file"]).read_text())
        fields = report["fields"]
        assert report["checkpoint"].endswith(f"{name}.pt") and report["split"] == "test", name
        assert summary["views"] == report["items"], name
        assert summary["part_accuracy"] == pytest.approx(fields["part_accuracy"], abs=0.005), name
        assert summary["body_center_error_m"] == pytest.approx(fields["body_center_error"], abs=5e-4), name
        offset = fields["object_offset_error"]
        assert summary["object_offset_error_m"] == pytest.approx(offset, abs=5e-4), name
        assert summary["udf_l1_ratio_object"] == pytest.approx(fields["udf_l1_ratio_object"], abs=0.005), name
        assert summary["rotation_init_median_deg"] == pytest.approx(report["rotation_init"]["median_deg"],
                                                                    abs=0.05), name

def _retrain_recipe():
    train = "python -m chore_eval.cli.train {work}/prep -o {work}/runs/depth-aware"
    return {"data": ["python -m chore_eval.cli.synth {work}/behave --seed 20",
                     "python -m preprocessing.cli {work}/behave -o {work}/prep --seed 0"],
            "checkpoints": {"depth-aware": {"train": [
                f"{train} --config tiny --steps 9",
                "python -m chore_eval.model.reference export "
                "{work}/runs/depth-aware/checkpoints/step_0000009.pt {work}/checkpoints/depth-aware.pt"]}}}


class _Recipe:
    """Stub commands of a recipe: record each and make what the real one would; ``fail_at`` makes the
    training stop with status 1 after writing that step's checkpoint."""

    def __init__(self, fail_at=None):
        self.calls, self.fail_at = [], fail_at

    def __call__(self, program, argv):
        self.calls.append([program, *argv])
        module, args = argv[1], argv[2:]
        if module == "chore_eval.cli.synth":
            Path(args[0]).mkdir(parents=True)
            (Path(args[0]) / "split.json").write_text("{}")
        elif module == "preprocessing.cli":
            Path(args[args.index("-o") + 1]).mkdir(parents=True, exist_ok=True)
        elif module == "chore_eval.cli.train":
            folder = Path(args[args.index("-o") + 1]) / "checkpoints"
            folder.mkdir(parents=True, exist_ok=True)
            step = self.fail_at or int(args[args.index("--steps") + 1])
            (folder / f"step_{step:07d}.pt").write_bytes(b"")
            if self.fail_at:
                self.fail_at = None
                return 1, "chore-train: error: killed"
        else:
            Path(args[-1]).parent.mkdir(parents=True, exist_ok=True)
            Path(args[-1]).write_bytes(b"")
        return 0, ""


def test_retrain_runs_its_stages_once_and_the_dry_run_prints_the_same_commands(tmp_path, capsys) -> None:
    plan = reference.retrain_plan(tmp_path, ("depth-aware",), _retrain_recipe())
    assert list(plan) == ["data/behave", "data/prep", "train/depth-aware"]
    assert plan["train/depth-aware"].reads == ("data/behave", "data/prep")
    reference.retrain(tmp_path / "w", ("depth-aware",), dry_run=True, recipe=_retrain_recipe())
    printed = capsys.readouterr().out.splitlines()
    assert not (tmp_path / "w").exists() and len(printed) == 4
    commands = _Recipe()
    reference.retrain(tmp_path / "w", ("depth-aware",), runner=commands, recipe=_retrain_recipe())
    assert [command_line(c[0], c[1:]) for c in commands.calls] == printed
    out = capsys.readouterr().out
    assert all(f"\n{line}\n" in out for line in printed)
    state = json.loads((tmp_path / "w" / reference.STATE_FILE).read_text())["stages"]
    assert [(name, entry["status"]) for name, entry in state.items()] == [
        ("data/behave", "done"), ("data/prep", "done"), ("train/depth-aware", "done")]
    commands.calls = []
    reference.retrain(tmp_path / "w", ("depth-aware",), runner=commands, recipe=_retrain_recipe())
    assert commands.calls == []  # everything finished: skipped
    capsys.readouterr()
    reference.retrain(tmp_path / "w", ("depth-aware",), dry_run=True, recipe=_retrain_recipe())
    assert capsys.readouterr().out.splitlines() == ["# data/behave: finished", "# data/prep: finished",
                                                    "# train/depth-aware: finished"]
    (tmp_path / "w" / "checkpoints" / "depth-aware.pt").unlink()  # the export gone: only it runs again
    reference.retrain(tmp_path / "w", ("depth-aware",), dry_run=True, recipe=_retrain_recipe())
    assert capsys.readouterr().out.splitlines()[2:] == printed[-1:]
    reference.retrain(tmp_path / "w", ("depth-aware",), runner=commands, recipe=_retrain_recipe())
    assert [command_line(c[0], c[1:]) for c in commands.calls] == printed[-1:]


def test_retrain_resumes_after_a_failure(tmp_path) -> None:
    commands = _Recipe(fail_at=4)
    with pytest.raises(ValueError, match="stage train/depth-aware failed: chore-train: error: killed"):
        reference.retrain(tmp_path, ("depth-aware",), runner=commands, recipe=_retrain_recipe())
    assert [c[2] for c in commands.calls] == ["chore_eval.cli.synth", "preprocessing.cli",
                                              "chore_eval.cli.train"]
    commands.calls = []
    reference.retrain(tmp_path, ("depth-aware",), runner=commands, recipe=_retrain_recipe())
    run = str(tmp_path / "runs" / "depth-aware")
    assert [c[2:] for c in commands.calls] == [
        ["chore_eval.cli.train", str(tmp_path / "prep"), "-o", run, "--resume", "--steps", "9"],
        ["chore_eval.model.reference", "export", f"{run}/checkpoints/step_0000009.pt",
         str(tmp_path / "checkpoints" / "depth-aware.pt")]]
    assert (tmp_path / "checkpoints" / "depth-aware.pt").is_file()


def test_retrain_main_names_a_failed_stage(tmp_path, monkeypatch, capsys) -> None:
    recipe = {"data": [], "checkpoints": {"depth-aware": {"train": [
        "python -m chore_eval.model.reference export {work}/missing.pt {work}/checkpoints/depth-aware.pt"]}}}
    monkeypatch.setattr(reference, "read_recipe", lambda: recipe)
    assert reference.main(["retrain", str(tmp_path), "--checkpoints", "depth-aware"]) == 2
    assert ("error: stage train/depth-aware failed: python -m chore_eval.model.reference exited with status 2"
            in capsys.readouterr().err)


def test_a_fine_tuning_stage_reads_the_checkpoint_it_starts_from(tmp_path) -> None:
    recipe = _retrain_recipe()
    recipe["checkpoints"]["tuned"] = {"train": [
        "python -m chore_eval.cli.train {work}/prep -o {work}/runs/tuned "
        "--init {work}/checkpoints/depth-aware.pt --steps 5",
        "python -m chore_eval.model.reference export {work}/runs/tuned/checkpoints/step_0000005.pt "
        "{work}/checkpoints/tuned.pt"]}
    plan = reference.retrain_plan(tmp_path, ("depth-aware", "tuned"), recipe)
    assert plan["train/tuned"].reads == ("data/behave", "data/prep", "train/depth-aware")
    # Alone, the start is outside the plan (a checkpoint already made), so it is read as data only.
    alone = reference.retrain_plan(tmp_path, ("tuned",), recipe)["train/tuned"]
    assert alone.reads == ("data/behave", "data/prep")
    # A run folder with checkpoints continues with --resume alone (its weights are its own by then).
    (tmp_path / "runs" / "tuned" / "checkpoints").mkdir(parents=True)
    (tmp_path / "runs" / "tuned" / "checkpoints" / "step_0000002.pt").write_bytes(b"")
    resumed = reference._resumable(reference.train_commands(tmp_path, "tuned", recipe)[0])
    run = str(tmp_path / "runs" / "tuned")
    assert resumed[3:] == [str(tmp_path / "prep"), "-o", run, "--resume", "--steps", "5"]
