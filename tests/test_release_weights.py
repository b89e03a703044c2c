"""The CHORE release's checkpoints through the public loaders: a reduced release network made and run by
the release's own code (``benchmarks/make_release_fixture.py``; ``tests/data/release_fixture``) must give
the release's outputs, for every head and stack, from a ``.tar`` with and without DDP prefixes and from
the experiment folder; the folder rule; the errors; the toolkit's own files unchanged."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from chore_eval.fitting.method import ChoreOptions
from chore_eval.model.checkpoint import (
    CheckpointError,
    load_checkpoint,
    model_from_checkpoint,
    release_checkpoint_file,
)
from chore_eval.model.config import config_from_dict, paper_config
from chore_eval.model.decoders import ALL_HEADS
from chore_eval.model.network import ChoreNet
from chore_eval.model.predictor import ChorePredictor
from chore_eval.model.reference import reference_checkpoint
from chore_eval.model.release_weights import release_model_config, release_to_toolkit, strip_ddp_prefix

FIXTURE = Path(__file__).parent / "data" / "release_fixture"
TOLERANCE = 1e-4
#: A full-size fixture made with ``make_release_fixture.py --full`` (not committed: ~73 MB per file) is
#: checked too when this variable names its folder.
FULL = os.environ.get("CHORE_RELEASE_FULL_FIXTURE")
FOLDERS = [FIXTURE] + ([Path(FULL)] if FULL else [])


def experiment_folder(fixture: Path, root: Path) -> Path:
    """The release's experiment layout around the fixture's trainer file (as ``chore-pretrained.zip``
    unpacks): ``checkpoints/checkpoint_0h:0m:1s_1.tar`` and the trainer's ``val_min=1.npy`` naming it."""
    experiment = root / "chore-release"
    (experiment / "checkpoints").mkdir(parents=True)
    name = json.loads((fixture / "fixture.json").read_text())["checkpoint_name"]
    shutil.copyfile(fixture / "release_ddp.tar", experiment / "checkpoints" / name)
    shutil.copyfile(fixture / "val_min=1.npy", experiment / "val_min=1.npy")
    return experiment


def _inputs(data) -> tuple[torch.Tensor, ...]:
    image = torch.from_numpy(data["image"]).float()[None] / 255
    return (image, torch.from_numpy(data["points"])[None], torch.from_numpy(data["K"]).float()[None],
            torch.from_numpy(data["crop"]).float()[None])


def _differences(model: ChoreNet, data) -> dict[str, float]:
    """Max |toolkit − release| per ``stack/head`` at the fixture's points."""
    image, points, K, crop = _inputs(data)
    with torch.no_grad():
        fields = model.query(model.encode(image), points, K, crop, mask_outside=True)
    return {f"{s}/{head}": float(np.abs(getattr(f, head)[0].numpy() - data[f"stack{s}_{head}"]).max())
            for s, f in enumerate(fields) for head in ALL_HEADS}


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_release_files_give_the_release_outputs_for_every_head_and_stack(folder, tmp_path) -> None:
    data = np.load(folder / "outputs.npz")
    stacks = json.loads((folder / "fixture.json").read_text())["stacks"]
    sources = (folder / "release_ddp.tar", folder / "release_plain.tar", experiment_folder(folder, tmp_path))
    for source in sources:
        model, config = model_from_checkpoint(source)
        assert config.weights_format == "chore-release" and config.train.rotation_target == "pca"
        assert (config.model.hourglass_upsample, config.model.hourglass_align_corners,
                config.model.sample_align_corners) == ("bicubic", True, True)
        assert config.model.num_stacks == stacks and load_checkpoint(source)["variant"] == "depth-aware"
        differences = _differences(model, data)
        assert len(differences) == 4 * stacks
        assert max(differences.values()) < TOLERANCE, differences
    # The same weights with the toolkit's interpolation compute something else: the fixture tells them apart.
    toolkit = dataclasses.replace(config.model, hourglass_upsample="bilinear", hourglass_align_corners=False,
                                  sample_align_corners=False)
    other = ChoreNet(toolkit)
    other.load_state_dict(model.state_dict())
    assert max(_differences(other.eval(), data).values()) > 1e-2


