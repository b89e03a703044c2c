"""chore-train: learning, exact resume, checkpoints, run folder, CLI errors."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import torch

from chore_eval.cli.train import main as train_main
from chore_eval.model.checkpoint import list_checkpoints, load_checkpoint, model_from_checkpoint
from chore_eval.model.training import TrainOptions, lr_factor, split_items, train
from chore_eval.model.training_losses import LOSS_TERMS
from tests.fixtures.model_items import micro_config, write_prep_root


def _options(prep: Path, run: Path, **kw: object) -> TrainOptions:
    cfg = kw.pop("config", micro_config(log_every=100, val_every=100))
    return TrainOptions(prep_root=prep, run_dir=run, config=cfg, progress=False, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_a_few_steps_lower_the_loss(micro_prep, tmp_path, precision) -> None:
    cfg = micro_config(log_every=100, val_every=100, checkpoint_every=100, lr=3e-3, precision=precision)
    result = train(_options(micro_prep, tmp_path / "run", config=cfg, steps=30))
    weights = load_checkpoint(result.checkpoint)["model"]
    assert {v.dtype for v in weights.values() if v.is_floating_point()} == {torch.float32}
    log = pd.read_csv(tmp_path / "run" / "log.csv")
    tr = log[log["split"] == "train"]
    assert len(tr) == 30
    first, last = tr.iloc[:5].mean(numeric_only=True), tr.iloc[-5:].mean(numeric_only=True)
    assert last["loss"] < 0.85 * first["loss"], (first["loss"], last["loss"])
    # The image-independent terms learn fastest (the rotation term needs many more steps).
    assert last["udf_human"] < 0.5 * first["udf_human"]
    assert last["body_center"] < 0.5 * first["body_center"]
    val = log[log["split"] == "val"]
    assert len(val) == 1 and val["udf_l1_human"].iloc[0] > 0


def test_resume_matches_an_uninterrupted_run_step_for_step(micro_prep, tmp_path) -> None:
    cfg = micro_config(log_every=100, val_every=3, checkpoint_every=2)
    train(_options(micro_prep, tmp_path / "full", config=cfg, steps=6))
    # A run "killed" after step 3: its newest checkpoint is step 2, its log already has step 3.
    killed = train(_options(micro_prep, tmp_path / "cut", config=cfg, steps=6, stop_after=3))
    assert killed.steps == 3 and [s for s, _ in list_checkpoints(tmp_path / "cut" / "checkpoints")] == [2]
    resumed = train(_options(micro_prep, tmp_path / "cut", config=cfg, resume=True))
    assert resumed.steps == resumed.total_steps == 6
    full = pd.read_csv(tmp_path / "full" / "log.csv")
    cut = pd.read_csv(tmp_path / "cut" / "log.csv")
    columns = ["step", "epoch", "split", "lr", "loss", *LOSS_TERMS]
    pd.testing.assert_frame_equal(full[columns], cut[columns], check_exact=True)
    digests = [json.loads((tmp_path / r / "ranks" / "rank0.json").read_text()) for r in ("full", "cut")]
    assert digests[0]["parameters_sha256"] == digests[1]["parameters_sha256"]
    a = load_checkpoint(list_checkpoints(tmp_path / "full" / "checkpoints")[-1][1])
    b = load_checkpoint(list_checkpoints(tmp_path / "cut" / "checkpoints")[-1][1])
    assert a["step"] == b["step"] == 6
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])


def test_run_folder_and_checkpoint_contents(micro_prep, tmp_path) -> None:
    cfg = micro_config(log_every=2, val_every=2, checkpoint_every=2)
    run = tmp_path / "run"
    result = train(_options(micro_prep, run, config=cfg, steps=4, keep_checkpoints=1))
    assert [s for s, _ in list_checkpoints(run / "checkpoints")] == [4]
    state = torch.load(result.checkpoint, weights_only=True)
    assert {"model", "optimizer", "scheduler", "step", "config", "toolkit_version"} <= set(state)
    assert state["step"] == 4 and state["config"]["name"] == "micro"
    model, config = model_from_checkpoint(result.checkpoint)
    assert config == cfg.replace(model={"projection": "perspective"})
    settings = json.loads((run / "config.json").read_text())
    assert settings["validation"] == "test split" and settings["train_items"] == 6
    assert json.loads((run / "provenance.json").read_text())["seeds"] == {"seed": 0}
    assert (run / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    log = pd.read_csv(run / "log.csv")
    assert set(log["split"]) == {"train", "val"} and (log["steps_per_s"].dropna() > 0).all()
    # The run is finished: resuming does nothing and a fresh run into the folder is refused.
    assert train(_options(micro_prep, run, config=cfg, resume=True)).steps == 4
    with pytest.raises(ValueError, match="already holds checkpoints"):
        train(_options(micro_prep, run, config=cfg, steps=4))


def test_lr_schedule_and_validation_fallback(tmp_path) -> None:
    assert [lr_factor(s, 80, (15 / 80, 25 / 80), 0.3) for s in (0, 14, 15, 24, 25, 79)] == pytest.approx(
        [1, 1, 0.3, 0.3, 0.09, 0.09]
    )
    root = write_prep_root(tmp_path, num_train=12, num_test=0, resolution=32)
    train_items, val_items, source = split_items(root, "depth-aware")
    assert len(train_items) == 11 and len(val_items) == 1 and "10th" in source


def test_cli_errors_exit_2(micro_prep, tmp_path, capsys) -> None:
    assert train_main([str(tmp_path / "missing"), "-o", str(tmp_path / "r")]) == 2
    assert "no such folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert train_main([str(empty), "-o", str(tmp_path / "r")]) == 2
    assert "no depth-aware prep items" in capsys.readouterr().err
    assert train_main([str(micro_prep), "-o", str(tmp_path / "r"), "--config", "huge"]) == 2
    assert "unknown configuration" in capsys.readouterr().err
    assert train_main([str(micro_prep), "-o", str(tmp_path / "r"), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_cli_trains_from_a_json_config(micro_prep, tmp_path, capsys) -> None:
    cfg_path = tmp_path / "micro.json"
    cfg_path.write_text(json.dumps(micro_config(log_every=100, val_every=100).to_dict()))
    run = tmp_path / "run"
    args = [str(micro_prep), "-o", str(run), "--config", str(cfg_path), "--steps", "2", "--no-progress"]
    overrides = ["--batch", "1", "--points", "64", "--precision", "bfloat16", "--flip", "0.25"]
    assert train_main([*args, *overrides]) == 0
    assert "trained 2/2 steps" in capsys.readouterr().out
    train_settings = json.loads((run / "config.json").read_text())["config"]["train"]
    assert train_settings["batch_size"] == 1 and train_settings["precision"] == "bfloat16"
    assert train_settings["horizontal_flip"] == 0.25
    assert train_main([args[0], "-o", str(tmp_path / "bad"), *args[3:], "--flip", "2"]) == 2
    assert "probability" in capsys.readouterr().err


def test_init_fine_tunes_from_a_network_file(micro_prep, tmp_path, capsys) -> None:
    cfg_path = tmp_path / "micro.json"
    cfg_path.write_text(json.dumps(micro_config(log_every=100, val_every=100).to_dict()))
    base = [str(micro_prep), "--steps", "2", "--no-progress"]
    assert train_main([*base, "-o", str(tmp_path / "first"), "--config", str(cfg_path)]) == 0
    start = list_checkpoints(tmp_path / "first" / "checkpoints")[-1][1]
    tuned, fresh = tmp_path / "tuned", tmp_path / "fresh"
    assert train_main([*base, "-o", str(tuned), "--init", str(start), "--lr", "1e-9"]) == 0
    assert train_main([*base, "-o", str(fresh), "--config", str(cfg_path), "--lr", "1e-9"]) == 0
    # At a vanishing learning rate the weights stay where they started: --init's, not the seeded ones.
    first = load_checkpoint(start)["model"]
    after = load_checkpoint(list_checkpoints(tuned / "checkpoints")[-1][1])
    seeded = load_checkpoint(list_checkpoints(fresh / "checkpoints")[-1][1])["model"]
    assert all(torch.allclose(after["model"][k], first[k], atol=1e-6) for k in first)
    assert not all(torch.allclose(after["model"][k], seeded[k], atol=1e-6) for k in first)
    # A new run from step 0 with the new learning rate, the network's configuration and its record.
    assert after["step"] == 2 and after["scheduler"]["base_lrs"] == [1e-9]
    settings = json.loads((tuned / "config.json").read_text())
    assert settings["config"]["model"] == json.loads(cfg_path.read_text())["model"]
    assert settings["init"]["file"] == str(start) and len(settings["init"]["sha256"]) == 64
    assert json.loads((fresh / "config.json").read_text())["init"] is None
    capsys.readouterr()
    assert train_main([*base, "-o", str(tmp_path / "x"), "--init", str(start), "--config", "tiny"]) == 2
    assert "drop --config" in capsys.readouterr().err
    assert train_main([*base, "-o", str(tuned), "--init", str(start), "--resume"]) == 2
    assert "--init starts a new run" in capsys.readouterr().err
    assert train_main([*base, "-o", str(tmp_path / "y"), "--init", str(start),
                       "--variant", "weak-perspective"]) == 2
    assert "a depth-aware network, but --variant weak-perspective" in capsys.readouterr().err
    assert train_main([*base, "-o", str(tmp_path / "z"), "--init", str(tmp_path / "none.pt")]) == 2
    assert "none.pt: no such checkpoint" in capsys.readouterr().err
