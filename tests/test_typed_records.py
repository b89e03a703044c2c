"""The typed records at the evaluation boundary: a frame's score row and a checkpoint read once."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from chore_eval.evaluation.scoring import FrameScore, ScoreConfig
from chore_eval.metrics import FRAME_METRICS, get_protocol
from chore_eval.model import checkpoint as ckpt
from chore_eval.model.checkpoint import DEFAULT_VARIANT, read_checkpoint, save_checkpoint
from chore_eval.model.config import tiny_config
from chore_eval.model.network import ChoreNet

FIXTURE = Path(__file__).parent / "data" / "release_fixture"
IDENTIFICATION = ["sequence", "frame", "kinect", "category", "status", "message", "visibility", "human_only",
                  "alignment"]


def test_a_frame_score_row_has_the_frames_csv_columns_in_order() -> None:
    score = FrameScore("Date03_Sub04_box", "t0003.000", 1, "box", visibility=0.8).with_metrics(
        {"alignment": "body+object", "chamfer_human": 0.02, "mpjpe": 0.05, "neural_points_human": 7})
    row = score.to_row()
    assert list(row) == [*IDENTIFICATION, *FRAME_METRICS, "neural_points_human"]
    assert row["alignment"] == "body+object" and row["chamfer_human"] == 0.02 and row["mpjpe"] == 0.05
    assert row["neural_points_human"] == 7 and row["visibility"] == 0.8 and row["status"] == ""
    assert all(np.isnan(row[m]) for m in FRAME_METRICS if m not in ("chamfer_human", "mpjpe"))
    bare = FrameScore("s", "f", 2, "chair", status="missing", message="no k2.person.pkl").to_row()
    assert list(bare) == [*IDENTIFICATION, *FRAME_METRICS]
    assert bare["human_only"] is False and bare["alignment"] == "" and np.isnan(bare["visibility"])


def test_score_json_keeps_the_protocol_by_name_and_its_seed_in_place() -> None:
    config = ScoreConfig(gt_root="gt", pred_root="pred", method="m", protocol=get_protocol("rhobin", 4))
    record = config.to_json()
    assert list(record) == ["gt_root", "pred_root", "method", "protocol", "prediction_format", "split",
                            "kinect", "min_visibility", "keep_unknown_visibility", "categories", "joints",
                            "contacts", "body_model_dir", "seed", "symmetries"]
    assert record["protocol"] == "rhobin" and record["seed"] == 4
    json.dumps(record)


def test_a_toolkit_checkpoint_reads_into_its_record(tmp_path) -> None:
    config = tiny_config().replace(train={"rotation_target": "matrix"})
    model = ChoreNet(config.model)
    path = save_checkpoint(tmp_path / "step.pt", {"model": model.state_dict(), "config": config.to_dict(),
                                                  "variant": "weak-perspective", "seed": 3, "step": 7})
    record = read_checkpoint(path)
    assert (record.path, record.variant, record.seed, record.step) == (path, "weak-perspective", 3, 7)
    assert (record.rotation_target, record.weights_format) == ("matrix", "toolkit")
    assert record.config == config
    loaded = record.network().state_dict()
    assert all(torch.equal(loaded[k], v) for k, v in model.state_dict().items())
    bare = read_checkpoint(save_checkpoint(tmp_path / "bare.pt", {"model": {}, "config": {}}))
    assert (bare.variant, bare.seed, bare.step, bare.rotation_target) == (DEFAULT_VARIANT, None, None, "pca")
    with pytest.raises(ckpt.CheckpointError, match="configuration and weights do not match"):
        bare.network()


def test_a_release_file_and_its_experiment_folder_read_into_the_same_record(tmp_path) -> None:
    name = json.loads((FIXTURE / "fixture.json").read_text())["checkpoint_name"]
    experiment = tmp_path / "chore-release"
    (experiment / "checkpoints").mkdir(parents=True)
    shutil.copyfile(FIXTURE / "release_ddp.tar", experiment / "checkpoints" / name)
    shutil.copyfile(FIXTURE / "val_min=1.npy", experiment / "val_min=1.npy")
    for source, file in ((FIXTURE / "release_plain.tar", FIXTURE / "release_plain.tar"),
                         (experiment, experiment / "checkpoints" / name)):
        record = read_checkpoint(source)
        assert record.path == file and record.variant == "depth-aware"
        assert (record.weights_format, record.rotation_target) == ("chore-release", "pca")
        assert record.step is None and record.seed is None
        assert record.state["release"]["file"] == str(file)


def test_the_fitter_reads_its_checkpoint_file_once(tmp_path, monkeypatch) -> None:
    from chore_eval.fitting import method

    config = tiny_config()
    path = save_checkpoint(tmp_path / "net.pt", {"model": ChoreNet(config.model).state_dict(),
                                                 "config": config.to_dict(), "variant": "direct-perspective"})
    reads = []
    real_load = torch.load
    monkeypatch.setattr(ckpt.torch, "load", lambda *a, **k: reads.append(a[0]) or real_load(*a, **k))
    method._network.cache_clear()
    try:
        net = method._network(str(path), "cpu", "float32", "toolkit")
    finally:
        method._network.cache_clear()
    assert reads == [path]
    assert (net.variant, net.rotation_target, net.path) == ("direct-perspective", "pca", str(path))
    assert net.predictor.config == config


def test_a_manifest_entry_row_is_the_csv_row(tmp_path) -> None:
    from preprocessing.manifest import MANIFEST_COLUMNS, ManifestEntry, read_manifest, row_key, write_manifest

    entry = ManifestEntry("Date03_Sub04_box", "t0003.000", 1, "depth-aware", "done", "", 1.23456789, 0.98765)
    row = entry.to_row()
    assert tuple(row) == MANIFEST_COLUMNS and row_key(row) == entry.key
    assert (row["item"], row["kinect"], row["scale"], row["seconds"]) == (
        "Date03_Sub04_box/t0003.000/k1", 1, 1.234568, 0.988)
    frame = ManifestEntry("Date03_Sub04_box", "t0004.000", None, "depth-aware", "skipped", "no person fit")
    assert (frame.item, frame.to_row()["kinect"], frame.to_row()["scale"]) == ("Date03_Sub04_box/t0004.000",
                                                                              "", "")
    back = read_manifest(write_manifest(tmp_path / "manifest.csv", [frame.to_row(), row]))
    assert [r["item"] for r in back] == [entry.item, frame.item]
    assert back[0]["scale"] == "1.234568" and back[1]["seconds"] == ""