def test_the_predictor_reads_the_experiment_folder(tmp_path) -> None:
    data = np.load(FIXTURE / "outputs.npz")
    predictor = ChorePredictor.from_checkpoint(experiment_folder(FIXTURE, tmp_path), device="cpu",
                                               precision="float32")
    assert predictor.config.weights_format == "chore-release"
    view = predictor.encode(data["image"], data["K"], data["crop"])
    fields = predictor.query(view, data["points"])
    last = len([k for k in data.files if k.endswith("_udf")]) - 1
    ours = {"udf": torch.stack([fields.udf_human, fields.udf_object], -1), "parts": fields.part_logits,
            "rotation": fields.rotation.reshape(-1, 9),
            "centers": torch.cat([fields.body_center, fields.object_offset], -1)}
    for head, values in ours.items():
        assert np.abs(values.numpy() - data[f"stack{last}_{head}"]).max() < TOLERANCE, head
    assert ChoreOptions(checkpoint=str(tmp_path / "chore-release")).checkpoint  # a folder is accepted


def test_the_folder_rule_is_the_release_trainers(tmp_path) -> None:
    checkpoints = tmp_path / "exp" / "checkpoints"
    checkpoints.mkdir(parents=True)
    for name in ("checkpoint_0h:0m:9s_9.5.tar", "checkpoint_1h:0m:0s_3600.25.tar",
                 "checkpoint_0h:1m:40s_100.tar", "notes.txt"):
        (checkpoints / name).touch()
    # No val_min record: the longest training time, compared as numbers.
    assert release_checkpoint_file(tmp_path / "exp").name == "checkpoint_1h:0m:0s_3600.25.tar"
    assert release_checkpoint_file(checkpoints).name == "checkpoint_1h:0m:0s_3600.25.tar"
    # The record names one: that one; a record naming a missing file is ignored (as the release does).
    np.save(tmp_path / "exp" / "val_min=3", [3, 0.25, "checkpoint_0h:0m:9s_9.5.tar"])
    assert release_checkpoint_file(tmp_path / "exp").name == "checkpoint_0h:0m:9s_9.5.tar"
    np.save(tmp_path / "exp" / "val_min=3", [3, 0.25, "checkpoint_9h:0m:0s_32400.tar"])
    assert release_checkpoint_file(tmp_path / "exp").name == "checkpoint_1h:0m:0s_3600.25.tar"
    np.save(tmp_path / "exp" / "val_min=4", [4, 0.2, "checkpoint_0h:0m:9s_9.5.tar"])
    with pytest.raises(CheckpointError, match="2 val_min files"):
        release_checkpoint_file(tmp_path / "exp")


def _release_state(name: str = "release_ddp.tar") -> dict:
    return torch.load(FIXTURE / name, map_location="cpu", weights_only=True)


def _error(tmp_path: Path, obj) -> str:
    path = tmp_path / "bad.tar"
    torch.save(obj, path)
    with pytest.raises(CheckpointError) as caught:
        model_from_checkpoint(path)
    message = str(caught.value)
    assert message.startswith(str(path)) and "\n" not in message and caught.value.__cause__ is None
    return message


def test_files_that_are_not_a_network_get_one_line_naming_the_file(tmp_path) -> None:
    with pytest.raises(CheckpointError, match="a folder with no checkpoint"):
        model_from_checkpoint(tmp_path)
    assert "holds a dict of 2 keys (epoch, weights)" in _error(tmp_path, {"weights": {}, "epoch": 1})
    state = _release_state()
    weights = state["model_state_dict"]
    dropped = {k: v for k, v in weights.items() if k != "module.df.6.bias"}
    assert "1 missing keys: decoders.heads.udf.output.bias" in _error(
        tmp_path, {**state, "model_state_dict": dropped})
    extra = {**weights, "module.image_filter.down_conv2.weight": torch.zeros(1)}
    assert "1 unexpected keys: image_filter.down_conv2.weight" in _error(
        tmp_path, {**state, "model_state_dict": extra})
    wrong = {**weights, "module.image_filter.m1.b3_1.conv2.weight": torch.zeros(3, 3, 3, 3)}
    assert "1 shape mismatches: encoder.hourglasses.1.inner.up.conv2.weight" in _error(
        tmp_path, {**state, "model_state_dict": wrong})
    no_bn4 = {k: v for k, v in weights.items() if k != "module.image_filter.m0.b1_2.bn4.bias"}
    assert "bn4 norms are not one per residual block" in _error(
        tmp_path, {**state, "model_state_dict": no_bn4})
    apart = {**weights, "module.image_filter.conv2.bn4.weight": torch.zeros_like(
        weights["module.image_filter.conv2.bn4.weight"])}
    assert "differs from image_filter.conv2.downsample.0.weight" in _error(
        tmp_path, {**state, "model_state_dict": apart})
    assert "not the CHORE release network's weights" in _error(
        tmp_path, {**state, "model_state_dict": {"encoder.stem.0.weight": torch.zeros(1)}})


def test_the_mapping_is_a_pure_function_that_drops_exactly_the_bn4_tensors() -> None:
    weights = _release_state()["model_state_dict"]
    names = list(weights)
    plain = strip_ddp_prefix(weights)
    assert plain.keys() == _release_state("release_plain.tar")["model_state_dict"].keys()
    mapped = release_to_toolkit(weights)
    assert list(weights) == names  # its input is left as it was
    blocks = {k.rsplit(".", 2)[0] for k in plain if k.endswith(".conv3.weight")}
    assert len(plain) - len(mapped) == 2 * len(blocks) == sum(".bn4." in k for k in plain)
    assert mapped.keys() == ChoreNet(release_model_config(plain)).state_dict().keys()
    # The first decoder layer's columns: [stack, xyz, skip] in the release, [stack, skip, xyz] here.
    first, c = plain["df.0.weight"][..., 0], release_model_config(plain).channels
    moved = mapped["decoders.heads.udf.input.weight"]
    assert torch.equal(moved[:, :c], first[:, :c]) and torch.equal(moved[:, -3:], first[:, c:c + 3])
    assert torch.equal(moved[:, c:-3], first[:, c + 3:])


def test_the_toolkit_files_keep_todays_configuration() -> None:
    model, config = model_from_checkpoint(reference_checkpoint("depth-aware"))
    assert config.weights_format == "toolkit"
    assert (config.model.hourglass_upsample, config.model.hourglass_align_corners,
            config.model.sample_align_corners) == ("bilinear", False, False)
    saved = paper_config().to_dict()
    assert saved["weights_format"] == "toolkit" and saved["model"]["hourglass_upsample"] == "bilinear"
    old = {k: v for k, v in saved.items() if k != "weights_format"}
    old["model"] = {k: v for k, v in saved["model"].items()
                    if k not in ("hourglass_upsample", "hourglass_align_corners", "sample_align_corners")}
    assert config_from_dict(old) == paper_config()
    with pytest.raises(ValueError, match="hourglass_upsample"):
        config_from_dict({**saved, "model": {**saved["model"], "hourglass_upsample": "nearest"}})


def test_a_photo_through_the_cli_with_the_release_experiment_folder(synth_root, tmp_path, capsys) -> None:
    """The user's path on the fixture's network: ``chore-eval run --method chore --chore-checkpoint
    experiments/chore-release --images DIR --object NAME`` writes the prediction, the fit record (naming
    the .tar the folder rule chose) and the pictures."""
    from chore_eval.behave.demo_layout import find_demo_images
    from chore_eval.behave.predictions import read_prediction
    from chore_eval.cli.eval import main

    photos = tmp_path / "photos"
    assert main(["export-demo-layout", str(synth_root), "-o", str(photos), "--split", "all"]) == 0
    view = json.loads((photos / "export.json").read_text())["views"][0]
    images = tmp_path / "images"
    shutil.copytree(photos / view["folder"], images / view["folder"])
    experiment = experiment_folder(FIXTURE, tmp_path / "experiments")
    out = tmp_path / "out"
    assert main(["run", "--method", "chore", "--chore-checkpoint", str(experiment), "--images", str(images),
                 "--object", view["category"], "--gender", view["gender"], "-o", str(out), "--workers", "1",
                 "--chore-device", "cpu", "--chore-human-steps", "2,2,2",
                 "--chore-object-steps", "2,2,2"]) == 0
    record = json.loads((out / "run.json").read_text())
    assert record["failures"] == [] and record["written"] == 1
    image = find_demo_images(images)[0]
    fit = json.loads((out / image.name / "k1.chore.json").read_text())
    assert fit["checkpoint"]["path"] == str(experiment / "checkpoints" / "checkpoint_0h:0m:1s_1.tar")
    assert fit["checkpoint"]["variant"] == "depth-aware" and fit["checkpoint"]["rotation_target"] == "pca"
    prediction = read_prediction(out, "", image.name, 1)
    assert np.isfinite(prediction.person.vertices).all() and np.isfinite(prediction.obj.vertices).all()
    for name in ("overlay.png", "side.png", "panel.png", "scene.glb"):
        assert (out / image.name / f"k1.{name}").is_file(), name
    # A folder without a checkpoint, or a file that is not one, stops the run before any view.
    (tmp_path / "empty").mkdir()
    for bad, reason in ((tmp_path / "empty", "a folder with no checkpoint"),
                        (FIXTURE / "outputs.npz", "not a readable checkpoint")):
        capsys.readouterr()
        assert main(["run", "--method", "chore", "--chore-checkpoint", str(bad), "--images", str(images),
                     "--object", view["category"], "-o", str(tmp_path / "bad")]) == 2
        assert reason in capsys.readouterr().err and not (tmp_path / "bad").exists()
